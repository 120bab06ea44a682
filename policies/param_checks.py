"""The number checks every parameter dataclass makes in its ``__post_init__``."""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import fields
from typing import Any


def check_numbers(params: Any, *, skip: Collection[str] = (), positive: Collection[str] = (),
                  unit_interval: Collection[str] = ()) -> None:
    """Every field of the dataclass ``params`` not in ``skip`` is a finite real number (a bool
    is not) and not negative; those in ``positive`` are > 0 and those in ``unit_interval`` in
    [0, 1]. ``ValueError`` names ``Class.field`` and the value."""
    cls = type(params).__name__
    for f in fields(params):
        if f.name in skip:
            continue
        v = getattr(params, f.name)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"{cls}.{f.name} must be a finite number, got {v!r}")
        if f.name in unit_interval and not 0.0 <= v <= 1.0:
            raise ValueError(f"{cls}.{f.name} must be in [0, 1], got {v!r}")
        if f.name in positive and not v > 0:
            raise ValueError(f"{cls}.{f.name} must be positive, got {v!r}")
        if v < 0:
            raise ValueError(f"{cls}.{f.name} must be positive or zero, got {v!r}")


__all__ = ["check_numbers"]
