"""Sessions (create, list, get, start, stop), their belief, event log, export and cameras."""

from __future__ import annotations

import io
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request, Response

from robot_agent.wire import camera_id_for
from server.auth import Caller, Experimenter, Grants, User, operator_ids
from server.event_payloads import Condition
from server.export import FORMATS, ExportFormat, export_session
from server.routers.deps import Manager, Session
from server.schemas import BeliefOut, CameraOut, GrantIn, GrantsOut, SessionCreate, SessionOut
from server.sessions import FINAL, LiveSession
from server.solve_progress import solve_status

router = APIRouter(prefix="/sessions", tags=["sessions"])


def session_json(s: LiveSession) -> dict[str, Any]:
    r = s.record
    end = r.stopped_s if r.stopped_s is not None else time.time()
    return {
        "id": r.id, "map": r.map_name, "condition": r.condition.value, "status": s.status_text,
        "status_reason": s.status_reason,
        "created_s": r.created_s, "started_s": r.started_s, "stopped_s": r.stopped_s,
        "robots": s.robots(), "elapsed_s": None if r.started_s is None else end - r.started_s,
        "planner": s.planner.name, "solve": solve_status(s.planner),
    }


def _grants(request: Request) -> Grants:
    grants: Grants = request.app.state.grants
    return grants


def _known_operator(request: Request, op_id: str, field: str) -> str:
    if op_id not in operator_ids(request.app.state.tokens):
        raise HTTPException(422, f"{field}: no configured operator token has id {op_id!r} "
                                 "(GET /api/operators lists them)")
    return op_id


@router.post("", response_model=SessionOut, status_code=201)
def create_session(request: Request, body: SessionCreate, _: Experimenter,
                   manager: Manager) -> dict[str, Any]:
    ops = [_known_operator(request, o, f"operators[{i}]") for i, o in enumerate(body.operators)]
    live = manager.create(body.map, Condition(body.condition), body.robot_id, body.rate_hz)
    for o in ops:
        _grants(request).grant(live.id, o, time.time())
    return session_json(live)


@router.get("", response_model=list[SessionOut])
def list_sessions(request: Request, who: Caller, manager: Manager) -> list[dict[str, Any]]:
    """Every session for experimenters; the sessions granted to an operator for operators."""
    grants = _grants(request)
    return [session_json(s) for s in manager.all() if grants.allows(who, s.id)]


@router.get("/{session_id}", response_model=SessionOut)
def get_session(session: Session, _: User) -> dict[str, Any]:
    return session_json(session)


@router.post("/{session_id}/start", response_model=SessionOut)
def start_session(session: Session, _: Experimenter, manager: Manager) -> dict[str, Any]:
    manager.start(session)  # 409 if another session already drives this robot
    return session_json(session)


@router.get("/{session_id}/operators", response_model=GrantsOut)
def session_operators(request: Request, session: Session, _: Experimenter) -> dict[str, Any]:
    return {"session": session.id, "operators": _grants(request).of(session.id)}


@router.post("/{session_id}/operators", response_model=GrantsOut)
def grant_operator(request: Request, session: Session, body: GrantIn,
                   _: Experimenter) -> dict[str, Any]:
    """Let an operator token (by its id, see GET /api/operators) act on this session."""
    op = _known_operator(request, body.operator, "operator")
    return {"session": session.id, "operators": _grants(request).grant(session.id, op,
                                                                         time.time())}


@router.post("/{session_id}/stop", response_model=SessionOut)
def stop_session(session: Session, _: Experimenter) -> dict[str, Any]:
    session.stop()
    return session_json(session)


@router.get("/{session_id}/belief", response_model=BeliefOut)
def get_belief(session: Session, _: User) -> dict[str, Any]:
    return session.belief_message()


@router.get("/{session_id}/events")
def get_events(session: Session, _: User,
               since: Annotated[int, Query(ge=0, le=2**62)] = 0,
               limit: Annotated[int, Query(ge=1, le=5000)] = 1000) -> list[dict[str, Any]]:
    return [e.to_dict() for e in session.store.events(session.id, since_seq=since, limit=limit)]


@router.get("/{session_id}/export")
def export(session: Session, _: Experimenter,
           format: Annotated[ExportFormat, Query(description=f"one of {FORMATS}")] = "jsonl",
           ) -> Response:
    with tempfile.TemporaryDirectory(prefix="cnr-export-") as tmp:
        paths = export_session(session.store, session.id, format, Path(tmp))
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
            for p in paths:
                zf.write(p, arcname=f"{session.id}/{p.name}")
    name = f"cnr-session-{session.id}-{format}.zip"
    return Response(buf.getvalue(), media_type="application/zip",
                    headers={"Content-Disposition": f'attachment; filename="{name}"'})


@router.get("/{session_id}/cameras", response_model=list[CameraOut])
def cameras(session: Session, _: User) -> list[dict[str, Any]]:
    # Frames are live only (none are stored): a finished session has none to show.
    bridge = None if session.status in FINAL else session.bridge
    out = []
    ids: list[tuple[str, str, str | None]] = [
        (f"cop:{session.robot_id}", f"{session.robot_id} forward camera", None)]
    ids += [(camera_id_for(c.name), c.name, c.room) for c in session.world.cameras]
    for cid, name, room in ids:
        entry = None if bridge is None else bridge.frame(cid)
        out.append({"id": cid, "name": name, "room": room,
                    "stamp_s": None if entry is None else entry.frame.stamp_s})
    return out


@router.get("/{session_id}/cameras/{cam_id}/frame.jpg")
def camera_frame(session: Session, cam_id: str, _: User) -> Response:
    if session.status in FINAL:
        raise HTTPException(404, f"session {session.id} is {session.status.value}: camera "
                                 "frames are live only, none are recorded")
    entry = None if session.bridge is None else session.bridge.frame(cam_id)
    if entry is None:
        raise HTTPException(404, f"no frame from camera {cam_id!r} yet")
    return Response(entry.frame.jpeg, media_type="image/jpeg",
                    headers={"Cache-Control": "no-store", "X-Stamp-S": repr(entry.frame.stamp_s)})
