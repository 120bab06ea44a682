"""The hierarchical policy (policies.planning.hierarchy) on mapA with cheaply solved policies."""

from __future__ import annotations

import dataclasses
import inspect
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cnr.bench.hierarchy import bench_hierarchy, bench_solve_scaling, deployed_settings
from maps.model import Map
from policies.belief.codebook import ReferenceKind, Statement, StatementSource, make_statement
from policies.belief.room_probability import exact_mass
from policies.mixtures.gaussian import GaussianMixture
from policies.planning.hierarchy import Decision, HierarchicalPolicy, HierarchyParams
from policies.planning.policy_store import PolicySet
from policies.planning.questions import merge_questions
from policies.planning.room_graph_pomdp import build_upper_pomdp
from policies.planning.room_paths import room_path
from policies.planning.solve_map import solve_policies


@pytest.fixture(scope="module")
def policy_set(map_a: Map) -> PolicySet:
    # Tiny settings: these tests check the plumbing and geometry, not policy quality.
    ps, _ = solve_policies(map_a, seed=3, n_beliefs=8, max_iterations=2, upper_n_beliefs=20,
                           upper_max_iterations=30)
    return ps


@pytest.fixture(scope="module")
def hier(map_a: Map, policy_set: PolicySet) -> HierarchicalPolicy:
    return policy_set.hierarchy(map_a)


def blob(xy: tuple[float, float], var_m2: float = 0.05) -> GaussianMixture:
    return GaussianMixture(np.zeros(1), np.array([xy]), var_m2 * np.eye(2)[None])


def check_questions(d: Decision, n: int) -> None:
    assert len(d.questions) <= n
    statements = [q.statement for q in d.questions]
    assert len(set(statements)) == len(statements)
    values = [q.value for q in d.questions]
    assert values == sorted(values, reverse=True)
    for q in d.questions:
        assert q.statement.positive and q.statement.source is StatementSource.PULL
        assert q.kind == ("room" if q.statement.kind is ReferenceKind.ROOM else "object")
        # Normalised advantage in [-1, 0]; object questions lowered by at most 1 more (the
        # chance that the robber is not in their room).
        assert (-1.0 if q.kind == "room" else -2.0) <= q.value <= 0.0


@settings(max_examples=25, deadline=None)
@given(
    means=st.lists(st.tuples(st.floats(-5.0, 5.0), st.floats(-2.5, 2.5)), min_size=1,
                   max_size=4),
    var=st.floats(0.02, 1.0),
    room_i=st.integers(0, 5),
    u=st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0)),
    heading=st.floats(-math.pi, math.pi),
    n=st.integers(0, 5),
)
def test_waypoint_and_path_stay_inside_the_map(
    map_a: Map, hier: HierarchicalPolicy, means: list[tuple[float, float]], var: float,
    room_i: int, u: tuple[float, float], heading: float, n: int,
) -> None:
    k = len(means)
    belief = GaussianMixture(np.full(k, -np.log(k)), np.array(means), np.tile(var * np.eye(2),
                                                                             (k, 1, 1)))
    x0, y0, x1, y1 = map_a.rooms[room_i].bounds
    pose = (x0 + u[0] * (x1 - x0), y0 + u[1] * (y1 - y0), heading)
    d = hier.decide(belief, pose, n)
    assert d.waypoint_xy == d.path_xy[0]
    for p in d.path_xy:
        assert map_a.room_at(*p) is not None, (p, d)
    if d.move is not None:
        assert d.cop_room == d.search_room
        # One step of at most step_m (0.5 m default) from the cop.
        assert math.dist(d.waypoint_xy, pose[:2]) <= 0.5 + 1e-9
    check_questions(d, n)


