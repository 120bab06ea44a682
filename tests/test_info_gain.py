"""The information-gain questioner (``greedy_info``): the entropy maths by hand, the region
quadrature against a brute-force grid, negligible questions left out, and episodes with it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cnr.experiment.agents import DESCRIPTIONS, HierarchyAgent, make_agent
from cnr.experiment.episode import Episode, EpisodeParams, EpisodeSeeds, StepInput
from cnr.experiment.info_agent import GreedyInfo
from cnr.experiment.info_gain import (
    MIN_GAIN_NATS,
    QuestionRanker,
    expected_posterior_entropies,
    information_gain,
    room_question_gain,
)
from cnr.experiment.names import BASELINES
from cnr.experiment.runner import run_experiment
from maps.model import Map
from policies.belief.codebook import Codebook, StatementSource, make_statement
from policies.belief.filter_step import fusion_step, initial_belief
from policies.belief.params import FusionParams
from policies.mixtures.gaussian import GaussianMixture

E = 0.15  # FusionParams().human_error

# Three rooms with P = (0.5, 0.3, 0.2), operator wrong with e = 0.15. Asking "inside room R?"
# with R sharp: P(yes | R) = 1 - e = 0.85, P(yes | other) = e = 0.15. H(prior) = 1.029653.
#   R = A (0.5): P(yes) = 0.15 + 0.7 * 0.5 = 0.50
#       P(.|yes) = (0.425, 0.045, 0.030) / 0.50 = (0.85, 0.09, 0.06)          H = 0.523661
#       P(.|no)  = (0.075, 0.255, 0.170) / 0.50 = (0.15, 0.51, 0.34)          H = 0.994769
#       E[H] = 0.5 * 0.523661 + 0.5 * 0.994769 = 0.759215    gain = 0.270438
#   R = B (0.3): P(yes) = 0.15 + 0.7 * 0.3 = 0.36
#       P(.|yes) = (0.075, 0.255, 0.030) / 0.36 = (0.208333, 0.708333, 0.083333)  H = 0.778133
#       P(.|no)  = (0.425, 0.045, 0.170) / 0.64 = (0.664063, 0.070313, 0.265625)  H = 0.810650
#       E[H] = 0.36 * 0.778133 + 0.64 * 0.810650 = 0.798944  gain = 0.230709
#   R = C (0.2): P(yes) = 0.15 + 0.7 * 0.2 = 0.29
#       P(.|yes) = (0.075, 0.045, 0.170) / 0.29 = (0.258621, 0.155172, 0.586207)  H = 0.951960
#       P(.|no)  = (0.425, 0.255, 0.030) / 0.71 = (0.598592, 0.359155, 0.042254)  H = 0.808651
#       E[H] = 0.29 * 0.951960 + 0.71 * 0.808651 = 0.850210  gain = 0.179443
# (Check: the gain is also h(P(yes)) - h(e), h the binary entropy: h(0.5) - h(0.15) = 0.270438.)
# So asking about A is entropy-optimal, then B, then C.
HAND_P = (0.5, 0.3, 0.2)
HAND_EXPECTED_H = (0.7592149213106192, 0.7989439070768627, 0.8502104192778845)
HAND_GAIN = (0.2704380927539545, 0.23070910698771097, 0.1794425947866891)
HAND_ROOMS = ("study", "library", "kitchen")  # map A rooms far enough apart for sharp mixands


def _point_belief(world: Map, weights: dict[str, float], sd: float = 0.01) -> GaussianMixture:
    """Tiny Gaussians at the rooms' centroids (>= 0.75 m = 75 sd from any wall on map A), so
    the exact room masses are the weights to rounding."""
    rooms = list(weights)
    means = np.array([world.room(r).centroid_xy for r in rooms])
    covs = np.repeat((sd * sd * np.eye(2))[None], len(rooms), axis=0)
    return GaussianMixture(np.log([weights[r] for r in rooms]), means, covs).normalized()


def _real_belief(world: Map) -> GaussianMixture:
    """A belief the fusion made: the initial tiling, then "not in the hallway", then "in
    front of the chair" (library), each with a step of robber motion."""
    cb = Codebook(world, FusionParams())
    b = initial_belief(world, FusionParams().initial_mixands)
    pose = (world.cop_start.x_m, world.cop_start.y_m, world.cop_start.heading_rad)
    for positive, rel, ref in ((False, "inside", "hallway"), (True, "in front of", "chair")):
        st = make_statement(world, positive, rel, ref, StatementSource.PUSH)
        b = fusion_step(b, StepInput(pose, [st], None), cb).belief
    return b


