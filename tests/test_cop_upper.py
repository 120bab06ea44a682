"""The cop-aware upper POMDP (policies.planning.cop_room_pomdp) and the hierarchy's "cop" mode."""

from __future__ import annotations

import numpy as np
import pytest

from maps.model import Door, Map, Pose2D, Room
from policies.mixtures.gaussian import GaussianMixture
from policies.planning.cop_room_pomdp import (
    CopUpperParams,
    build_cop_pomdp,
    cop_beliefs,
    cop_room_belief,
    decode_action,
    effective_target,
    hop_steps,
    solve_cop,
)
from policies.planning.discrete_pomdp import DiscretePOMDP
from policies.planning.hierarchy import HierarchyParams
from policies.planning.pbvi import exact_value_iteration, lookahead_q, sup_distance


def corridor() -> Map:
    """Three 2 m x 2 m rooms in a row, a-b-c, doors in the middle of the shared walls."""
    rooms = tuple(
        Room(name, ((x, 0.0), (x + 2.0, 0.0), (x + 2.0, 2.0), (x, 2.0)))
        for name, x in (("a", 0.0), ("b", 2.0), ("c", 4.0))
    )
    doors = (Door("ab", ("a", "b"), (2.0, 0.7), (2.0, 1.3)),
             Door("bc", ("b", "c"), (4.0, 0.7), (4.0, 1.3)))
    return Map("corridor", (0.0, 0.0, 6.0, 2.0), rooms, doors, (), (), Pose2D(1.0, 1.0, 0.0),
               "0" * 64)


@pytest.fixture(scope="module")
def world() -> Map:
    return corridor()


@pytest.fixture(scope="module")
def model(world: Map) -> DiscretePOMDP:
    return build_cop_pomdp(world, CopUpperParams(step_m=0.5))


def test_model_checker_passes_and_rows_sum_to_one(world: Map, model: DiscretePOMDP) -> None:
    # DiscretePOMDP's checker ran in the constructor; check the sums again here.
    assert model.n_states == 10 and model.n_actions == 9 and model.n_observations == 6
    np.testing.assert_allclose(model.T.sum(axis=2), 1.0, atol=1e-12)
    np.testing.assert_allclose(model.O.sum(axis=2), 1.0, atol=1e-12)
    assert np.all(model.T >= 0) and np.all(model.R <= 0)
    # The captured state is absorbing, costs nothing and is seen.
    assert np.all(model.T[:, -1, -1] == 1.0) and np.all(model.R[-1] == 0.0)
    assert np.all(model.O[:, -1, model.observation_index("det|none")] == 1.0)


def test_map_a_model_is_valid(map_a: Map) -> None:
    m = build_cop_pomdp(map_a)
    n = len(map_a.room_names())
    assert m.T.shape == (n * n, n * n + 1, n * n + 1)
    np.testing.assert_allclose(m.T.sum(axis=2), 1.0, atol=1e-12)


def test_moves_are_hops_and_undefined_targets_search(world: Map, model: DiscretePOMDP) -> None:
    assert effective_target(world, "a", "c") == "a"
    assert effective_target(world, "a", "b") == "b"
    # From cop in a, "go c" is the same action as "search a".
    go_c = model.action_index("go:c|ask:a")
    stay = model.action_index("go:a|ask:a")
    np.testing.assert_array_equal(model.T[go_c, :3], model.T[stay, :3])  # cop in a
    np.testing.assert_array_equal(model.R[:3, go_c], model.R[:3, stay])
    # A hop a -> b lands with the cop in b (or caught), never elsewhere.
    go_b = model.action_index("go:b|ask:a")
    s = model.state_index("cop:a|robber:c")
    live = model.T[go_b, s, :-1].reshape(3, 3)
    assert live[[0, 2]].sum() == 0.0 and live[1].sum() > 0.0
    # A hop lasts longer than a search step: it costs more.
    assert model.R[s, go_b] < model.R[s, stay] < 0.0
    k_out, k_in = hop_steps(world, "a", "b", 0.5)
    assert (k_out, k_in) == (2, 2)


def test_detection_only_where_the_cop_is(world: Map, model: DiscretePOMDP) -> None:
    p = CopUpperParams(step_m=0.5)
    stay = model.action_index("go:a|ask:a")
    # Robber surely in the cop's room: caught with p_search after robber's step that keeps it.
    s = model.state_index("cop:a|robber:a")
    assert model.T[stay, s, -1] == pytest.approx(p.p_stay * p.p_search)
    # Robber two rooms away: no capture in one search step.
    s = model.state_index("cop:a|robber:c")
    assert model.T[stay, s, -1] == 0.0


def test_policy_moves_toward_robber_and_searches_its_room(world: Map,
                                                          model: DiscretePOMDP) -> None:
    rooms = world.room_names()
    pol = solve_cop(model, 3, np.random.default_rng(0), n_beliefs=60, max_iterations=200,
                    tol=1e-4)

    def target(cop: str, robber: str) -> str:
        b = cop_room_belief(rooms, cop, np.eye(3)[rooms.index(robber)])
        q = lookahead_q(model, pol, b)
        t, _ = decode_action(rooms, int(np.argmax(q)))
        return effective_target(world, cop, t)

    assert target("a", "c") == "b"  # two rooms away: move toward it
    assert target("c", "a") == "b"
    assert target("a", "a") == "a"  # in the cop's room: search it
    assert target("b", "b") == "b"
    assert target("a", "b") == "b"


