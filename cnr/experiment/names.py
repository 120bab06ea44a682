"""The experiment's names: input conditions and agents (no imports, so the command line can
list them without loading the simulation)."""

from __future__ import annotations

#: The paper's four input conditions.
CONDITIONS = ("no_human", "push_only", "pull_only", "both")
#: The hierarchical POMDP policy, and the baselines it is compared with.
HIERARCHY = "hierarchy"
BASELINES = ("never_ask", "greedy_room", "fixed_sweep", "pomcp", "greedy_info")
#: Greedy room search asking the questions of largest expected information gain about the
#: robber's room (the Cops and Robots 1.x rule; cnr.experiment.info_gain).
GREEDY_INFO = "greedy_info"
#: A heuristic questioner (greedy room search asking about the likeliest rooms): the stand-in
#: for the conditions while no solved hierarchy is available, and in fast tests.
GREEDY_ASK = "greedy_ask"
#: POMCP (pomdp-py) at 100 times the calibrated simulation budget (cnr.experiment.pomcp_agent).
POMCP_100X = "pomcp_100x"
AGENTS = (HIERARCHY, *BASELINES, GREEDY_ASK, POMCP_100X)

__all__ = ["AGENTS", "BASELINES", "CONDITIONS", "GREEDY_ASK", "GREEDY_INFO", "HIERARCHY",
           "POMCP_100X"]
