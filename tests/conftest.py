"""Shared fixtures: the bundled maps and the bundled real logs."""

from __future__ import annotations

from pathlib import Path

import pytest

from maps import bundled_map_path
from maps.loader import load_map
from maps.model import Map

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
