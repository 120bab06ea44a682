"""The room-level POMDP model: actions, observation models, reward, parameter checks."""

from __future__ import annotations

import numpy as np
import pytest

from maps.model import Map
from policies.belief.codebook import Codebook, make_statement
from policies.belief.observation_models import Relation
from policies.belief.params import FusionParams
from policies.planning.room_pomdp import Move, Question, RoomPOMDP, RoomPOMDPParams


def test_kitchen_actions_are_moves_times_reachable_questions(map_a: Map) -> None:
    model = RoomPOMDP.build(map_a, "kitchen")
    # The mars poster hangs on the north wall facing south: "behind" it is outside the room.
    assert Question("mars poster", Relation.BEHIND) not in model.questions
    assert Question("fridge", Relation.IN_FRONT_OF) in model.questions
    assert {q.reference for q in model.questions if q} == {"mars poster", "fridge"}
    assert len(model.actions) == len(Move) * len(model.questions)


def test_question_models_use_the_fusion_steepness(map_a: Map) -> None:
    fusion = FusionParams(relation_steepness_per_m=3.0, viewcone_steepness_per_m=6.0)
    model = RoomPOMDP.build(map_a, "study", fusion=fusion)
    for qm in model.question_models:
        assert qm is not None
        norms = np.linalg.norm(qm.weights[1:], axis=1)
        np.testing.assert_allclose(norms, 3.0)  # unit normals times k, exact up to round-off
        assert not np.any(qm.weights[:, :2])  # the robber's position only
    norms = np.linalg.norm(model.viewcone_model.weights[1:, 2:], axis=1)
    np.testing.assert_allclose(norms, 6.0)


def test_viewcone_depends_on_the_relative_position_only(map_a: Map) -> None:
    model = RoomPOMDP.build(map_a, "kitchen")
    s = np.array([[-2.0, 1.5, -1.8, 1.6], [-2.0, 1.5, -0.5, 1.5]])
    shifted = s + np.array([3.0, -1.0, 3.0, -1.0])
    np.testing.assert_allclose(model.p_detect(s), model.p_detect(shifted), rtol=1e-12)
    near, far = model.p_detect(s)
    # Independent evaluation of the square's softmax at d = robber - cop = (0.2, 0.1):
    # P(inside) = 1 / (1 + sum_faces exp(k (signed distance to the face))).
    fusion = model.fusion
    half = 0.5 * np.sqrt(fusion.viewcone_range_m**2 * fusion.viewcone_half_fov_rad)
    k = fusion.viewcone_steepness_per_m
    dist = np.array([0.2 - half, -0.2 - half, 0.1 - half, -0.1 - half])
    want = fusion.detect_prob / (1.0 + np.exp(k * dist).sum())
    assert near == pytest.approx(want, rel=1e-9)  # same formula, round-off only
    assert far < 0.05 * near  # 1.3 m off, 0.8 m beyond the face at 4 /m


def test_answers_use_the_live_fusions_likelihood(map_a: Map) -> None:
    model = RoomPOMDP.build(map_a, "kitchen")
    q = model.questions.index(Question("fridge", Relation.IN_FRONT_OF))
    fridge = np.array(map_a.object("fridge").centroid_xy)
    pts = np.array([[0.0, 0.0, fridge[0], fridge[1] + 0.8], [0.0, 0.0, 1.0, 2.0]])
    e = model.human_error
    statement = make_statement(map_a, True, "in front of", "fridge")
    live = Codebook(map_a, model.fusion).likelihood(statement)(pts[:, 2:])
    # The codebook's floor form is P(yes|x) / (1 - e): planning and fusion agree exactly.
    np.testing.assert_allclose(model.p_yes(q, pts), (1 - e) * live, rtol=1e-12)
    assert model.p_yes(q, pts)[0] > 0.4
    # Far away only errors remain (plus the soft 2.5 /m faces' tail, under 1%).
    assert model.p_yes(q, pts)[1] == pytest.approx(e, abs=0.01)


def test_reward_peaks_where_the_move_brings_the_cop_onto_the_robber(map_a: Map) -> None:
    params = RoomPOMDPParams()
    model = RoomPOMDP.build(map_a, "kitchen", params)
    east = model.moves.index(Move.EAST)
    reward = model.rewards[east]
    cop = np.array([-2.0, 1.75])
    step = np.array([params.step_m, 0.0])
    hit = np.concatenate([cop, cop + step])[None]
    behind = np.concatenate([cop, cop - step])[None]
    apart = np.concatenate([cop, cop + 6 * step])[None]
    # The grid sum is flat to ~5% inside the room (the room is 1.5 cells tall).
    assert reward.evaluate(hit)[0] == pytest.approx(params.reward_weight, rel=0.1)
    assert reward.evaluate(behind)[0] < 0.3 * reward.evaluate(hit)[0]
    assert reward.evaluate(apart)[0] < 1e-4  # 3 m apart with sd = 0.5 m: exp(-18)-small


def test_unknown_room_is_a_clear_error(map_a: Map) -> None:
    with pytest.raises(ValueError, match=r"unknown room 'attic'.*kitchen"):
        RoomPOMDP.build(map_a, "attic")


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"step_m": -0.5}, "step_m"),
        ({"discount": 1.0}, "discount"),
        ({"reward_radius_m": 0.0}, "reward_radius_m"),
        ({"max_mixands_per_alpha": 2.5}, "max_mixands_per_alpha"),
        ({"robber_process_var_m2": float("nan")}, "robber_process_var_m2"),
        ({"transition": ((1.0, 0.0), (0.0, 1.0))}, "transition"),
        ({"transition": tuple(tuple(0.0 for _ in range(4)) for _ in range(4))}, "transition"),
    ],
)
def test_bad_parameters_name_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ValueError, match=f"RoomPOMDPParams.{field}"):
        RoomPOMDPParams(**kwargs)  # type: ignore[arg-type]
