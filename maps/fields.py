"""Reading raw YAML values into checked numbers and strings, collecting problems as it goes.

Every reader returns ``None`` (and records a :class:`MapProblem`) instead of raising, so a
loader can report every defect of a file at once.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Final


@dataclass(frozen=True, slots=True)
class MapProblem:
    """One defect of a map file: which file, which field (e.g. ``rooms.study.polygon[1]``), why."""

    file: str
    field: str
    reason: str

    def __str__(self) -> str:
        return f"{self.file}: {self.field}: {self.reason}"


class MapError(Exception):
    """A map failed to load; ``problems`` lists every defect found."""

    def __init__(self, problems: Iterable[MapProblem]) -> None:
        self.problems: list[MapProblem] = list(problems)
        super().__init__("\n".join(str(p) for p in self.problems))


class _Missing:
    def __repr__(self) -> str:
        return "MISSING"


MISSING: Final = _Missing()


def join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _kind(v: Any) -> str:
    if v is None:
        return "nothing (null)"
    return {dict: "a mapping", list: "a list", str: "a string", bool: "a boolean"}.get(
        type(v), type(v).__name__
    )


class Fields:
    """Problem-collecting readers for one source file."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.problems: list[MapProblem] = []

    def add(self, field: str, reason: str) -> None:
        self.problems.append(MapProblem(self.source, field, reason))

    def get(self, d: Mapping[str, Any], key: str, path: str, *, required: bool = True) -> Any:
        """``d[key]``, or MISSING (reported if required)."""
        if key in d:
            return d[key]
        if required:
            self.add(join(path, key), "required field is missing")
        return MISSING

    def known_keys(self, d: Mapping[Any, Any], allowed: Iterable[str], path: str) -> None:
        allowed = tuple(allowed)
        for key in d:
            if key not in allowed:
                self.add(join(path, str(key)), f"unknown field (expected: {', '.join(allowed)})")

    def mapping(self, v: Any, field: str) -> dict[str, Any] | None:
        if v is MISSING:
            return None
        if not isinstance(v, dict):
            self.add(field, f"expected a mapping, got {_kind(v)}")
            return None
        return v

    def seq(self, v: Any, field: str, *, min_len: int = 0) -> list[Any] | None:
        if v is MISSING:
            return None
        if not isinstance(v, list):
            self.add(field, f"expected a list, got {_kind(v)}")
            return None
        if len(v) < min_len:
            self.add(field, f"needs at least {min_len} entries, got {len(v)}")
            return None
        return v

    def text(self, v: Any, field: str, *, lower: bool = False) -> str | None:
        """A non-empty string without surrounding spaces (lower-case if ``lower``)."""
        if v is MISSING:
            return None
        if not isinstance(v, str) or not v.strip():
            self.add(field, f"expected a non-empty string, got {_kind(v)} {v!r}")
            return None
        if v != v.strip():
            self.add(field, f"{v!r} has leading or trailing spaces")
            return None
        if lower and v != v.lower():
            self.add(field, f"{v!r} must be lower-case (names are matched case-sensitively)")
            return None
        return v

    def number(self, v: Any, field: str, *, label: str = "") -> float | None:
        """A finite float. Numeric strings are accepted because YAML 1.1 readers (PyYAML)
        return values such as ``-.745`` as strings."""
        if v is MISSING:
            return None
        prefix = f"{label}: " if label else ""
        x: float | None = None
        if isinstance(v, bool):
            x = None  # bool is an int subclass; `yes` is not a coordinate
        elif isinstance(v, int | float):
            x = float(v)
        elif isinstance(v, str):
            try:
                x = float(v.strip())
            except ValueError:
                x = None
        if x is None:
            self.add(field, f"{prefix}expected a number, got {_kind(v)} {v!r}")
            return None
        if not math.isfinite(x):
            self.add(field, f"{prefix}must be finite, got {v!r}")
            return None
        return x

    def positive(self, v: Any, field: str, *, label: str = "") -> float | None:
        x = self.number(v, field, label=label)
        if x is not None and x <= 0:
            self.add(field, f"{label + ': ' if label else ''}must be > 0, got {x:g}")
            return None
        return x

    def vector(
        self, v: Any, field: str, names: tuple[str, ...] = ("x", "y"), *, positive: bool = False
    ) -> tuple[float, ...] | None:
        """A list of ``len(names)`` numbers, e.g. ``[x, y]``; components reported by name."""
        if v is MISSING:
            return None
        if not isinstance(v, list) or len(v) != len(names):
            self.add(field, f"expected a list [{', '.join(names)}], got {_kind(v)} {v!r}")
            return None
        read = self.positive if positive else self.number
        out = [read(c, field, label=n) for c, n in zip(v, names, strict=True)]
        if any(c is None for c in out):
            return None
        return tuple(c for c in out if c is not None)

    def point(self, v: Any, field: str) -> tuple[float, float] | None:
        p = self.vector(v, field)
        return None if p is None else (p[0], p[1])
