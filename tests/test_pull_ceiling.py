"""The question oracle, ``cnr bench pull-ceiling``'s grid and ``cnr experiment --human``.
Fast: the greedy questioner stands in for the solved hierarchy."""

from __future__ import annotations

import json

import pytest

from cnr.experiment.agents import GreedyRoom
from cnr.experiment.episode import Episode, EpisodeParams, EpisodeSeeds
from cnr.experiment.pull_ceiling import PAIRS, VARIANTS, Variant, run_pull_ceiling
from policies.belief.codebook import StatementSource, make_statement


def _truth_question(world, ep):
    room = world.room_at(ep.robber.x_m, ep.robber.y_m)
    return make_statement(world, True, "inside", room, StatementSource.PULL)


def test_oracle_asks_about_the_true_room_first(map_a):
    seeds = EpisodeSeeds.derive(0, 2, 0)
    ep = Episode(map_a, GreedyRoom(map_a, ask_rooms=2), "pull_only", "library", seeds,
                 EpisodeParams(oracle_room_question=True))
    first = min(ep.human._pending, key=lambda e: e[1])[2]  # the first question asked, at t=0
    assert first == _truth_question(map_a, ep)
    plain = Episode(map_a, GreedyRoom(map_a, ask_rooms=2), "pull_only", "library", seeds,
                    EpisodeParams())
    # The greedy questioner asks about the likeliest rooms but the one it searches: at the
    # start the big kitchen and study, not the library, where the robber is.
    assert _truth_question(map_a, plain) not in {e[2] for e in plain.human._pending}
    # Push only: the human is never asked anything, oracle or not.
    quiet = Episode(map_a, GreedyRoom(map_a, ask_rooms=2), "push_only", "kitchen", seeds,
                    EpisodeParams(oracle_room_question=True))
    assert quiet.human is not None and quiet.human.pending() == 0


def test_oracle_is_asked_again_without_cooldown(map_a):
    # Answers at once: the oracle question is back in the queue at the next step, within
    # the 10 s cooldown that keeps the agent's own questions from repeating.
    from robot_agent.human_params import HumanParams

    p = EpisodeParams(oracle_room_question=True, max_steps=8, confirm_prob=0.0,
                      human=HumanParams(answer_delay_s=0.0))
    ep = Episode(map_a, GreedyRoom(map_a), "pull_only", "kitchen", EpisodeSeeds.derive(0, 1, 0),
                 p)
    assert p.question_cooldown_s > p.max_steps * p.dt_s
    r = ep.run()
    assert r.questions_asked >= 6  # GreedyRoom asks nothing itself: these are the oracle's
    assert all(s.relation == "inside" and s.source == "pull" for s in r.statements)


def test_oracle_answers_say_yes_more_often(map_a):
    def yes_share(oracle: bool) -> float:
        yes = answers = 0
        for seed in range(8):
            ep = Episode(map_a, GreedyRoom(map_a, ask_rooms=2), "pull_only", "study",
                         EpisodeSeeds.derive(0, seed, 0),
                         EpisodeParams(max_steps=40, confirm_prob=0.0,
                                       oracle_room_question=oracle))
            r = ep.run()
            answered = [s for s in r.statements if s.source == "pull"]
            answers += len(answered)
            yes += sum(s.positive for s in answered)
        return yes / answers

    # Questions about where the robber is get "yes" far more often than the greedy ones:
    # about 0.3 against 0.2 here, while most slots still hold the agent's own questions.
    assert yes_share(True) > yes_share(False) + 0.05


def test_oracle_flag_must_be_a_bool():
    with pytest.raises(ValueError, match="oracle_room_question must be true or false"):
        EpisodeParams(oracle_room_question=1)  # type: ignore[arg-type]


def test_variants_change_what_they_say():
    base = EpisodeParams()
    v = Variant("x", "pull_only", oracle_questions=True, perfect_operator=True,
                fast_answers=True).params(base)
    assert v.oracle_room_question and v.human.p_correct == 1.0 and v.human.p_push_wrong == 0.0
    assert v.human.answer_delay_s == base.human.answer_delay_s / 2
    assert Variant("y", "push_only").params(base) == base
    assert [x.name for x in VARIANTS][:3] == ["push_only", "push_only_perfect_operator",
                                               "pull_only"]
    names = {x.name for x in VARIANTS}
    assert all(a in names and b in names for a, b in PAIRS)


def test_pull_ceiling_grid_is_paired_and_complete(map_a):
    out = run_pull_ceiling(map_a, ["kitchen", "study"], 2, None, workers=1,
                           base=EpisodeParams(max_steps=15), policy="greedy_ask")
    assert list(out["variants"]) == [v.name for v in VARIANTS]
    for name, f in out["variants"].items():
        assert f["runs"] == 4 and f["ci95"][0] <= f["mean_steps"] <= f["ci95"][1], name
        assert (f["answers_per_step"] > 0.0) == name.startswith("pull_only"), name
    assert list(out["paired"]) == [f"{a} - {b}" for a, b in PAIRS]
    assert all(d["pairs"] == 4 for d in out["paired"].values())
    json.dumps(out)  # the --json form
    # A grid without push only has nothing to pair with.
    alone = run_pull_ceiling(map_a, ["kitchen"], 1, None, workers=1,
                             base=EpisodeParams(max_steps=5), policy="greedy_ask",
                             variants=VARIANTS[2:3])
    assert alone["paired"] == {} and list(alone["variants"]) == ["pull_only"]


def test_experiment_cli_takes_operator_settings(map_a, tmp_path):
    import typer
    from typer.testing import CliRunner

    from cnr.experiment.cli import register

    app = typer.Typer()
    register(app)

    @app.command("other")
    def _other() -> None: ...

    base = ["experiment", "--map", "mapA", "--out", str(tmp_path / "h"), "--policy",
            "greedy_ask", "--baselines", "", "--conditions", "pull_only", "--max-steps", "10",
            "--workers", "1", "--seeds", "1", "--start-rooms", "kitchen"]
    bad = CliRunner().invoke(app, [*base, "--human", "p_corect=1"])
    assert bad.exit_code == 2 and "unknown field 'p_corect'" in bad.output
    bad = CliRunner().invoke(app, [*base, "--human", "watched_cameras=attic camera"])
    assert bad.exit_code == 2 and "unknown cameras ['attic camera']" in bad.output
    ok = CliRunner().invoke(app, [*base, "--human", "p_correct=1", "--human",
                                  "answer_delay_s=2", "--oracle-questions"])
    assert ok.exit_code == 0, ok.output
    summary = json.loads((tmp_path / "h" / "summary.json").read_text())
    assert summary["human"]["p_correct"] == 1.0 and summary["human"]["answer_delay_s"] == 2.0
    assert summary["oracle_room_question"] is True
