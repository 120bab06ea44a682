"""Parameters of the belief fusion, with the physical reasoning behind each default.

Defaults come from the testbed's description (Turtlebot cop with a forward camera, a robber
moving about 0.2-0.4 m per policy step, a human watching security cameras who is sometimes
wrong), not from fitting the replay logs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from policies.param_checks import check_numbers


@dataclass(frozen=True, slots=True)
class FusionParams:
    """Everything the fusion step needs besides the map; all lengths in metres."""

    # Robber random walk per policy step, per axis [m^2]. A step of ~0.3 m has per-axis
    # variance ~0.045 m^2; the robber walks with purpose (displacements grow faster than a
    # random walk's), so twice that keeps the belief honest over several steps.
    robber_process_var_m2: float = 0.1
    # Steepness of room models [1/m]: walls are sharp, people's judgement at a doorway is not.
    room_steepness_per_m: float = 4.0
    # Steepness of object-side and cop-relative regions [1/m]: these are vague by nature.
    relation_steepness_per_m: float = 2.5
    # How far in front of / behind / beside an object a person still means "in front of" [m].
    relation_depth_m: float = 2.0
    # Cop-relative statements ("behind the cop") reach further: the cop is seen from far.
    cop_relation_depth_m: float = 3.0
    # Cop footprint treated as a box of this side [m] (Turtlebot ~0.35 m).
    cop_size_m: float = 0.4
    # Probability that a person's statement or answer is wrong (the paper saw mistakes).
    # Measured on the mapA logs: 13 of their 80 statements are false against the true track
    # (5 of 36 pushes, 8 of 44 answers), and replaying the 12 logs scores best near 0.15
    # (mean log density -3.632, against -3.645 at 0.1 and -3.664 at 0.25).
    human_error: float = 0.15
    # Viewcone: range [m], half field of view [rad] (Kinect-class camera ~57 deg), the chance
    # of detecting a robber that is inside it, and its edge steepness [1/m].
    viewcone_range_m: float = 1.5
    viewcone_half_fov_rad: float = math.radians(30.0)
    detect_prob: float = 0.7
    viewcone_steepness_per_m: float = 4.0
    # Mixture size after each step, and the initial number of mixands tiling the rooms.
    max_mixands: int = 20
    initial_mixands: int = 18
    # Interior walls hold the robber and doors let it through (policies.belief.room_dynamics).
    # False:
    # a free walk reflected only at the map's edge, the fine grid filter's model (benchmarks).
    interior_walls: bool = True

    def __post_init__(self) -> None:
        names = [f.name for f in fields(self)]
        check_numbers(self, skip=("interior_walls",),
                      positive=[n for n in names if n != "human_error"])
        if not 0.0 <= self.human_error < 0.5:
            raise ValueError(
                f"FusionParams.human_error must be in [0, 0.5), got {self.human_error}"
            )
        if not 0.0 < self.detect_prob <= 1.0:
            raise ValueError(f"FusionParams.detect_prob must be in (0, 1], got {self.detect_prob}")
        if self.viewcone_half_fov_rad >= math.pi / 2:
            raise ValueError("FusionParams.viewcone_half_fov_rad must be below pi/2")
        if self.initial_mixands > self.max_mixands:
            raise ValueError("FusionParams.initial_mixands must not exceed max_mixands")
