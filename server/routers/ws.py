"""``WS /api/sessions/{id}/ws?token=``: belief, questions, robots, events and status, pushed.

Belief messages go out at most ``MAX_BELIEF_HZ``; other state messages carry only the latest.
"""

from __future__ import annotations

import asyncio
import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from server.auth import role_of
from server.store_schema import UnknownSession

router = APIRouter(tags=["websocket"])
MAX_BELIEF_HZ = 5.0


@router.websocket("/sessions/{session_id}/ws")
async def session_ws(websocket: WebSocket, session_id: str) -> None:
    app = websocket.app
    role = role_of(app.state.tokens, websocket.query_params.get("token"))
    if role is None:
        await websocket.close(code=1008, reason="missing or wrong token")
        return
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