def test_hand_computed_room_questions():
    p = np.array(HAND_P)
    for r in range(3):
        assert room_question_gain(p, r, E) == pytest.approx(HAND_GAIN[r], abs=1e-9)
        ell = np.full(3, E)
        ell[r] = 1 - E
        assert expected_posterior_entropies(p, ell)[0] == pytest.approx(HAND_EXPECTED_H[r],
                                                                        abs=1e-9)
        # The mutual-information form of the same number.
        py = E + (1 - 2 * E) * p[r]
        h = lambda t: -t * math.log(t) - (1 - t) * math.log(1 - t)  # noqa: E731
        assert information_gain(p, ell) == pytest.approx(h(py) - h(E), abs=1e-12)


def test_agent_picks_the_entropy_optimal_question(map_a):
    belief = _point_belief(map_a, dict(zip(HAND_ROOMS, HAND_P, strict=True)))
    # Sharp rooms, room questions only: exactly the hand-computed case.
    ranker = QuestionRanker(map_a, room_model="indicator", object_rooms=0)
    ranked = ranker.rank(belief)
    assert [s.reference for s, _ in ranked] == list(HAND_ROOMS)  # the other rooms gain 0
    assert all(s.relation == "inside" and s.source is StatementSource.PULL for s, _ in ranked)
    for (_, gain), want in zip(ranked, HAND_GAIN, strict=True):
        assert gain == pytest.approx(want, abs=1e-9)
    agent = GreedyInfo(map_a, room_model="indicator", object_rooms=0)
    d = agent.decide(belief, map_a.cop_start)
    assert [q.reference for q in d.questions] == list(HAND_ROOMS)
    assert d.search_room == "study"
    # With object questions too, none beats its own room's question (data processing), so the
    # best question is still "inside the study"; the fusion's soft room model keeps the order.
    for model in ("indicator", "softmax"):
        full = QuestionRanker(map_a, room_model=model, min_gain=0.0).rank(belief)
        assert full[0][0].reference == "study"
        room_order = [s.reference for s, _ in full
                      if s.relation == "inside" and s.reference in HAND_ROOMS]
        assert room_order == list(HAND_ROOMS)
        gain = {(s.relation, s.reference): g for s, g in full}
        for s, g in full:
            room = "" if s.relation == "inside" else map_a.object(s.reference).room
            if room in HAND_ROOMS:  # (an empty room's objects gain a little by the leak of
                # their soft regions through its walls: "right of the fern" 0.003 nats here)
                assert g <= gain[("inside", room)] + 1e-9, s.text()


def test_object_question_gain_matches_a_fine_grid(map_a):
    """Each candidate's gain against a 1 cm midpoint grid of the whole map (the density, each
    question's softmax and the room of every cell), with the entropies written out here.
    Tolerance 2e-5 nats (and 1e-3 relative): the quadrature agrees to ~5e-7 on object
    questions and ~1e-5 on the steeper room models, near the grid's own error."""
    belief = _real_belief(map_a)
    assert belief.size >= 15
    ranker = QuestionRanker(map_a, min_gain=0.0)
    ranked = ranker.rank(belief)
    objects = [(s, g) for s, g in ranked if s.relation != "inside"]
    assert len(objects) >= 10 and max(g for _, g in objects) > 0.01

    h = 0.01
    x0, y0, x1, y1 = map_a.bounds
    gx, gy = np.meshgrid(np.arange(x0 + h / 2, x1, h), np.arange(y0 + h / 2, y1, h))
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    w = np.exp(belief.log_w - belief.log_total)
    dens = np.zeros(len(pts))
    for wk, mu, cov in zip(w, belief.means, belief.covs, strict=True):
        d = pts - mu
        q = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)
        dens += wk * np.exp(-0.5 * q) / (2 * np.pi * math.sqrt(np.linalg.det(cov)))
    room = np.full(len(pts), -1)
    for r, rm in enumerate(map_a.rooms):  # map A's rooms are boxes on the grid's lines
        bx0, by0, bx1, by1 = rm.bounds
        room[(pts[:, 0] > bx0) & (pts[:, 0] < bx1) & (pts[:, 1] > by0) & (pts[:, 1] < by1)] = r
    p_room = np.array([dens[room == r].sum() for r in range(len(map_a.rooms))])
    cb = Codebook(map_a, FusionParams())

    def grid_gain(statement) -> float:
        lik = cb.likelihood(statement)
        yes = E + (1 - 2 * E) * lik.model.label_prob(pts, lik.classes)  # P(yes | x)
        joint_yes = np.array([(dens * yes)[room == r].sum() for r in range(len(p_room))])
        joint_no = p_room - joint_yes
        total = p_room.sum()
        ent = lambda v: float(-(v[v > 0] * np.log(v[v > 0])).sum())  # noqa: E731
        expected = (joint_yes.sum() * ent(joint_yes / joint_yes.sum())
                    + joint_no.sum() * ent(joint_no / joint_no.sum())) / total
        return ent(p_room / total) - expected

    checked = [*objects[:8], next((s, g) for s, g in ranked if s.relation == "inside")]
    for s, g in checked:
        want = grid_gain(s)
        assert g == pytest.approx(want, abs=2e-5, rel=1e-3), s.text()


