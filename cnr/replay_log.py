"""Reading experiment logs for replay: the testbed's JSON format.

A log has ``map``, ``condition``, ``run`` and ``steps``; each step has ``cop_pose`` and
``robber_pose`` (``[x_m, y_m, heading_rad]`` or null), ``observations`` (the interface's
strings) and optionally ``authors_belief`` (a 4-D mixture over [cop_x, cop_y, robber_x,
robber_y] with ``weights``, ``means``, ``covariances``). Errors name the file, the field and the
value.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from policies.mixtures.gaussian import GaussianMixture, from_weights, marginal

#: The real testbed runs bundled with the package, one folder per map.
BUNDLED_LOGS = Path(__file__).parent / "data" / "logs"


class LogError(ValueError):
    """A log file that cannot be replayed; the message names file, field and reason."""


Pose = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class LogStep:
    index: int
    cop_pose: Pose | None
    robber_pose: Pose | None
    observations: tuple[str, ...]
    authors_belief: GaussianMixture | None  # robber marginal, 2-D
    detected: bool = False


@dataclass(frozen=True, slots=True)
class ReplayLog:
    path: str
    map_name: str
    condition: str
    run: str
    steps: tuple[LogStep, ...]


def _pose(value: Any, where: str) -> Pose | None:
    if value is None:
        return None
    if not isinstance(value, list | tuple) or len(value) < 2:
        raise LogError(f"{where}: expected [x_m, y_m, heading_rad], got {value!r}")
    try:
        nums = [float(v) for v in value[:3]] + [0.0] * (3 - len(value[:3]))
    except (TypeError, ValueError):
        raise LogError(f"{where}: pose entries must be numbers, got {value!r}") from None
    if not all(math.isfinite(v) for v in nums):
        raise LogError(f"{where}: pose entries must be finite, got {value!r}")
    return (nums[0], nums[1], nums[2])


def _authors_belief(value: Any, where: str) -> GaussianMixture | None:
    if not value:
        return None
    try:
        w = np.asarray(value["weights"], dtype=float)
        mu = np.asarray(value["means"], dtype=float)
        cov = np.asarray(value["covariances"], dtype=float)
        gm = from_weights(w, mu, cov)
    except (KeyError, TypeError, ValueError) as err:
        raise LogError(f"{where}: not a mixture with weights/means/covariances ({err})") from None
    if gm.dim == 4:
        return marginal(gm, [2, 3])
    if gm.dim == 2:
        return gm
    raise LogError(f"{where}: belief must be over 2 or 4 state components, got {gm.dim}")


def load_log(path: str | Path) -> ReplayLog:
    """Load and validate one log; nothing half-loads."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except OSError as err:
        raise LogError(f"{p}: cannot read ({err.strerror})") from None
    except json.JSONDecodeError as err:
        raise LogError(f"{p}: not JSON ({err.msg} at line {err.lineno})") from None
    if not isinstance(data, dict) or not isinstance(data.get("steps"), list):
        raise LogError(f"{p}: steps: expected a list of steps")
    steps = []
    for i, raw in enumerate(data["steps"]):
        where = f"{p}: steps[{i}]"
        if not isinstance(raw, dict):
            raise LogError(f"{where}: expected an object, got {type(raw).__name__}")
        obs = raw.get("observations") or []
        if not isinstance(obs, list) or not all(isinstance(o, str) for o in obs):
            raise LogError(f"{where}.observations: expected a list of strings")
        steps.append(
            LogStep(
                index=int(raw.get("step", i)),
                cop_pose=_pose(raw.get("cop_pose"), f"{where}.cop_pose"),
                robber_pose=_pose(raw.get("robber_pose"), f"{where}.robber_pose"),
                observations=tuple(obs),
                authors_belief=_authors_belief(
                    raw.get("authors_belief"), f"{where}.authors_belief"
                ),
                detected=bool(raw.get("detected", False)),
            )
        )
    return ReplayLog(
        path=str(p),
        map_name=str(data.get("map", "")),
        condition=str(data.get("condition", "")),
        run=str(data.get("run", "")),
        steps=tuple(steps),
    )


def bundled_logs(map_name: str = "mapA") -> list[Path]:
    """The real runs bundled for ``map_name`` (none for a map the testbed did not log)."""
    return sorted((BUNDLED_LOGS / map_name).glob("*.json"))
