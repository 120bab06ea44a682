"""``KEY=VALUE`` overrides of a parameter dataclass, as the command line gives them.

``cnr experiment --human p_correct=1 --human answer_delay_s=3`` changes the simulated
operator (``robot_agent.human_params.HumanParams``) field by field. A value is read as the
field's annotated type: a number, ``true``/``false``, a string, ``none`` for an optional field,
and a list separated by ``;`` for a tuple field (``watched_cameras=study camera;hallway
camera``). The dataclass still checks the values it gets, so a probability of 2 is refused by
its own message.
"""

from __future__ import annotations

import math
import types
from collections.abc import Sequence
from dataclasses import fields, replace
from typing import Any, TypeVar, Union, get_args, get_origin, get_type_hints

T = TypeVar("T")


def _split_optional(tp: Any) -> tuple[Any, bool]:
    """``X | None`` (or ``Optional[X]``) -> ``(X, True)``; anything else -> ``(tp, False)``."""
    if get_origin(tp) in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], len(args) < len(get_args(tp))
    return tp, False


def _scalar(option: str, key: str, text: str, tp: Any) -> Any:
    """``text`` as a ``bool``, ``int``, ``float`` or ``str``; ``ValueError`` naming it else."""
    t = text.strip()
    if tp is bool:  # before int: a bool is an int
        if t.lower() not in ("true", "false", "1", "0"):
            raise ValueError(f"{option} {key}={text!r}: not true or false")
        return t.lower() in ("true", "1")
    if tp is str:
        return t
    if tp in (int, float):
        try:
            v = float(t)
        except ValueError:
            raise ValueError(f"{option} {key}={text!r}: not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"{option} {key}={text!r}: not a finite number")
        if tp is int:
            if v != int(v):
                raise ValueError(f"{option} {key}={text!r}: not a whole number")
            return int(v)
        return v
    raise ValueError(f"{option} {key}: a {tp!r} field cannot be set from the command line")


def _value(option: str, key: str, text: str, annotation: Any) -> Any:
    tp, optional = _split_optional(annotation)
    if text.strip().lower() == "none":
        if not optional:
            raise ValueError(f"{option} {key}=none: {key} cannot be unset")
        return None
    if get_origin(tp) is tuple:
        args = get_args(tp)
        item = args[0] if args else str
        return tuple(_scalar(option, key, p, item) for p in text.split(";") if p.strip())
    return _scalar(option, key, text, tp)


def apply_overrides(params: T, assignments: Sequence[str], option: str = "--set") -> T:
    """``params`` with each ``KEY=VALUE`` of ``assignments`` applied (later ones win).

    ``ValueError`` names the option, the assignment and what is wrong with it: no ``=``, a
    field the dataclass does not have (with the list of those it has), a value that is not of
    the field's type, or one the dataclass itself refuses.
    """
    hints = get_type_hints(type(params))
    names = [f.name for f in fields(params)]  # type: ignore[arg-type]
    changes: dict[str, Any] = {}
    for item in assignments:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"{option} {item!r}: expected KEY=VALUE")
        if key not in names:
            raise ValueError(f"{option} {item!r}: unknown field {key!r}; fields: "
                             f"{', '.join(names)}")
        changes[key] = _value(option, key, text, hints[key])
    try:
        return replace(params, **changes)  # type: ignore[type-var]
    except (TypeError, ValueError) as e:
        raise ValueError(f"{option}: {e}") from None


__all__ = ["apply_overrides"]
