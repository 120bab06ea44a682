"""Without Chromium the checks fail and say why (they skipped 13 browser tests silently)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MISSING = "/nonexistent/chromium"


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "CNR_SKIP_BROWSER"}
    return {**env, "CNR_CHROMIUM": MISSING, **extra}


@pytest.mark.skipif(shutil.which("make") is None, reason="make not installed")
def test_make_test_stops_with_a_clear_message() -> None:
    out = subprocess.run(["make", "-s", "browser-check"], cwd=ROOT, env=_env(),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    assert f"Chromium not found at {MISSING}" in out.stderr and "apt-get install" in out.stderr


def test_browser_tests_fail_not_skip_without_chromium() -> None:
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
           "tests/test_web_heatmap.py", "--co"]
    out = subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=120)
    assert out.returncode != 0, out.stdout
    assert f"Chromium not found at {MISSING}" in out.stdout
    skipped = subprocess.run(cmd, cwd=ROOT, env=_env(CNR_SKIP_BROWSER="1"),
                             capture_output=True, text=True, timeout=120)
    assert skipped.returncode in (0, 5), skipped.stdout  # 5: nothing collected
