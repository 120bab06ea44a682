"""The bundled building maps (``cnr-map/1`` YAML files beside this module)."""

from __future__ import annotations

from pathlib import Path

BUNDLED = ("mapA", "mapC")


def bundled_map_path(name: str) -> Path:
    """Path of bundled map ``name`` (e.g. ``"mapA"``); ``ValueError`` for an unknown name."""
    if name not in BUNDLED:
        raise ValueError(f"unknown bundled map {name!r}; available: {', '.join(BUNDLED)}")
    return Path(__file__).with_name(f"{name}.yaml")
