"""Shared fixtures: the bundled maps, the bundled real logs, and the browser tests' live stack
and browser tab (built by tests/test_web_support.py)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from maps import bundled_map_path
from maps.loader import load_map
from maps.model import Map

if TYPE_CHECKING:
    from test_web_support import Stack, Tab

LOG_DIR = Path(__file__).resolve().parents[1] / "cnr" / "data" / "logs" / "mapA"


@pytest.fixture(scope="session")
def map_a() -> Map:
    return load_map(bundled_map_path("mapA"))


@pytest.fixture(scope="session")
def map_c() -> Map:
    return load_map(bundled_map_path("mapC"))


@pytest.fixture(scope="session")
def log_paths() -> list[Path]:
    paths = sorted(LOG_DIR.glob("*.json"))
    assert len(paths) == 12, f"expected the 12 bundled mapA logs in {LOG_DIR}"
    return paths


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    from test_web_support import live_stack  # skips where the browser tests cannot run

    yield from live_stack(tmp_path_factory)


@pytest.fixture
def tab(stack: Stack) -> Iterator[Tab]:
    from test_web_support import browser_tab

    yield from browser_tab(stack)