def test_gains_agree_with_what_the_fusion_does(map_a):
    """Fuse each answer with the real fusion (VB) and take the exact room masses after it:
    the expected entropy drop it delivers is close to the softmax model's gain (the VB step's
    own approximations), and the sharp-room closed form overstates room questions (1.6-2.2x)."""
    from dataclasses import replace

    from policies.belief.filter_step import fuse
    from policies.belief.room_probability import exact_mass

    belief = _real_belief(map_a)
    cb = Codebook(map_a, FusionParams())
    soft = QuestionRanker(map_a, min_gain=0.0).rank(belief)
    sharp = dict(QuestionRanker(map_a, room_model="indicator", min_gain=0.0).rank(belief))
    ent = lambda v: float(-(v[v > 0] * np.log(v[v > 0])).sum())  # noqa: E731
    rooms = lambda gm: np.array(list(exact_mass(gm, map_a).values()))  # noqa: E731
    prior = rooms(belief) / rooms(belief).sum()
    best_object = next((s, g) for s, g in soft if s.relation != "inside")
    for st, gain in [*soft[:4], best_object]:
        expected = 0.0
        for answer in (True, False):
            post, log_ev = fuse(belief, cb.likelihood(replace(st, positive=answer)))
            # The codebook's likelihood is P(answer | x) / (1 - e): its evidence times 1 - e.
            p_answer = (1 - E) * math.exp(log_ev)
            expected += p_answer * ent(rooms(post) / rooms(post).sum())
        fused_gain = ent(prior) - expected
        assert gain == pytest.approx(fused_gain, rel=0.1, abs=2e-3), st.text()
        if st.relation == "inside":
            assert sharp[st] > 1.3 * fused_gain, st.text()  # 1.6x to 2.2x here


def test_certain_or_impossible_rooms_are_not_asked(map_a):
    # All mass in the study: the room is known, nothing can lower its entropy.
    sure = _point_belief(map_a, {"study": 1.0})
    for model in ("indicator", "softmax"):
        full = QuestionRanker(map_a, room_model=model, min_gain=0.0).rank(sure)
        assert max(g for _, g in full) < 1e-9
        agent = GreedyInfo(map_a, room_model=model)
        assert agent.decide(sure, map_a.cop_start).questions == ()
    # ~1 and ~0: P(study) = 0.9999, P(library) = 1e-4.
    nearly = _point_belief(map_a, {"study": 1 - 1e-4, "library": 1e-4})
    assert room_question_gain([1 - 1e-4, 1e-4], 0, E) < MIN_GAIN_NATS
    assert GreedyInfo(map_a).decide(nearly, map_a.cop_start).questions == ()
    # An even split with a third room at 1e-4: the two are asked about, the third is not, nor
    # any of its objects.
    split = _point_belief(map_a, {"study": 0.5 - 5e-5, "library": 0.5 - 5e-5, "kitchen": 1e-4})
    ranked = QuestionRanker(map_a).rank(split)
    gains = {s.reference: g for s, g in ranked if s.relation == "inside"}
    assert set(gains) == {"study", "library"}
    assert all(g >= MIN_GAIN_NATS for _, g in ranked)
    kitchen_objects = {o.name for o in map_a.objects if o.room == "kitchen"}
    assert not any(s.reference in kitchen_objects for s, _ in ranked)
    loose = dict((s, g) for s, g in QuestionRanker(map_a, min_gain=0.0).rank(split))
    kitchen = make_statement(map_a, True, "inside", "kitchen", StatementSource.PULL)
    assert loose[kitchen] < MIN_GAIN_NATS