def test_pbvi_matches_exact_value_iteration() -> None:
    # A two-room map: 5 states, 4 actions; exact VI is cheap.
    rooms = (Room("a", ((0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0))),
             Room("b", ((2.0, 0.0), (4.0, 0.0), (4.0, 2.0), (2.0, 2.0))))
    w = Map("pair", (0.0, 0.0, 4.0, 2.0), rooms, (Door("ab", ("a", "b"), (2.0, 0.7),
                                                        (2.0, 1.3)),),
            (), (), Pose2D(1.0, 1.0, 0.0), "0" * 64)
    # A coarse model (large step, fast detection, short horizon) so exact VI converges fast.
    m = build_cop_pomdp(w, CopUpperParams(step_m=1.0, p_search=0.5, p_pass=0.5,
                                          step_discount=0.8))
    exact = exact_value_iteration(m, tol=1e-4, max_iterations=200)
    pbvi = solve_cop(m, 2, np.random.default_rng(1), n_beliefs=60, max_iterations=300,
                     tol=1e-6, per_room=20)
    pts = cop_beliefs(2, 20, np.random.default_rng(2))
    gap = exact.values(pts) - pbvi.values(pts)
    # PBVI is a lower bound and close on cop-room-known beliefs.
    assert np.all(gap > -1e-3)
    assert np.max(gap) < 0.05
    assert sup_distance(exact, exact) == 0.0


def test_hierarchy_cop_mode_needs_the_cop_policy(map_a: Map) -> None:
    from policies.planning.policy_store import PolicySet
    from policies.planning.solve_map import solve_policies

    ps, stats = solve_policies(map_a, seed=3, n_beliefs=8, max_iterations=2, cop_upper=True,
                               upper_n_beliefs=20, upper_max_iterations=30, cop_n_beliefs=60,
                               cop_max_iterations=20)
    assert ps.cop_policy is not None and stats["cop_alphas"] >= 1
    d = ps.to_dict()
    assert "cop_upper" in d
    back = PolicySet.from_dict(d, map_a)
    assert back.cop_policy is not None
    np.testing.assert_array_equal(back.cop_policy.alphas, ps.cop_policy.alphas)
    # Old files (no "cop_upper") still load and run in "rooms" mode only.
    old = {k: v for k, v in d.items() if k != "cop_upper"}
    legacy = PolicySet.from_dict(old, map_a)
    assert legacy.cop_policy is None
    legacy.hierarchy(map_a)
    with pytest.raises(Exception, match="cop-aware"):
        legacy.hierarchy(map_a, HierarchyParams(upper="cop"))

    hier = back.hierarchy(map_a, HierarchyParams(upper="cop"))
    rooms = map_a.room_names()
    adj = map_a.adjacency()
    for room in rooms:
        cx, cy = map_a.room(room).centroid_xy
        belief = GaussianMixture(np.zeros(1), np.array([map_a.room(rooms[-1]).centroid_xy]),
                                 0.3 * np.eye(2)[None])
        dec = hier.decide(belief, (cx, cy, 0.0), n_questions=4)
        assert dec.cop_room == room
        assert dec.search_room == room or dec.search_room in adj[room]
        # No room question about the cop's own route.
        route = {room, dec.search_room}
        for q in dec.questions:
            if q.kind == "room":
                assert q.statement.reference not in route
        if dec.search_room == room:
            assert dec.move is not None
        else:
            assert dec.move is None and len(dec.path_xy) >= 1


def test_hierarchy_params_upper_is_checked() -> None:
    assert HierarchyParams().upper == "rooms"
    with pytest.raises(ValueError, match="upper"):
        HierarchyParams(upper="bogus")  # type: ignore[arg-type]


def test_lookahead_from_pose_at_the_centroid_is_the_models(world: Map,
                                                           model: DiscretePOMDP) -> None:
    from policies.planning.cop_room_pomdp import lookahead_from_pose

    rooms = world.room_names()
    params = CopUpperParams(step_m=0.5)
    pol = solve_cop(model, 3, np.random.default_rng(0), n_beliefs=40, max_iterations=30,
                    tol=1e-3)
    rng = np.random.default_rng(4)
    for cop in rooms:
        b = rng.dirichlet(np.ones(3))
        q_model = lookahead_q(model, pol, cop_room_belief(rooms, cop, b))
        q_pose = lookahead_from_pose(world, params, model, pol, cop,
                                     world.room(cop).centroid_xy, b)
        np.testing.assert_allclose(q_pose, q_model, atol=1e-9)
    # Next to the door to b the hop to b is shorter, so it costs less.
    b = np.eye(3)[2]
    near = lookahead_from_pose(world, params, model, pol, "a", (1.8, 1.0), b)
    far = lookahead_from_pose(world, params, model, pol, "a", (0.2, 1.0), b)
    go_b = model.action_index("go:b|ask:a")
    assert near[go_b] > far[go_b]
