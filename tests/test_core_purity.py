"""The numerical core (policies/) and the map package (maps/) load no web, database, Zenoh or
viser code."""

from __future__ import annotations

import pkgutil
import subprocess
import sys
from pathlib import Path

import maps
import policies

FORBIDDEN = ("fastapi", "starlette", "uvicorn", "zenoh", "viser", "sqlite3", "httpx", "pydantic")


def test_policies_and_maps_import_no_io_libraries() -> None:
    modules = [m.name for pkg in (policies, maps)
               for m in pkgutil.walk_packages(pkg.__path__, f"{pkg.__name__}.")]
    assert len(modules) > 40, modules
    code = (
        "import importlib, sys\n"
        f"for m in {modules!r}: importlib.import_module(m)\n"
        f"bad = [f for f in {FORBIDDEN!r} if f in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert out.stdout.strip() == "", f"policies/maps pulled in: {out.stdout.strip()}"