class _Recording(Episode):
    """An episode that keeps every statement it fuses."""

    def __init__(self, *args, **kwargs) -> None:
        self.fused: list = []
        super().__init__(*args, **kwargs)

    def _fuse(self, step: StepInput) -> GaussianMixture:
        self.fused.extend(step.statements)
        return super()._fuse(step)


def test_episode_asks_and_fuses_the_agents_questions(map_a):
    agent = make_agent("greedy_info", map_a)
    assert agent.name == "greedy_info" and "greedy_info" in BASELINES
    offered: set = set()
    decide = agent.decide

    def spy(belief, pose):
        d = decide(belief, pose)
        offered.update(d.questions)
        return d

    agent.decide = spy  # type: ignore[method-assign]
    ep = _Recording(map_a, agent, "pull_only", "kitchen", EpisodeSeeds.derive(0, 2, 0),
                    EpisodeParams(max_steps=30, confirm_prob=0.0))
    r = ep.run()
    assert r.questions_asked > 0 and r.answers > 0
    pulls = [s for s in ep.fused if s.source is StatementSource.PULL]
    assert len(pulls) == r.answers
    asked = {(q.relation, q.reference) for q in offered}
    assert all((s.relation, s.reference) in asked for s in pulls)  # answers, yes or no
    assert set(ep._asked_at) <= offered


@pytest.mark.filterwarnings("ignore:No artists with labels")  # no condition runs to plot
def test_greedy_info_runs_as_a_baseline(map_a, tmp_path):
    result = run_experiment(map_a, 1, ["study"], (), ("greedy_info",), 1, tmp_path,
                            params=EpisodeParams(max_steps=12), condition_policy="greedy_ask",
                            plots=True, real_logs=False)
    assert {r.policy for r in result.runs} == {"greedy_info"}
    assert result.runs[0].questions_asked > 0
    assert set(result.summary["baselines"]) == {"greedy_info"}
    assert result.summary["descriptions"]["greedy_info"] == DESCRIPTIONS["greedy_info"]
    assert "greedy_info" in (tmp_path / "runs.csv").read_text()
    assert (tmp_path / "steps_to_capture.png").stat().st_size > 0


def test_never_ask_is_described_as_push_only():
    assert DESCRIPTIONS["never_ask"] == (
        "the hierarchy without questions (= push only under 'both')")


class _LikeliestRoom:
    """A stand-in hierarchy: heads for the room of largest hard-assignment mass (so its moves
    follow the belief, and with it the pushes), ranks the room questions by mass."""

    def __init__(self, world: Map) -> None:
        self.world = world

    def decide(self, belief, pose, n_questions: int, keep_search=None):
        from policies.belief.room_probability import hard_assignment
        from policies.planning.hierarchy import Decision
        from policies.planning.questions import RankedQuestion

        mass = hard_assignment(belief, self.world)
        rooms = sorted(self.world.room_names(), key=lambda r: -mass[r])
        qs = tuple(
            RankedQuestion(make_statement(self.world, True, "inside", r, StatementSource.PULL),
                           f"Is the robber inside the {r}?", -i, "room", 0.0)
            for i, r in enumerate(rooms))[:n_questions]
        goal = self.world.room(rooms[0]).centroid_xy
        return Decision(rooms[0], rooms[0], rooms[0], goal, (goal,), None, qs, ())


def test_never_ask_under_both_is_push_only(map_a):
    """The label's claim: never_ask under "both" runs exactly as the hierarchy under
    "push_only" (same moves, same pushes), seed for seed."""
    p = EpisodeParams(max_steps=40, confirm_prob=0.0)
    for seed in (0, 1):
        seeds = EpisodeSeeds.derive(0, seed, 0)
        never = Episode(map_a, HierarchyAgent(_LikeliestRoom(map_a), ask=False), "both",
                        "library", seeds, p).run()
        push = Episode(map_a, HierarchyAgent(_LikeliestRoom(map_a)), "push_only", "library",
                       seeds, p).run()
        assert never.pushes > 0
        assert (never.steps, never.statements, never.trace) == (
            push.steps, push.statements, push.trace)
