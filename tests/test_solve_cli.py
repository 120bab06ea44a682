"""``cnr solve`` through typer's CliRunner, with tiny solver settings; the doubled map."""

from __future__ import annotations

import gzip
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from cnr.solve_cli import register
from maps import bundled_map_path
from maps.loader import dump_map_yaml, parse_map, to_yaml_dict
from maps.mirror import make_doubled_map
from maps.model import Map
from policies.planning.policy_store import StalePolicyError
from policies.planning.room_pomdp import RoomPOMDPParams
from policies.planning.solve_map import solve_policies
from server.policy_file import load_policy_set

TINY = ["--beliefs", "8", "--iterations", "2", "--upper-beliefs", "20",
        "--upper-iterations", "30", "--seed", "4"]
Solved = tuple[Path, Path, dict[str, Any]]  # working dir, policy file, --json stats


def make_app() -> typer.Typer:
    app = typer.Typer()
    register(app)

    @app.callback()
    def main() -> None:  # a group, so the command is invoked by name as under `cnr`
        """test app"""

    return app


@pytest.fixture(scope="module")
def solved(tmp_path_factory: pytest.TempPathFactory) -> Solved:
    """One solve of mapA in a fresh working directory (default output path), two workers."""
    work = tmp_path_factory.mktemp("solve")
    old = Path.cwd()
    os.chdir(work)
    try:
        result = CliRunner().invoke(make_app(), ["solve", str(bundled_map_path("mapA")), *TINY,
                                                 "--workers", "2", "--json"])
    finally:
        os.chdir(old)
    assert result.exit_code == 0, result.output
    return work, work / "cnr-data" / "policies" / "mapA.policy.json.gz", json.loads(
        result.stdout)


def test_solve_writes_a_loadable_file_at_the_default_path(map_a: Map, solved: Solved) -> None:
    _, path, stats = solved
    assert path.is_file() and stats["path"] == "cnr-data/policies/mapA.policy.json.gz"
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temp file left
    with gzip.open(path, "rt") as fh:
        assert json.load(fh)["format"] == "cnr-policy-set/1"
    ps = load_policy_set(path, map_a)
    assert set(ps.room_policies) == set(map_a.room_names())
    assert set(stats["rooms"]) == set(map_a.room_names())
    for room, r in stats["rooms"].items():
        assert r["alphas"] == ps.room_policies[room].n_alphas
        assert r["iterations"] <= 2 and r["seconds"] > 0
    assert stats["original_size"].startswith("37-55 alphas")


def test_two_workers_give_the_same_policies_as_one(map_a: Map, solved: Solved) -> None:
    _, path, _ = solved
    from_cli = load_policy_set(path, map_a)
    serial, _ = solve_policies(map_a, seed=4, n_beliefs=8, max_iterations=2, workers=1,
                               upper_n_beliefs=20, upper_max_iterations=30)
    np.testing.assert_array_equal(from_cli.upper_policy.alphas, serial.upper_policy.alphas)
    for room in map_a.room_names():
        a, b = from_cli.room_policies[room].alphas, serial.room_policies[room].alphas
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert x.action == y.action
            np.testing.assert_array_equal(x.mixture.weights, y.mixture.weights)


def test_check_accepts_a_current_file(solved: Solved) -> None:
    _, path, _ = solved
    r = CliRunner().invoke(make_app(), ["solve", "mapA", "--out", str(path), "--check"])
    assert r.exit_code == 0, r.output
    assert "current for map 'mapA'" in r.output


def test_check_refuses_other_parameters(solved: Solved) -> None:
    _, path, _ = solved
    r = CliRunner().invoke(make_app(), ["solve", "mapA", "--out", str(path), "--check",
                                        "--step-m", "0.6"])
    assert r.exit_code == 2
    assert "room.step_m differs (file 0.5, now 0.6)" in r.output