def test_cop_in_another_room_drives_through_the_doors(map_a: Map, hier: HierarchicalPolicy
                                                      ) -> None:
    belief = blob(map_a.room("library").centroid_xy)
    cop = (*map_a.room("kitchen").centroid_xy, 0.0)
    d = hier.decide(belief, cop, 3)
    assert d.search_room == "library" and d.cop_room == "kitchen" and d.move is None
    assert d.path_xy[-1] == pytest.approx(map_a.room("library").centroid_xy)
    rooms = [map_a.room_at(*p) for p in [cop[:2], *d.path_xy]]
    visited = [r for i, r in enumerate(rooms) if i == 0 or r != rooms[i - 1]]
    assert tuple(visited) == room_path(map_a, "kitchen", "library")
    # Consecutive points share a room or straddle a door and cross it near its midpoint.
    for a, b in zip([cop[:2], *d.path_xy], d.path_xy, strict=False):
        ra, rb = map_a.room_at(*a), map_a.room_at(*b)
        if ra != rb:
            mid = ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2)
            assert any(set(dr.rooms) == {ra, rb} and math.dist(mid, dr.midpoint_xy) < 1e-6
                       for dr in map_a.doors), (a, b)


def test_waypoint_skips_reached_points(map_a: Map, hier: HierarchicalPolicy) -> None:
    belief = blob(map_a.room("library").centroid_xy)
    full = hier.decide(belief, (*map_a.room("kitchen").centroid_xy, 0.0), 0).path_xy
    # Standing 5 cm from the first waypoint (within reach_m = 0.15 m): aim at the next one.
    near = (full[0][0] + 0.05, full[0][1], 0.0)
    d = hier.decide(belief, near, 0)
    assert d.waypoint_xy == full[1]


def test_cop_in_the_search_room_follows_the_room_policy(
    map_a: Map, hier: HierarchicalPolicy, policy_set: PolicySet
) -> None:
    c = map_a.room("library").centroid_xy
    belief = blob((c[0] + 1.0, c[1]))
    d = hier.decide(belief, (*c, 0.0), 6)
    assert d.search_room == "library" and d.move is not None
    # The same 4-D belief built by hand: cop N(c, 0.01 I), robber the blob.
    means = np.array([[c[0], c[1], c[0] + 1.0, c[1]]])
    covs = np.diag([0.01, 0.01, 0.05, 0.05])[None]
    expected = policy_set.room_policies["library"].best_action(
        GaussianMixture(np.zeros(1), means, covs))
    assert d.move == expected.move
    step = 0.5 * np.asarray(d.move.unit_xy)
    assert d.waypoint_xy == pytest.approx((c[0] + step[0], c[1] + step[1]), abs=1e-12)
    objects = {o.name for o in map_a.objects if o.room == "library"}
    assert {q.statement.reference for q in d.questions if q.kind == "object"} <= objects
    assert any(q.kind == "object" for q in d.questions)
    check_questions(d, 6)


def test_step_is_clipped_at_the_wall(map_a: Map, hier: HierarchicalPolicy) -> None:
    from policies.planning.room_pomdp import Move

    x1 = map_a.room("library").bounds[2]
    p = hier.clip_step("library", (x1 - 0.2, -1.5), Move.EAST, 0.5)
    assert p == pytest.approx((x1 - 0.05, -1.5), abs=1e-12)  # wall_margin_m = 0.05
    assert hier.clip_step("library", (x1 - 0.01, -1.5), Move.EAST, 0.5) == (x1 - 0.01, -1.5)


def test_room_belief_is_the_exact_mass(map_a: Map, hier: HierarchicalPolicy) -> None:
    belief = GaussianMixture(np.log([0.3, 0.7]), np.array([[1.0, -0.5], [-3.5, 1.0]]),
                             np.array([0.4 * np.eye(2), 0.2 * np.eye(2)]))
    mass = exact_mass(belief, map_a)
    total = sum(mass.values())
    # Same quadrature both ways, only the summation order differs.
    np.testing.assert_allclose(hier.room_belief(belief),
                               [mass[r] / total for r in map_a.room_names()], atol=1e-12)


