"""Shared dependencies: the session manager and a session looked up by its path id."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Request

from server.manager import SessionManager
from server.sessions import LiveSession
from server.store_schema import UnknownSession


def get_manager(request: Request) -> SessionManager:
    manager: SessionManager = request.app.state.manager
    return manager


Manager = Annotated[SessionManager, Depends(get_manager)]


def get_session(session_id: str, manager: Manager) -> LiveSession:
    try:
        return manager.get(session_id)
    except UnknownSession:
        raise HTTPException(404, f"unknown session {session_id!r}") from None


Session = Annotated[LiveSession, Depends(get_session)]
