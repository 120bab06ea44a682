"""Shared dependencies: the session manager, a session looked up by its path id (and checked
against the caller's grants), and a human input's Idempotency-Key."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Header, HTTPException, Request

from server.auth import Caller, check_session_access
from server.manager import SessionManager
from server.sessions import LiveSession
from server.store_schema import UnknownSession

#: Letters, digits and ``._:-``, up to 128: a UUID, a ULID or any client's own scheme fits.
IDEM_KEY_PATTERN = r"^[A-Za-z0-9._:-]{1,128}$"


def get_manager(request: Request) -> SessionManager:
    manager: SessionManager = request.app.state.manager
    return manager


Manager = Annotated[SessionManager, Depends(get_manager)]


def get_session(session_id: str, manager: Manager) -> LiveSession:
    try:
        return manager.get(session_id)
    except UnknownSession:
        raise HTTPException(404, f"unknown session {session_id!r}") from None


def get_allowed_session(request: Request, session_id: str, who: Caller,
                        manager: Manager) -> LiveSession:
    """The session, if the caller may act on it: 401 without a token, 403 when an operator
    was not granted it, 404 when there is no such session."""
    check_session_access(request, who, session_id)
    return get_session(session_id, manager)


Session = Annotated[LiveSession, Depends(get_allowed_session)]
IdemKey = Annotated[str | None, Header(
    alias="Idempotency-Key", pattern=IDEM_KEY_PATTERN,
    description="the client's key for this input: a retry with the same key returns the "
                "first result and appends nothing")]
