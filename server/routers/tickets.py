"""Short-lived tickets for what a browser cannot send a bearer header with: the session's
WebSocket (``?ticket=``) and the 3-D scene's iframe (``/viser/?ticket=``).

Each is issued to a caller with a valid token, works once, within ``TICKET_TTL_S``; the URL
that carries it is worthless afterwards, and no token is ever put into a URL.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query, Request

from server.auth import Caller, Role, check_session_access
from server.schemas import TicketOut
from server.tickets import TICKET_TTL_S

router = APIRouter(tags=["tickets"])


@router.post("/sessions/{session_id}/ws-ticket", response_model=TicketOut)
def ws_ticket(request: Request, session_id: str, who: Caller) -> dict[str, Any]:
    check_session_access(request, who, session_id)
    ticket = request.app.state.ws_tickets.issue((who, session_id))
    return {"ticket": ticket, "expires_s": TICKET_TTL_S}


@router.post("/scene-ticket", response_model=TicketOut)
def scene_ticket(request: Request, who: Caller,
                 scene: Annotated[Literal["operator", "experimenter"], Query()] = "operator",
                 ) -> dict[str, Any]:
    if scene == "experimenter" and who.role is not Role.EXPERIMENTER:
        raise HTTPException(403, "scene: the experimenter's scene is for experimenters only")
    ticket = request.app.state.scene_tickets.issue((who, scene))
    return {"ticket": ticket, "expires_s": TICKET_TTL_S}
