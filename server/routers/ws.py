"""``WS /api/sessions/{id}/ws?ticket=``: belief, questions, robots, events and status, pushed.

Authenticated by a one-time ticket (``POST /api/sessions/{id}/ws-ticket``) or, for clients
that can send headers, ``Authorization: Bearer``; never by a token in the URL (it would be
written to access logs).

Belief messages go out at most ``MAX_BELIEF_HZ``; other state messages carry only the latest.
"""

from __future__ import annotations

import asyncio
import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from server.auth import Principal, bearer, principal_of
from server.store_schema import UnknownSession

router = APIRouter(tags=["websocket"])
MAX_BELIEF_HZ = 5.0


@router.websocket("/sessions/{session_id}/ws")
async def session_ws(websocket: WebSocket, session_id: str) -> None:
    app = websocket.app
    who: Principal | None = None
    ticket = websocket.query_params.get("ticket")
    if ticket is not None:
        held = app.state.ws_tickets.redeem(ticket)
        who = held[0] if held is not None and held[1] == session_id else None
    else:
        who = principal_of(app.state.tokens, bearer(websocket))
    if who is None:
        await websocket.close(code=1008, reason="missing, used or expired ticket, or wrong token")
        return
    if not app.state.grants.allows(who, session_id):
        await websocket.close(code=1008, reason=f"not granted session {session_id!r}")
        return
    role = who.role
    try:
        session = await asyncio.to_thread(app.state.manager.get, session_id)
    except UnknownSession:
        await websocket.close(code=1008, reason=f"unknown session {session_id!r}")
        return
    await websocket.accept()
    sub = session.hub.subscribe(asyncio.get_running_loop())
    try:
        await websocket.send_json({"type": "status", "status": session.status_text,
                                   "reason": session.status_reason, "role": role.value})
        await websocket.send_json({"type": "belief", **session.belief_message()})
        await websocket.send_json({"type": "questions", "questions": session.questions()})
        await websocket.send_json({"type": "robots", "robots": session.robots()})
        receiver = asyncio.create_task(_drain(websocket))
        last_belief = time.monotonic()
        while not receiver.done():
            waiter = asyncio.create_task(sub.wake.wait())
            await asyncio.wait({waiter, receiver}, return_when=asyncio.FIRST_COMPLETED)
            waiter.cancel()
            if receiver.done():
                break
            gap = 1.0 / MAX_BELIEF_HZ - (time.monotonic() - last_belief)
            if "belief" in sub.state and gap > 0:
                await asyncio.sleep(gap)  # coalesce: the newest belief wins
            for msg in sub.take():
                if msg["type"] == "belief":
                    last_belief = time.monotonic()
                await websocket.send_json(msg)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        session.hub.unsubscribe(sub)


async def _drain(websocket: WebSocket) -> None:
    # Browsers send nothing we need; reading notices the disconnect.
    try:
        while True:
            await websocket.receive_text()
    except (WebSocketDisconnect, RuntimeError):
        return
