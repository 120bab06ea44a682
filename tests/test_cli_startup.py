"""``cnr --help`` stays fast: building the command line and printing any command's help imports
none of the heavy libraries (they are imported by the commands when they run).

A test of what is imported, not a timing test: on this project's 2-core machines the heavy
imports cost about 1 s (numpy, scipy, numba and the policies alone), the help itself ~0.15 s.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

#: Libraries (and our own packages built on them) that no ``--help`` may import. (pydantic is
#: not among them: typer itself imports it to parse a command's options.)
HEAVY = ("numpy", "scipy", "numba", "matplotlib", "fastapi", "zenoh", "viser", "pyarrow",
         "uvicorn", "PIL", "yaml", "rosbags", "policies", "server")

#: Every command's help, and the bare group's.
HELPS = [
    [], ["replay"], ["solve"], ["experiment"], ["serve"], ["demo"], ["export"], ["robot"],
    ["camera"], ["ros2"], ["maps"], ["maps", "check"], ["maps", "import-cnr2"],
    ["maps", "show"], ["maps", "generate"], ["bench"],
    ["bench", "fusion"], ["bench", "hierarchy"], ["bench", "sim-calibration"],
    ["bench", "pull-ceiling"], ["bench", "pull-accuracy"], ["bench", "solve-scaling"],
    ["bench", "store"], ["bench", "service"], ["bench", "chaos"], ["bench", "generalize"],
    ["bench", "startup"],
]

_PROBE = """
import contextlib, io, json, sys
from cnr.cli import app
codes = []
for args in json.loads(sys.argv[1]):
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        try:
            app([*args, "--help"], prog_name="cnr")
        except SystemExit as e:
            codes.append([args, e.code, "Usage" in out.getvalue()])
heavy = json.loads(sys.argv[2])
loaded = sorted(m for m in sys.modules if m.split(".")[0] in heavy)
print(json.dumps({"codes": codes, "loaded": loaded}))
"""


def test_help_imports_no_heavy_module() -> None:
    proc = subprocess.run([sys.executable, "-c", _PROBE, json.dumps(HELPS), json.dumps(HEAVY)],
                          capture_output=True, text=True, timeout=120, check=True)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["codes"] == [[args, 0, True] for args in HELPS]
    assert result["loaded"] == [], (
        "`cnr --help` imported heavy modules; import them inside the command functions")


def test_spelled_out_defaults_match_their_sources() -> None:
    # The option defaults the CLI modules write out to stay light, against the real ones.
    from cnr import solve_cli
    from policies.planning.room_pomdp import RoomPOMDPParams
    from robot_agent import cli as robot_cli
    from robot_agent import zenoh_config

    pairs = {
        "cnr/solve_cli.py DEFAULT_STEP_M": (solve_cli.DEFAULT_STEP_M, RoomPOMDPParams().step_m),
        "robot_agent/cli.py DEFAULT_ENDPOINT": (robot_cli.DEFAULT_ENDPOINT,
                                                zenoh_config.DEFAULT_ENDPOINT),
    }
    stale = {name: got for name, (got, want) in pairs.items() if got != want}
    assert not stale, f"update these copies to their sources' values: {stale}"


@pytest.mark.parametrize("name", ["CONDITIONS", "EpisodeParams", "run_experiment"])
def test_experiment_package_names_still_import(name: str) -> None:
    import cnr.experiment

    assert getattr(cnr.experiment, name) is not None
    from cnr.experiment import run_episode  # noqa: F401  (from-import through __getattr__)


def test_bench_startup_times_every_help_screen_it_names() -> None:
    from cnr.bench.startup import COMMANDS

    out = subprocess.run([sys.executable, "-m", "cnr", "bench", "startup", "--runs", "1",
                          "--json"], capture_output=True, text=True, check=True, timeout=120)
    figures = json.loads(out.stdout)
    assert figures["runs"] == 1
    for args in COMMANDS:
        t = figures[" ".join(("cnr", *args, "--help"))]
        # A real process start (interpreter + typer) cannot be instant, nor take a minute here.
        assert 0.02 < t["median_s"] <= t["max_s"] < 60
