"""The numerical core (policies/) loads no web, database, Zenoh or viser code."""

from __future__ import annotations

import pkgutil
import subprocess
import sys
from pathlib import Path

import policies

FORBIDDEN = ("fastapi", "starlette", "uvicorn", "zenoh", "viser", "sqlite3", "httpx", "pydantic")


def test_policies_imports_no_io_libraries() -> None:
    modules = [m.name for m in pkgutil.walk_packages(policies.__path__, "policies.")]
    assert len(modules) > 5, modules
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
    assert out.stdout.strip() == "", f"policies pulled in: {out.stdout.strip()}"
