"""Generated buildings (maps/generate.py): valid maps for many seeds, every room reachable,
exactly the cycles asked for, one camera a room, and the benchmark family as specified."""

from __future__ import annotations

from collections import deque
from pathlib import Path

import pytest

from maps.generate import (
    FAMILY,
    MAX_ROOMS,
    MIN_ROOMS,
    family_map,
    generate_map,
    max_cycles,
)
from maps.loader import dump_map_yaml, load_map
from maps.model import Map


def _reachable(world: Map) -> set[str]:
    links: dict[str, set[str]] = {r: set() for r in world.room_names()}
    for d in world.doors:
        a, b = d.rooms
        links[a].add(b)
        links[b].add(a)
    first = world.room_names()[0]
    seen, queue = {first}, deque([first])
    while queue:
        for n in links[queue.popleft()] - seen:
            seen.add(n)
            queue.append(n)
    return seen


def _cycles(world: Map) -> int:
    """Independent cycles of the room graph: edges - nodes + 1 for a connected graph."""
    pairs = {frozenset(d.rooms) for d in world.doors}
    return len(pairs) - len(world.rooms) + 1


def _case(seed: int) -> tuple[int, int]:
    rooms = MIN_ROOMS + seed % (MAX_ROOMS - MIN_ROOMS + 1)
    return rooms, min(seed % 4, max_cycles(rooms, seed))


@pytest.mark.parametrize("chunk", range(4))
def test_two_hundred_seeds_give_valid_maps(chunk: int, tmp_path: Path) -> None:
    for seed in range(chunk * 50, chunk * 50 + 50):
        rooms, cycles = _case(seed)
        world = generate_map(rooms, seed, cycles)
        assert len(world.rooms) == rooms
        assert _reachable(world) == set(world.room_names()), seed
        assert _cycles(world) == cycles, seed
        assert sorted(c.room for c in world.cameras) == sorted(world.room_names())
        assert all(any(o.room == r for o in world.objects) for r in world.room_names()), seed
        assert world.room_at(world.cop_start.x_m, world.cop_start.y_m) is not None
        if seed % 10 == 0:  # through a file, as `cnr maps check` reads it
            path = tmp_path / f"{seed}.yaml"
            path.write_text(dump_map_yaml(world))
            assert load_map(path).digest == world.digest


def test_every_room_count_can_have_cycles() -> None:
    # From 5 rooms up every layout drawn here holds at least two independent cycles.
    for rooms in range(5, MAX_ROOMS + 1):
        assert min(max_cycles(rooms, s) for s in range(20)) >= 2, rooms


def test_the_same_arguments_give_the_same_map() -> None:
    assert generate_map(9, 4, 2).digest == generate_map(9, 4, 2).digest
    assert generate_map(9, 4, 2).digest != generate_map(9, 5, 2).digest


def test_bad_arguments_are_named() -> None:
    with pytest.raises(ValueError, match=r"rooms: 3 is outside \[4, 16\]"):
        generate_map(3, 0)
    with pytest.raises(ValueError, match=r"rooms: 17 is outside"):
        generate_map(17, 0)
    with pytest.raises(ValueError, match="cycles: -1 is negative"):
        generate_map(6, 0, -1)
    most = max_cycles(6, 0)
    with pytest.raises(ValueError, match=rf"cycles: .* holds at most {most} cycle"):
        generate_map(6, 0, most + 1)


def test_the_benchmark_family() -> None:
    assert len(FAMILY) >= 12
    assert len({m.name for m in FAMILY}) == len(FAMILY)
    assert all(5 <= m.rooms <= 12 for m in FAMILY)
    assert sum(m.cycles > 0 for m in FAMILY) >= len(FAMILY) / 2
    for member in FAMILY:
        world = family_map(member)
        assert world.name == member.name
        assert len(world.rooms) == member.rooms
        assert _cycles(world) == member.cycles
        assert _reachable(world) == set(world.room_names())


def test_the_command_writes_a_map_that_checks(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from cnr.maps_cli import maps_app

    out = tmp_path / "floor.yaml"
    r = CliRunner().invoke(maps_app, ["generate", "--rooms", "7", "--seed", "3", "--cycles",
                                      "2", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert CliRunner().invoke(maps_app, ["check", str(out)]).exit_code == 0
    assert load_map(out).digest == generate_map(7, 3, 2).digest
    bad = CliRunner().invoke(maps_app, ["generate", "--rooms", "3", "--out", str(out)])
    assert bad.exit_code == 2
    assert "--rooms: 3 is outside [4, 16]" in bad.output
