"""The simulated experiment (``cnr experiment``): the paper's four input conditions and the
baselines, run against a simulated world and human kept apart from the agent's models.

The names below are imported on first use (PEP 562), so that importing a light submodule
such as ``cnr.experiment.cli`` (which ``cnr --help`` does) loads neither numpy nor the policies.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from cnr.experiment.episode import EpisodeParams, EpisodeResult, run_episode
    from cnr.experiment.names import CONDITIONS
    from cnr.experiment.runner import ExperimentResult, run_experiment

_SOURCES = {
    "CONDITIONS": "cnr.experiment.names",
    "EpisodeParams": "cnr.experiment.episode",
    "EpisodeResult": "cnr.experiment.episode",
    "run_episode": "cnr.experiment.episode",
    "ExperimentResult": "cnr.experiment.runner",
    "run_experiment": "cnr.experiment.runner",
}

__all__ = [
    "CONDITIONS",
    "EpisodeParams",
    "EpisodeResult",
    "ExperimentResult",
    "run_episode",
    "run_experiment",
]


def __getattr__(name: str) -> Any:
    source = _SOURCES.get(name)
    if source is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(source), name)
    globals()[name] = value
    return value
