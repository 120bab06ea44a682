"""One simulated run, step by step: what the agent decided, asked and heard, where the cop and
the robber were (``cnr trace``).

The agent is wrapped so that every decision is recorded as the episode makes it (its search
room, path goal and questions, best first); the episode's own trace gives the truth per step
and its statement records what was fused when. Nothing here changes the run: the same seed
gives the same steps as in ``cnr experiment``.
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass
from typing import Any

from cnr.experiment.agents import Agent, AgentDecision
from cnr.experiment.episode import EpisodeParams, EpisodeResult, EpisodeSeeds
from maps.model import Map, Pose2D
from policies.mixtures.gaussian import GaussianMixture


@dataclass(frozen=True, slots=True)
class DecisionRecord:
    """One decision: the cop's room, the room it searches, where it drives, what it would ask."""

    step: int
    cop_room: str | None
    search_room: str | None
    goal_xy: tuple[float, float] | None
    questions: tuple[str, ...]


class TracingAgent:
    """``agent``, with each decision recorded in :attr:`decisions`."""

    def __init__(self, agent: Agent, world: Map) -> None:
        self.agent, self.world = agent, world
        self.name = agent.name
        self.decisions: list[DecisionRecord] = []

    def decide(self, belief: GaussianMixture, cop_pose: Pose2D) -> AgentDecision:
        d = self.agent.decide(belief, cop_pose)
        goal = d.path_xy[-1] if d.path_xy else None
        self.decisions.append(DecisionRecord(
            len(self.decisions), self.world.room_at(cop_pose.x_m, cop_pose.y_m),
            d.search_room, None if goal is None else (float(goal[0]), float(goal[1])),
            tuple(q.text() for q in d.questions)))
        return d


def trace_run(world: Map, agent: Agent, condition: str, start_room: str, seed: int,
              params: EpisodeParams | None = None, entropy: int = 0,
              start_index: int = 0) -> tuple[EpisodeResult, list[dict[str, Any]]]:
    """Run one episode and return its result and one row per step: the truth (rooms of the
    cop and the robber), the decision taken after the step, and the statements fused."""
    from dataclasses import replace

    from cnr.experiment.episode import Episode

    p = replace(params or EpisodeParams(), record_trace=True)
    tracer = TracingAgent(agent, world)
    seeds = EpisodeSeeds.derive(entropy, seed, start_index)
    result = Episode(world, tracer, condition, start_room, seeds, p, seed).run()
    fused: dict[int, list[str]] = {}
    for s in result.statements:
        text = f"{s.source}: {'' if s.positive else 'not '}{s.relation} {s.reference}"
        fused.setdefault(s.step, []).append(text)
    rows = []
    for i, rec in enumerate(result.trace):
        step = i + 1
        decision = tracer.decisions[step] if step < len(tracer.decisions) else None
        rows.append({
            "step": step,
            "robber_room": world.room_at(*rec.robber_xy),
            "cop_room": world.room_at(rec.cop_pose[0], rec.cop_pose[1]),
            "detected": rec.detected,
            "fused": fused.get(step, []),
            "decision": None if decision is None else asdict(decision),
        })
    first = asdict(tracer.decisions[0]) if tracer.decisions else None
    return result, [{"step": 0, "decision": first}, *rows]


def switches(rows: list[dict[str, Any]]) -> dict[str, int]:
    """How often the search room changed, and how often in a step that fused an answer."""
    rooms = [r["decision"]["search_room"] for r in rows if r.get("decision")]
    steps = [r for r in rows if r.get("decision")]
    n = sum(1 for a, b in itertools.pairwise(rooms) if a != b)
    on_answer = sum(1 for prev, row in itertools.pairwise(steps)
                    if row["decision"]["search_room"] != prev["decision"]["search_room"]
                    and any(f.startswith("pull") for f in row.get("fused", [])))
    return {"search_room_switches": n, "switches_on_an_answer": on_answer}