def test_merge_is_invariant_to_each_policys_scale(map_a: Map, hier: HierarchicalPolicy) -> None:
    d = hier.decide(blob((3.0, -1.0)), (3.0, -1.5, 0.0), 10)
    rooms = [(q.statement, q.text, q.raw_value) for q in d.questions if q.kind == "room"]
    objs = [(q.statement, q.text, q.raw_value) for q in d.questions if q.kind == "object"]
    scaled = [(s, t, 1e3 * v - 7.0) for s, t, v in rooms]
    a, b = merge_questions(scaled, objs, 10), merge_questions(rooms, objs, 10)
    assert [q.statement for q in a] == [q.statement for q in b]
    # (v - best) / spread after an affine map: equal up to rounding of 1e3-scaled values.
    np.testing.assert_allclose([q.value for q in a], [q.value for q in b], atol=1e-9)
    assert merge_questions(rooms, objs, 0) == ()


def test_object_questions_count_for_their_rooms_probability(map_a: Map) -> None:
    def mk(rel: str, ref: str) -> Statement:
        return make_statement(map_a, True, rel, ref, StatementSource.PULL)

    rooms = [(mk("inside", r), r, v) for r, v in
             (("study", 3.0), ("kitchen", 2.0), ("library", 1.5), ("hallway", 1.0))]
    objs = [(mk("in front of", "desk"), "desk", 0.7), (mk("behind", "desk"), "behind", 0.2)]

    def order(p: float) -> list[str]:
        return [q.text for q in merge_questions(rooms, objs, 10, p)]

    # Sure of the room: the paper's one room and one object question first.
    assert order(1.0)[:2] == ["study", "desk"]
    # Half sure: the best object question (advantage 0 - 0.5) after the room questions at
    # -0.5 or better (study 0, kitchen -0.5: a tie goes to the room), before library (-0.75).
    assert order(0.5) == ["study", "kitchen", "desk", "library", "hallway", "behind"]
    # The robber surely elsewhere: every room question first.
    assert order(0.0)[:4] == ["study", "kitchen", "library", "hallway"]
    q = {x.text: x for x in merge_questions(rooms, objs, 10, 0.5)}
    assert q["desk"].value == pytest.approx(-0.5) and q["desk"].raw_value == 0.7
    with pytest.raises(ValueError, match="object_room_prob must be in"):
        merge_questions(rooms, objs, 3, 1.5)


def test_decide_weighs_object_questions_by_the_search_rooms_belief(
    map_a: Map, hier: HierarchicalPolicy
) -> None:
    # 60 % of the robber in the library (east of its centroid, where the cop stands), 40 % in
    # the kitchen: the cop searches the library, and it holds the robber with p = 0.6 only.
    lib, kit = map_a.room("library").centroid_xy, map_a.room("kitchen").centroid_xy
    belief = GaussianMixture(np.log([0.6, 0.4]), np.array([[lib[0] + 1.0, lib[1]], kit]),
                             np.array([0.05 * np.eye(2)] * 2))
    d = hier.decide(belief, (*lib, 0.0), 100)  # n large: every question, so lists are whole
    assert d.search_room == "library" and d.cop_room == "library"
    p = dict(d.room_belief)["library"]
    # The blobs' means lie >= 3.3 sigma inside their rooms' walls: the mass outside is < 1e-3.
    assert p == pytest.approx(0.6, abs=1e-3)
    rooms = [q for q in d.questions if q.kind == "room"]
    objs = [q for q in d.questions if q.kind == "object"]
    assert objs, "the cop is in the search room: there must be object questions"
    raw = np.array([q.raw_value for q in objs])
    best, spread = raw.max(), raw.max() - raw.min()
    for q in objs:
        # The normalised advantage in [-1, 0], lowered by the chance 1 - p that the robber is
        # not in the library (merge_questions' docstring); 1e-9: float rounding only.
        u = (q.raw_value - best) / spread if spread > 0 else 0.0
        assert q.value == pytest.approx(u - (1.0 - p), abs=1e-9), q.text
    # By hand: the best object question is worth 0 - (1 - 0.6) = -0.4 ...
    assert max(q.value for q in objs) == pytest.approx(-0.4, abs=1e-3)  # p's tolerance above
    # ... so it comes after every room question better than -0.4 (here: the kitchen, the
    # other room holding the robber; the cop's own room is not asked about), not second as it
    # would be at p = 1.
    first_obj = next(i for i, q in enumerate(d.questions) if q.kind == "object")
    better_rooms = [q.text for q in rooms if q.value >= -(1.0 - p)]  # ties: rooms first
    assert [q.text for q in d.questions[:first_obj]] == better_rooms
    assert "Is the robber inside the kitchen?" in better_rooms
    assert "Is the robber inside the library?" not in {q.text for q in rooms}