def test_check_refuses_a_changed_map(map_a: Map, solved: Solved, tmp_path: Path) -> None:
    _, path, _ = solved
    data = to_yaml_dict(map_a)
    data["objects"][0]["centroid"] = [data["objects"][0]["centroid"][0] - 0.2,
                                      data["objects"][0]["centroid"][1] - 0.2]
    edited = tmp_path / "mapA.yaml"
    edited.write_text(dump_map_yaml(parse_map(data, "edited")), encoding="utf-8")
    r = CliRunner().invoke(make_app(), ["solve", str(edited), "--out", str(path), "--check"])
    assert r.exit_code == 2
    assert "map digest differs" in r.output
    with pytest.raises(StalePolicyError, match=str(path)):
        load_policy_set(path, parse_map(data, "edited"))


def test_bad_inputs_exit_2_with_a_message(tmp_path: Path) -> None:
    runner, app = CliRunner(), make_app()
    r = runner.invoke(app, ["solve", "mapA", "--step-m", "-0.5", "--out",
                            str(tmp_path / "x.json.gz")])
    assert r.exit_code == 2 and "RoomPOMDPParams.step_m must be positive" in r.output
    r = runner.invoke(app, ["solve", "mapA", *TINY, "--workers", "0", "--out",
                            str(tmp_path / "x.json.gz")])
    assert r.exit_code == 2 and "workers must be an integer >= 1" in r.output
    garbage = tmp_path / "garbage.json.gz"
    garbage.write_bytes(b"not gzip")
    r = runner.invoke(app, ["solve", "mapA", "--out", str(garbage), "--check"])
    assert r.exit_code == 2 and "not a gzip JSON policy file" in r.output
    r = runner.invoke(app, ["solve", "mapA", "--out", str(tmp_path / "none.json.gz"),
                            "--check"])
    assert r.exit_code == 2 and "no policy file" in r.output
    r = runner.invoke(app, ["solve", str(tmp_path / "nomap.yaml")])
    assert r.exit_code == 2 and "cannot read" in r.output
    assert not (tmp_path / "x.json.gz").exists()


def test_doubled_map_has_twice_the_rooms_and_is_valid(map_a: Map) -> None:
    d = make_doubled_map(map_a)
    assert len(d.rooms) == 2 * len(map_a.rooms)
    assert len(d.doors) == 2 * len(map_a.doors) + 1
    assert len(d.objects) == 2 * len(map_a.objects)
    # It passed the map validation (parse_map); reading it back as a file keeps its digest.
    again = parse_map(to_yaml_dict(d), "again")
    assert again.digest == d.digest
    # The mirror copy of each object sits in the mirror copy of its room.
    for o in d.objects:
        assert d.room_at(*o.centroid_xy) == o.room
    # The halves are joined: a study-2 policy is reachable from the study.
    from policies.planning.room_paths import room_path

    route = room_path(d, "study", "study 2")
    assert "kitchen" in route and "kitchen 2" in route
    # Its rooms solve like any map's (room POMDPs build for the mirrored objects).
    from policies.planning.room_pomdp import RoomPOMDP

    assert len(RoomPOMDP.build(d, "library 2", RoomPOMDPParams()).questions) == len(
        RoomPOMDP.build(map_a, "library", RoomPOMDPParams()).questions)


def test_solve_progress_never_goes_back(map_a: Map) -> None:
    """A pool worker's queued iteration can arrive after its room was reported finished;
    solve_policies drops such stale reports, so a progress bar never runs backwards."""
    from policies.planning.solve_map import _monotone

    seen: list[tuple[str, int, int]] = []
    report = _monotone(lambda t, d, n: seen.append((t, d, n)))
    assert report is not None
    for item in (("study", 1, 2), ("study", 2, 2), ("study", 1, 2), ("upper", 3, 30)):
        report(*item)
    assert seen == [("study", 1, 2), ("study", 2, 2), ("upper", 3, 30)]

    reports: list[tuple[str, int, int]] = []
    solve_policies(map_a, seed=1, n_beliefs=6, max_iterations=2, workers=2, upper_n_beliefs=10,
                   upper_max_iterations=5, progress=lambda t, d, n: reports.append((t, d, n)))
    last: dict[str, int] = {}
    for task, done, _ in reports:
        assert done >= last.get(task, 0), (task, done)
        last[task] = done
    assert last == {**{r: 2 for r in map_a.room_names()}, "upper": 5}
