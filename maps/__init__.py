"""The bundled building maps (``cnr-map/1`` YAML files beside this module)."""

from __future__ import annotations

from pathlib import Path

BUNDLED = ("mapA", "mapC")


def bundled_map_path(name: str) -> Path:
    """Path of bundled map ``name`` (e.g. ``"mapA"``); ``ValueError`` for an unknown name."""
    if name not in BUNDLED:
        raise ValueError(f"unknown bundled map {name!r}; available: {', '.join(BUNDLED)}")
    return Path(__file__).with_name(f"{name}.yaml")


def resolve_map_path(name_or_path: str | Path) -> Path:
    """A map file path from a command line: a bundled name (``mapA``) unless a file of that
    name exists, else the path as given (its existence is for the loader to check)."""
    path = Path(name_or_path)
    if not path.exists() and str(name_or_path) in BUNDLED:
        return bundled_map_path(str(name_or_path))
    return path
