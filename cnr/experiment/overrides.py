"""``KEY=VALUE`` overrides of a parameter dataclass, as the command line gives them.

``cnr experiment --human p_correct=1 --human answer_delay_s=3`` changes the simulated
operator (``robot_agent.sim_human.HumanParams``) field by field. A value is read as the type
of the field's default: a number, ``none`` for an optional field, and a list separated by
``;`` for a tuple field (``watched_cameras=study camera;hallway camera``). The dataclass
still checks the values it gets, so a probability of 2 is refused by its own message.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import MISSING, fields, replace
from typing import Any, TypeVar

T = TypeVar("T")


def _default(f: Any) -> Any:
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    return None


def _number(option: str, key: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"{option} {key}={text!r}: not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{option} {key}={text!r}: not a finite number")
    return v


def _value(option: str, key: str, text: str, default: Any, optional: bool,
           tuple_field: bool) -> Any:
    if text.strip().lower() == "none":
        if not optional:
            raise ValueError(f"{option} {key}=none: {key} cannot be unset")
        return None
    if isinstance(default, bool):
        low = text.strip().lower()
        if low not in ("true", "false", "1", "0"):
            raise ValueError(f"{option} {key}={text!r}: not true or false")
        return low in ("true", "1")
    if isinstance(default, int):
        v = _number(option, key, text)
        if v != int(v):
            raise ValueError(f"{option} {key}={text!r}: not a whole number")
        return int(v)
    if isinstance(default, tuple) or (default is None and tuple_field):
        return tuple(p.strip() for p in text.split(";") if p.strip())
    if isinstance(default, str):
        return text.strip()
    return _number(option, key, text)  # float fields, and optional floats unset by default


def apply_overrides(params: T, assignments: Sequence[str], option: str = "--set") -> T:
    """``params`` with each ``KEY=VALUE`` of ``assignments`` applied (later ones win).

    ``ValueError`` names the option, the assignment and what is wrong with it: no ``=``, a
    field the dataclass does not have (with the list of those it has), a value that is not of
    the field's type, or one the dataclass itself refuses.
    """
    by_name = {f.name: f for f in fields(params)}  # type: ignore[arg-type]
    changes: dict[str, Any] = {}
    for item in assignments:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"{option} {item!r}: expected KEY=VALUE")
        f = by_name.get(key)
        if f is None:
            raise ValueError(f"{option} {item!r}: unknown field {key!r}; fields: "
                             f"{', '.join(by_name)}")
        default = _default(f)
        optional = default is None or "None" in str(f.type)
        changes[key] = _value(option, key, text, default, optional,
                              str(f.type).startswith("tuple"))
    try:
        return replace(params, **changes)  # type: ignore[type-var]
    except (TypeError, ValueError) as e:
        raise ValueError(f"{option}: {e}") from None


__all__ = ["apply_overrides"]
