"""The simulated experiment (``cnr experiment``): the paper's four input conditions and three
baselines, run against a simulated world and human kept apart from the agent's models."""

from cnr.experiment.episode import CONDITIONS, EpisodeParams, EpisodeResult, run_episode
from cnr.experiment.runner import ExperimentResult, run_experiment

__all__ = [
    "CONDITIONS",
    "EpisodeParams",
    "EpisodeResult",
    "ExperimentResult",
    "run_episode",
    "run_experiment",
]