def test_no_room_question_about_the_cops_own_route(map_a: Map, policy_set: PolicySet) -> None:
    # The robber surely in the kitchen, the cop in the study: it drives study -> hallway ->
    # kitchen, and asks about none of those rooms (their answers would come when it is
    # there anyway); with ask_on_route it may.
    kit = map_a.room("kitchen").centroid_xy
    belief = GaussianMixture(np.zeros(1), np.array([kit]), np.array([0.05 * np.eye(2)]))
    study = map_a.room("study").centroid_xy
    route = set(room_path(map_a, "study", "kitchen"))
    assert {"study", "kitchen"} <= route and len(route) >= 3
    d = policy_set.hierarchy(map_a).decide(belief, (*study, 0.0), 100)
    assert d.search_room == "kitchen"
    asked = {q.statement.reference for q in d.questions if q.kind == "room"}
    assert asked and not asked & route, asked
    loose = policy_set.hierarchy(map_a, HierarchyParams(ask_on_route=True))
    asked_all = {q.statement.reference for q in loose.decide(belief, (*study, 0.0), 100).questions
                 if q.kind == "room"}
    assert route <= asked_all


def test_bad_inputs_give_clear_errors(map_a: Map, hier: HierarchicalPolicy,
                                      policy_set: PolicySet) -> None:
    b2 = blob((0.0, 0.0))
    b4 = GaussianMixture(np.zeros(1), np.zeros((1, 4)), np.eye(4)[None])
    with pytest.raises(ValueError, match="2-D"):
        hier.decide(b4, (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"cop_pose \(9\.0, 9\.0\) lies in no room"):
        hier.decide(b2, (9.0, 9.0, 0.0))
    with pytest.raises(ValueError, match="cop_pose must be finite"):
        hier.decide(b2, (0.0, float("nan"), 0.0))
    with pytest.raises(ValueError, match="n_questions"):
        hier.decide(b2, (0.0, 0.0, 0.0), -1)
    upper = build_upper_pomdp(map_a, policy_set.upper_params)
    rooms = dict(policy_set.room_policies)
    kitchen = rooms.pop("kitchen")
    with pytest.raises(ValueError, match=r"missing room policies for \['kitchen'\]"):
        HierarchicalPolicy(map_a, upper, policy_set.upper_policy, rooms)
    with pytest.raises(ValueError, match=r"unknown room\(s\) \['pantry'\]"):
        HierarchicalPolicy(map_a, upper, policy_set.upper_policy,
                           {**rooms, "kitchen": kitchen, "pantry": kitchen})
    with pytest.raises(ValueError, match=r"room_policies\['study'\] is the policy of room"):
        HierarchicalPolicy(map_a, upper, policy_set.upper_policy, {**rooms, "kitchen": kitchen,
                                                                    "study": kitchen})
    bad = dataclasses.replace(kitchen, params={**kitchen.params, "room.step_m": -0.5})
    with pytest.raises(ValueError, match=r"room\.step_m = -0\.5; need a positive step"):
        HierarchicalPolicy(map_a, upper, policy_set.upper_policy, {**rooms, "kitchen": bad})
    with pytest.raises(ValueError, match=r"HierarchyParams\.reach_m must be positive"):
        HierarchyParams(reach_m=-0.1)
    with pytest.raises(ValueError, match="room_belief"):
        HierarchyParams(room_belief="soft")  # type: ignore[arg-type]
    far = GaussianMixture(np.zeros(1), np.array([[50.0, 50.0]]), 0.01 * np.eye(2)[None])
    with pytest.raises(ValueError, match="no mass inside any room"):
        hier.decide(far, (0.0, 0.0, 0.0))


def test_hard_assignment_option(map_a: Map, policy_set: PolicySet) -> None:
    h = policy_set.hierarchy(map_a, HierarchyParams(room_belief="hard"))
    # A mixand centred in the hallway, broad enough to spill into the kitchen: all its weight
    # goes to the hallway under the paper's rule.
    b = h.room_belief(blob((0.0, 0.25), 0.5))
    assert b[map_a.room_names().index("hallway")] == 1.0


def test_bench_hierarchy_times_both_branches(map_a: Map, policy_set: PolicySet) -> None:
    out = bench_hierarchy(map_a, policy_set, n_samples=10, seed=1)
    assert out["all"]["n"] == 10
    assert out["in_room"]["n"] + out["path"]["n"] == 10
    assert out["in_room"]["n"] >= 1 and out["all"]["median_ms"] > 0


def test_deployed_scaling_settings_are_cnr_solves() -> None:
    # The --deployed figure must time what `cnr solve` runs: its CLI defaults.
    from cnr.solve_cli import solve
    cli = {k: p.default for k, p in inspect.signature(solve).parameters.items()}
    d = deployed_settings()
    assert d == {"n_beliefs": 80, "max_iterations": 30, "tol": 0.05, "workers": 2,
                 "upper_n_beliefs": 200, "upper_max_iterations": 300}
    assert (cli["n_beliefs"], cli["iterations"], cli["tol"], cli["workers"],
            cli["upper_beliefs"], cli["upper_iterations"]) == (
        d["n_beliefs"], d["max_iterations"], d["tol"], d["workers"], d["upper_n_beliefs"],
        d["upper_max_iterations"])


def test_bench_solve_scaling_counts_every_iteration(map_a: Map) -> None:
    seen: dict[str, tuple[int, int]] = {}
    out = bench_solve_scaling(map_a, n_beliefs=4, max_iterations=1, upper_n_beliefs=8,
                              upper_max_iterations=3,
                              progress=lambda name, d, n: seen.__setitem__(name, (d, n)))
    assert (out["base"]["rooms"], out["doubled"]["rooms"]) == (6, 12)
    # Finished maps report done == total: every room's iterations and the upper's.
    assert seen == {"mapA": (6 + 3, 6 + 3), "mapA-doubled": (12 + 3, 12 + 3)}
    assert out["settings"]["n_beliefs"] == 4 and out["settings"]["workers"] == 1
    with pytest.raises(ValueError, match="unknown settings \\['beliefs'\\]"):
        bench_solve_scaling(map_a, beliefs=3)


def test_search_room_has_hysteresis(map_a: Map, hier: HierarchicalPolicy) -> None:
    # Belief split evenly between library and kitchen: a near-tie. Whichever room was being
    # searched stays the search room; a clear winner still takes over.
    lib, kit = map_a.room("library").centroid_xy, map_a.room("kitchen").centroid_xy
    covs = 0.05 * np.eye(2)[None].repeat(2, 0)
    even = GaussianMixture(np.log([0.5, 0.5]), np.array([lib, kit]), covs)
    cop = (*map_a.room("hallway").centroid_xy, 0.0)
    free = hier.decide(even, cop, 0).search_room
    other = "kitchen" if free == "library" else "library"
    assert hier.decide(even, cop, 0, keep_search=other).search_room == other
    clear = blob(lib)
    assert hier.decide(clear, cop, 0, keep_search="kitchen").search_room == "library"
