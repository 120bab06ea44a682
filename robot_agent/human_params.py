"""The simulated operator's settings (``HumanParams``) and the cameras they watch.

Defaults are calibrated on the real map-A logs (``cnr bench sim-calibration`` puts the
simulation's rates beside the logs'); :mod:`robot_agent.sim_human` is the operator itself.
"""

from __future__ import annotations

from dataclasses import dataclass

from maps.model import Camera, Map
from policies.param_checks import check_numbers

__all__ = ["HumanParams", "watched_cameras"]

_PROBABILITIES = (
    "p_correct", "p_no_answer", "p_no_answer_unknown", "p_push_wrong", "p_push_negative",
    "p_push_object", "p_push_cop", "p_push_unseen",
)


@dataclass(frozen=True, slots=True)
class HumanParams:
    """How the simulated operator behaves. Probabilities in [0, 1]; times in seconds."""

    # Chance that an answer the human can give is right. Checked against the crisp truth
    # (robot_agent.statement_truth), 36 of the 44 real mapA answers were right (0.82).
    p_correct: float = 0.85
    # Chance of not answering a question the cameras could answer (busy, missed it).
    p_no_answer: float = 0.1
    # Chance of not answering a question the cameras cannot answer (else a coin-flip guess).
    p_no_answer_unknown: float = 0.9
    # Mean of the exponential delay between a question and its answer [s]. With the
    # experiment's three questions waiting at a time, 6 s gives the 0.41 answers per policy
    # step of the real pull-only runs (cnr bench sim-calibration).
    answer_delay_s: float = 6.0
    # Rate at which pushes fall due [1/s] (some are then not made, see p_push_unseen). With
    # the attention below, 0.3 gives the 0.23 pushes per policy step of the real push-only
    # runs, a step of theirs taking about 1 s (cnr bench sim-calibration).
    push_rate_per_s: float = 0.3
    # Chance that a push is false: 5 of the 36 real mapA pushes were (0.14).
    p_push_wrong: float = 0.15
    # While the robber is seen, chance that a push says where it is not (another watched room):
    # 10 of the 36 real mapA pushes were negative.
    p_push_negative: float = 0.28
    # Of the positive pushes, the share about the cop and (of the rest) about the nearest
    # object: of the 26 positive real mapA pushes, 9 named the cop, 4 an object, 13 a room.
    p_push_cop: float = 0.35
    p_push_object: float = 0.24
    # Camera names the human watches; None: every camera on the map.
    watched_cameras: tuple[str, ...] | None = None
    # Time on each camera while scanning for the robber [s]; None: all cameras at once. With
    # p_push_unseen, fitted to the real push-only runs: 28% of pushes negative (logs: 10/36)
    # and the first push that places the robber at step 9.2 on average (logs: 11, 30 and 7,
    # median 11; cnr bench sim-calibration's first_positive_push_step_mean).
    camera_dwell_s: float | None = 3.0
    # Chance that a push falling due while the robber is out of view is made (a "not inside"
    # statement), else the human keeps quiet and keeps looking.
    p_push_unseen: float = 0.15

    def __post_init__(self) -> None:
        # camera_dwell_s: None, or a positive time.
        unset = ("camera_dwell_s",) if self.camera_dwell_s is None else ()
        check_numbers(self, skip=("watched_cameras", *unset), positive=("camera_dwell_s",),
                      unit_interval=_PROBABILITIES)
        cams = self.watched_cameras
        if cams is not None:
            if isinstance(cams, str) or not all(isinstance(c, str) and c for c in cams):
                raise ValueError(
                    f"HumanParams.watched_cameras must be a tuple of camera names, got {cams!r}"
                )
            if not cams:
                raise ValueError("HumanParams.watched_cameras names no camera (None: all of "
                                 "them)")
            if len(set(cams)) != len(cams):
                raise ValueError(f"HumanParams.watched_cameras has duplicates: {cams!r}")
            object.__setattr__(self, "watched_cameras", tuple(cams))


def watched_cameras(world: Map, params: HumanParams) -> tuple[Camera, ...]:
    """The cameras of ``world`` that ``params`` watches; ``ValueError`` naming any it does
    not have."""
    names = [c.name for c in world.cameras]
    wanted = params.watched_cameras if params.watched_cameras is not None else names
    unknown = [c for c in wanted if c not in names]
    if unknown:
        raise ValueError(
            f"HumanParams.watched_cameras: unknown cameras {unknown} on map {world.name!r}; "
            f"cameras: {names}"
        )
    return tuple(c for c in world.cameras if c.name in wanted)
