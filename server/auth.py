"""Bearer-token authentication with two roles, and operators scoped to sessions.

Experimenters create, start, stop and export sessions and see every session. An operator
token acts only on the sessions an experimenter granted it (``POST /api/sessions/{id}/
operators``); elsewhere it gets 403. Grants name an operator by its public *operator id*
(:func:`operator_id`, a digest of the token), never by the token. Tokens come from the
settings; grants live in the event store (``operator_grants``) and survive restarts.
"""

from __future__ import annotations

import hashlib
import hmac
import threading
from dataclasses import dataclass
from enum import StrEnum
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, status
from starlette.requests import HTTPConnection


class Role(StrEnum):
    OPERATOR = "operator"
    EXPERIMENTER = "experimenter"


@dataclass(frozen=True, slots=True)
class Principal:
    """Who is calling: the role, and for operators the id that grants name."""

    role: Role
    operator_id: str | None = None


def operator_id(token: str) -> str:
    """The public id of an operator token (safe to show, log and store: not reversible)."""
    return "op-" + hashlib.sha256(token.encode()).hexdigest()[:12]


def operator_ids(tokens: dict[str, str]) -> list[str]:
    """The public ids of the configured operator tokens (what grants name)."""
    return [operator_id(t) for t, role in tokens.items() if role == Role.OPERATOR.value]


def role_of(tokens: dict[str, str], token: str | None) -> Role | None:
    """The role ``token`` grants, or None; compares in constant time against every token."""
    if not token:
        return None
    found: str | None = None
    for known, role in tokens.items():
        if hmac.compare_digest(known.encode(), token.encode()):
            found = role
    return None if found is None else Role(found)


def principal_of(tokens: dict[str, str], token: str | None) -> Principal | None:
    role = role_of(tokens, token)
    if role is None or token is None:
        return None
    return Principal(role, operator_id(token) if role is Role.OPERATOR else None)


class Grants:
    """session id -> operator ids, cached from the store; thread-safe."""

    def __init__(self, store: Any) -> None:
        self._store, self._lock = store, threading.Lock()
        self._by_session: dict[str, set[str]] = store.grants()

    def grant(self, session_id: str, op_id: str, stamp_s: float) -> list[str]:
        self._store.grant(session_id, op_id, stamp_s)  # durable first
        with self._lock:
            ids = self._by_session.setdefault(session_id, set())
            ids.add(op_id)
            return sorted(ids)

    def of(self, session_id: str) -> list[str]:
        with self._lock:
            return sorted(self._by_session.get(session_id, ()))

    def allows(self, who: Principal, session_id: str) -> bool:
        if who.role is Role.EXPERIMENTER:
            return True
        with self._lock:
            return who.operator_id in self._by_session.get(session_id, ())


def bearer(request: HTTPConnection) -> str | None:
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    return token.strip() if scheme.lower() == "bearer" else None


def require_principal(request: Request) -> Principal:
    who = principal_of(request.app.state.tokens, bearer(request))
    if who is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "missing or wrong bearer token",
            headers={"WWW-Authenticate": "Bearer"},
        )
    return who


def require_user(who: Annotated[Principal, Depends(require_principal)]) -> Role:
    return who.role


def require_experimenter(role: Annotated[Role, Depends(require_user)]) -> Role:
    if role is not Role.EXPERIMENTER:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "experimenters only")
    return role


def check_session_access(request: Request, who: Principal, session_id: str) -> None:
    """403 unless ``who`` may act on the session (experimenters always may)."""
    grants: Grants | None = getattr(request.app.state, "grants", None)
    if grants is None or not grants.allows(who, session_id):
        raise HTTPException(status.HTTP_403_FORBIDDEN,
                            f"operator {who.operator_id} is not granted session {session_id!r} "
                            "(an experimenter grants it: POST /api/sessions/{id}/operators)")


Caller = Annotated[Principal, Depends(require_principal)]
User = Annotated[Role, Depends(require_user)]
Experimenter = Annotated[Role, Depends(require_experimenter)]
