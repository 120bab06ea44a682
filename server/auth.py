"""Bearer-token authentication with two roles: operators answer and push; experimenters also
create, start, stop and export sessions. Tokens come from the settings."""

from __future__ import annotations

import hmac
from enum import StrEnum
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status


class Role(StrEnum):
    OPERATOR = "operator"
    EXPERIMENTER = "experimenter"


def role_of(tokens: dict[str, str], token: str | None) -> Role | None:
    """The role ``token`` grants, or None; compares in constant time against every token."""
    if not token:
        return None
    found: str | None = None
    for known, role in tokens.items():
        if hmac.compare_digest(known.encode(), token.encode()):
            found = role
    return None if found is None else Role(found)


def _bearer(request: Request) -> str | None:
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    return token.strip() if scheme.lower() == "bearer" else None


def require_user(request: Request) -> Role:
    role = role_of(request.app.state.tokens, _bearer(request))
    if role is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "missing or wrong bearer token",
            headers={"WWW-Authenticate": "Bearer"},
        )
    return role


def require_experimenter(role: Annotated[Role, Depends(require_user)]) -> Role:
    if role is not Role.EXPERIMENTER:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "experimenters only")
    return role


User = Annotated[Role, Depends(require_user)]
Experimenter = Annotated[Role, Depends(require_experimenter)]
