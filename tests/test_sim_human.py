"""The simulated operator: reproducible, calibrated to its parameters, and always bindable.

Visibility here is a stand-in for the real camera model (robot_agent.sim_world.camera_sees):
a camera sees exactly the points of its own room. Statistical checks use 4-sigma binomial or
Poisson bounds: a correct implementation fails one of them with probability ~6e-5 per check,
and the seeds are fixed, so the tests are deterministic.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maps.model import Camera, Map
from policies.belief.codebook import (
    SIDE_RELATIONS,
    Codebook,
    ReferenceKind,
    Statement,
    StatementSource,
    make_statement,
)
from policies.belief.observation_models import Relation
from policies.belief.params import FusionParams
from robot_agent.human_params import HumanParams
from robot_agent.sim_human import Answer, HumanOutput, Push, SimulatedHuman
from robot_agent.statement_truth import statement_holds

COP = (4.33, 0.29, math.pi)  # mapA's cop start, in the hallway facing west


def room_sees(world: Map) -> Callable[[Camera, tuple[float, float]], bool]:
    """Stand-in visibility: a camera sees its whole room and nothing else."""
    return lambda cam, xy: world.room(cam.room).contains(*xy)


def human(world: Map, seed: int = 0, **kw: Any) -> SimulatedHuman:
    """A human who sees every camera at once and pushes whatever they see, unless ``kw`` turns
    attention on: most tests check the statements, not the scanning."""
    kw.setdefault("camera_dwell_s", None)
    kw.setdefault("p_push_unseen", 1.0)
    return SimulatedHuman(world, HumanParams(**kw), np.random.default_rng(seed), room_sees(world))


def four_sigma_binomial(p: float, n: int) -> float:
    """4 standard deviations of a fraction of ``n`` Bernoulli(p) trials."""
    return 4.0 * math.sqrt(p * (1.0 - p) / n)


def questions(world: Map) -> list[Statement]:
    """Every question the robot can ask on the map (rooms, object sides, cop sides)."""
    book = Codebook(world, FusionParams())
    out = [make_statement(world, True, Relation.INSIDE, r.name, StatementSource.PULL)
           for r in world.rooms]
    for ref in [o.name for o in world.objects] + ["cop"]:
        for rel in SIDE_RELATIONS:
            s = make_statement(world, True, rel, ref, StatementSource.PULL)
            if len(book.region(s, COP)) >= 3:
                out.append(s)
    return out


def ask_all(h: SimulatedHuman, qs: list[Statement], t_s: float) -> None:
    for q in qs:
        h.ask(q, t_s)


def answers(outs: list[HumanOutput]) -> list[Answer]:
    return [o for o in outs if isinstance(o, Answer)]


def random_point_in_rooms(world: Map, rng: np.random.Generator) -> tuple[float, float]:
    room = world.rooms[int(rng.integers(len(world.rooms)))]
    x0, y0, x1, y1 = room.bounds  # mapA's rooms are boxes
    return (float(rng.uniform(x0 + 0.05, x1 - 0.05)), float(rng.uniform(y0 + 0.05, y1 - 0.05)))


def script(h: SimulatedHuman, world: Map) -> list[HumanOutput]:
    """A fixed run: questions every 5 s, polls every 1 s, the robber moving between rooms."""
    rng = np.random.default_rng(99)
    qs = questions(world)
    out: list[HumanOutput] = []
    xy = random_point_in_rooms(world, rng)
    for t in range(200):
        if t % 5 == 0:
            h.ask(qs[int(rng.integers(len(qs)))], float(t))
        if t % 20 == 0:
            xy = random_point_in_rooms(world, rng)
        out += h.poll(float(t), xy, COP)
    return out


def test_same_seed_same_behaviour(map_a: Map) -> None:
    a = script(human(map_a, seed=3), map_a)
    b = script(human(map_a, seed=3), map_a)
    c = script(human(map_a, seed=4), map_a)
    assert len(a) > 40  # the script does produce output (40 questions, ~20 pushes)
    assert a == b
    assert a != c


def test_outputs_in_time_order_and_not_early(map_a: Map) -> None:
    h = human(map_a, seed=1, answer_delay_s=5.0, push_rate_per_s=0.5)
    q = make_statement(map_a, True, Relation.INSIDE, "study", StatementSource.PULL)
    h.ask(q, 0.0)
    first = h.poll(0.0, (-2.0, -1.5), COP)
    assert not answers(first)  # an exponential delay is > 0 with probability one
    out = first
    t = 0.0
    while h.pending():
        t += 0.5
        assert t < 200.0, "the answer never came"  # P(Exp(5 s) > 200 s) = e^-40
        out += h.poll(t, (-2.0, -1.5), COP)
    stamps = [o.stamp_s for o in out]
    assert stamps == sorted(stamps)
    assert all(0.0 <= s <= t for s in stamps)
    with pytest.raises(ValueError, match="back in time"):
        h.poll(t - 1.0, (-2.0, -1.5), COP)


def test_answer_accuracy_matches_p_correct_when_seen(map_a: Map) -> None:
    p = 0.8
    h = human(map_a, seed=2, p_correct=p, p_no_answer=0.0, answer_delay_s=0.0,
              push_rate_per_s=0.0)
    rng = np.random.default_rng(7)
    qs = questions(map_a)
    right = total = 0
    for t in range(40):
        xy = random_point_in_rooms(map_a, rng)  # every room has a camera: always seen
        ask_all(h, qs, float(t))
        for a in answers(h.poll(float(t), xy, COP)):
            assert a.value in ("yes", "no")
            truth = statement_holds(map_a, a.question, xy, COP)
            right += (a.value == "yes") == truth
            total += 1
    assert total == 40 * len(qs)
    assert abs(right / total - p) <= four_sigma_binomial(p, total)


def test_no_answer_fraction(map_a: Map) -> None:
    p_skip = 0.3
    h = human(map_a, seed=5, p_no_answer=p_skip, answer_delay_s=1.0, push_rate_per_s=0.0)
    q = make_statement(map_a, True, Relation.IN_FRONT_OF, "desk", StatementSource.PULL)
    n = 3000
    ask_all(h, [q] * n, 0.0)
    got = answers(h.poll(1e6, (-2.0, -1.5), COP))  # far past every delay
    assert len(got) == n
    skipped = sum(a.value is None for a in got) / n
    assert abs(skipped - p_skip) <= four_sigma_binomial(p_skip, n)


def test_answer_delay_is_exponential_with_the_given_mean(map_a: Map) -> None:
    mean_s = 3.0
    h = human(map_a, seed=6, answer_delay_s=mean_s, push_rate_per_s=0.0)
    q = make_statement(map_a, True, Relation.INSIDE, "study", StatementSource.PULL)
    n = 2000
    ask_all(h, [q] * n, 10.0)
    delays = np.array([a.stamp_s - 10.0 for a in answers(h.poll(1e6, (-2.0, -1.5), COP))])
    assert len(delays) == n and np.all(delays >= 0)
    # Exp(mean): standard deviation = mean, so the sample mean has sd mean/sqrt(n).
    assert abs(delays.mean() - mean_s) <= 4 * mean_s / math.sqrt(n)
    # and its median is mean*ln 2: a binomial bound on the fraction below it.
    below = float(np.mean(delays < mean_s * math.log(2)))
    assert abs(below - 0.5) <= four_sigma_binomial(0.5, n)


def test_unseen_robber_watched_room_gets_no_unwatched_gets_nothing(map_a: Map) -> None:
    p, p_unknown = 0.85, 0.9
    h = human(map_a, seed=8, p_correct=p, p_no_answer=0.0, p_no_answer_unknown=p_unknown,
              answer_delay_s=0.0, push_rate_per_s=0.0, watched_cameras=("kitchen camera",))
    robber = (-2.0, -1.5)  # in the study, which nobody watches
    kitchen = make_statement(map_a, True, Relation.INSIDE, "kitchen", StatementSource.PULL)
    fridge = make_statement(map_a, True, Relation.IN_FRONT_OF, "fridge", StatementSource.PULL)
    library = make_statement(map_a, True, Relation.INSIDE, "library", StatementSource.PULL)
    n = 1500
    for q in (kitchen, fridge, library):
        ask_all(h, [q] * n, 0.0)
    got = answers(h.poll(0.0, robber, COP))
    by_ref = {ref: [a.value for a in got if a.question.reference == ref]
              for ref in ("kitchen", "fridge", "library")}
    for ref in ("kitchen", "fridge"):  # the kitchen camera shows an empty kitchen
        no = by_ref[ref].count("no") / n
        assert None not in by_ref[ref]
        assert abs(no - p) <= four_sigma_binomial(p, n), ref
    lib = by_ref["library"]
    assert abs(lib.count(None) / n - p_unknown) <= four_sigma_binomial(p_unknown, n)
    guesses = lib.count("yes") + lib.count("no")
    assert abs(lib.count("yes") / guesses - 0.5) <= four_sigma_binomial(0.5, guesses)


def count_pushes(h: SimulatedHuman, world: Map, duration_s: float, seed: int,
                 ) -> list[tuple[Push, tuple[float, float]]]:
    rng = np.random.default_rng(seed)
    out = []
    for t in np.arange(0.0, duration_s, 1.0):
        xy = random_point_in_rooms(world, rng)
        out += [(o, xy) for o in h.poll(float(t), xy, COP) if isinstance(o, Push)]
    return out


def test_push_rate_matches_the_poisson_rate(map_a: Map) -> None:
    rate, duration = 0.5, 4000.0
    pushes = count_pushes(human(map_a, seed=9, push_rate_per_s=rate), map_a, duration, 1)
    expected = rate * (duration - 1.0)  # polls run from 0 to duration - 1 s
    # A Poisson count has variance = mean (no push is dropped: every room has a camera).
    assert abs(len(pushes) - expected) <= 4 * math.sqrt(expected)
    # Counts per 1 s window are Poisson: their dispersion (variance / mean) is ~1.
    stamps = np.array([p.stamp_s for p, _ in pushes])
    counts = np.bincount(np.floor(stamps).astype(int), minlength=int(duration))
    # Dispersion of n Poisson counts: sd ~ sqrt(2/n) = 0.022 for n = 4000; 4 sigma.
    assert abs(counts.var() / counts.mean() - 1.0) <= 4 * math.sqrt(2 / duration)


@pytest.mark.parametrize("p_wrong", [0.0, 0.25])
def test_push_error_rate(map_a: Map, p_wrong: float) -> None:
    h = human(map_a, seed=10, push_rate_per_s=1.0, p_push_wrong=p_wrong)
    pushes = count_pushes(h, map_a, 1500.0, 2)
    wrong = sum(not statement_holds(map_a, p.statement, xy, COP) for p, xy in pushes)
    if p_wrong == 0.0:
        assert wrong == 0  # a correct push is true by construction
    else:
        assert abs(wrong / len(pushes) - p_wrong) <= four_sigma_binomial(p_wrong, len(pushes))


def test_push_mix_seen_and_unseen(map_a: Map) -> None:
    p_neg = 0.3
    h = human(map_a, seed=11, push_rate_per_s=1.0, p_push_wrong=0.0, p_push_negative=p_neg,
              watched_cameras=("study camera", "kitchen camera", "hallway camera"))
    seen = [(-2.0, -1.5), (-1.0, 2.0), (2.0, 0.2)]  # study, kitchen, hallway
    unseen = [(3.0, -1.5), (3.0, 2.0), (-4.2, -1.5)]  # library, billiard room, dining room
    kinds: dict[str, list[Statement]] = {"seen": [], "unseen": []}
    t = 0.0
    for _ in range(300):
        for label, spots in (("seen", seen), ("unseen", unseen)):
            for xy in spots:
                t += 1.0
                kinds[label] += [o.statement for o in h.poll(t, xy, COP) if isinstance(o, Push)]
    # Unseen: only "not inside <watched room>", as the real operators said.
    assert kinds["unseen"]
    watched = {"study", "kitchen", "hallway"}
    assert all(not s.positive and s.kind is ReferenceKind.ROOM and s.reference in watched
               for s in kinds["unseen"])
    # Seen: negative with p_push_negative, else positive (room, object or cop).
    n = len(kinds["seen"])
    negative = sum(not s.positive for s in kinds["seen"]) / n
    assert abs(negative - p_neg) <= four_sigma_binomial(p_neg, n)
    positive_kinds = {s.kind for s in kinds["seen"] if s.positive}
    assert positive_kinds == {ReferenceKind.ROOM, ReferenceKind.OBJECT, ReferenceKind.COP}
    assert all(s.source is StatementSource.PUSH for s in kinds["seen"] + kinds["unseen"])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), cop_x=st.floats(-4.8, 4.8), cop_y=st.floats(-2.3, 2.3),
       heading=st.floats(-math.pi, math.pi), p_wrong=st.sampled_from([0.0, 0.5, 1.0]))
def test_every_push_binds_in_the_codebook(
    map_a: Map, map_c: Map, seed: int, cop_x: float, cop_y: float, heading: float,
    p_wrong: float,
) -> None:
    cop = (cop_x, cop_y, heading)
    for world in (map_a, map_c):
        book = Codebook(world, FusionParams())
        h = SimulatedHuman(world, HumanParams(push_rate_per_s=2.0, p_push_wrong=p_wrong),
                           np.random.default_rng(seed), room_sees(world))
        rng = np.random.default_rng(seed)
        for t in range(15):
            x0, y0, x1, y1 = world.bounds
            xy = (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)))
            for o in h.poll(float(t), xy, cop):
                assert isinstance(o, Push)
                s = o.statement
                assert s == make_statement(world, s.positive, s.relation, s.reference)
                lik = book.likelihood(s, cop)  # raises CodebookError if it cannot bind
                assert np.all(np.isfinite(lik(np.array([xy]))))


@pytest.mark.parametrize(
    ("field", "value"),
    [("p_correct", 1.5), ("p_correct", -0.1), ("p_no_answer", float("nan")),
     ("p_no_answer_unknown", 2.0), ("answer_delay_s", -1.0), ("push_rate_per_s", math.inf),
     ("p_push_wrong", "often"), ("p_push_negative", True), ("p_push_object", -1),
     ("p_push_cop", 1.01), ("watched_cameras", "study camera"),
     ("watched_cameras", ("study camera", "study camera")), ("watched_cameras", ())],
)
def test_invalid_params_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        HumanParams(**{field: value})  # type: ignore[arg-type]


def test_unknown_camera_and_bad_inputs(map_a: Map) -> None:
    with pytest.raises(ValueError, match=r"watched_cameras.*attic camera"):
        human(map_a, watched_cameras=("attic camera",))
    h = human(map_a)
    with pytest.raises(ValueError, match="t_s"):
        h.poll(math.nan, (0.0, 0.0), COP)
    with pytest.raises(ValueError, match="robber_xy"):
        h.poll(0.0, (0.0,), COP)
    with pytest.raises(TypeError, match="Statement"):
        h.ask("Is the robber in the study?", 0.0)  # type: ignore[arg-type]


def test_attention_scans_the_cameras_then_tracks_the_robber(map_a: Map) -> None:
    dwell = 2.0
    h = human(map_a, seed=4, camera_dwell_s=dwell, push_rate_per_s=2.0, p_push_wrong=0.0,
              p_push_negative=0.0)
    kitchen = (-1.0, 2.0)
    assert h.attended_camera is not None
    order = [c.name for c in h.cameras]
    start = order.index(h.attended_camera.name)
    target = order.index("kitchen camera")
    hops = (target - start) % len(order)
    before: list[Push] = []
    after: list[Push] = []
    watched: list[str] = []
    for t in np.arange(0.0, 40.0, 0.5):
        outs = h.poll(float(t), kitchen, COP)
        assert h.attended_camera is not None
        watched.append(h.attended_camera.name)
        found = h.attended_camera.name == "kitchen camera"
        (after if found else before).extend(o for o in outs if isinstance(o, Push))
    # One camera per dwell, in map order, until the kitchen's; then it stays there.
    first = watched.index("kitchen camera")
    assert first == pytest.approx(hops * dwell / 0.5, abs=1)
    assert set(watched[first:]) == {"kitchen camera"}
    # Scanning: only "not inside <the room on screen>", all true; found: where it is.
    assert all(not p.statement.positive and p.statement.reference != "kitchen" for p in before)
    assert after and all(p.statement.positive for p in after)


def test_an_answer_moves_attention_to_the_room_asked_about(map_a: Map) -> None:
    h = human(map_a, seed=5, camera_dwell_s=1000.0, answer_delay_s=0.0, push_rate_per_s=0.0)
    q = make_statement(map_a, True, Relation.INSIDE, "kitchen", StatementSource.PULL)
    h.ask(q, 0.0)
    h.poll(0.5, (-1.0, 2.0), COP)
    assert h.attended_camera is not None and h.attended_camera.name == "kitchen camera"


def test_a_quiet_human_pushes_nothing_while_the_robber_is_out_of_view(map_a: Map) -> None:
    h = human(map_a, seed=6, camera_dwell_s=1000.0, p_push_unseen=0.0, push_rate_per_s=2.0)
    assert h.attended_camera is not None
    room = h.attended_camera.room
    elsewhere = next(r for r in map_a.rooms if r.name != room).centroid_xy
    outs = [o for t in range(50) for o in h.poll(float(t), elsewhere, COP)]
    assert outs == []
    with pytest.raises(ValueError, match="camera_dwell_s"):
        HumanParams(camera_dwell_s=0.0)
