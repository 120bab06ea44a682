"""The ``greedy_info`` baseline: greedy room search that asks the questions of largest expected
information gain about the robber's room (the Cops and Robots 1.x rule; the maths in
:mod:`cnr.experiment.info_gain`)."""

from __future__ import annotations

from cnr.experiment.agents import AgentDecision, GreedyRoom
from cnr.experiment.info_gain import MIN_GAIN_NATS, QuestionRanker, RoomModel
from cnr.experiment.names import GREEDY_INFO
from maps.model import Map, Pose2D
from policies.belief.params import FusionParams
from policies.mixtures.gaussian import GaussianMixture

__all__ = ["GreedyInfo"]


class GreedyInfo(GreedyRoom):
    """Greedy room search (``GreedyRoom``: drive to the room of largest exact mass, sweep it)
    that asks the questions of largest expected information gain about the robber's room
    (``QuestionRanker``), best first; the episode asks as many as its free slots allow."""

    def __init__(self, world: Map, params: FusionParams | None = None, *,
                 room_model: RoomModel = "softmax", object_rooms: int | None = None,
                 min_gain: float = MIN_GAIN_NATS) -> None:
        super().__init__(world)
        self.name = GREEDY_INFO
        self.ranker = QuestionRanker(world, params, room_model=room_model,
                                     object_rooms=object_rooms, min_gain=min_gain)

    def decide(self, belief: GaussianMixture, cop_pose: Pose2D) -> AgentDecision:
        move = super().decide(belief, cop_pose)
        questions = tuple(st for st, _ in self.ranker.rank(belief))
        return AgentDecision(move.path_xy, questions, move.search_room)
