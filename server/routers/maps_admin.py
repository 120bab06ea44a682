"""Experimenters' maps: upload a map file (checked, kept in ``CNR_MAPS_DIR``), see the
folder's broken files, solve a map's policies in the background and follow the progress."""

from __future__ import annotations

import io
import threading
from typing import Any

from fastapi import APIRouter, HTTPException, Request, Response
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from maps.fields import MapError
from server.auth import Experimenter, User
from server.map_library import MAX_MAP_BYTES, MapLibrary, add_map
from server.policy_file import default_policy_path
from server.routers.deps import Manager
from server.solve_jobs import SolveJobs

router = APIRouter(prefix="/maps", tags=["maps"])


class MapUpload(BaseModel):
    model_config = ConfigDict(extra="forbid")
    filename: str = Field(default="upload.yaml", max_length=200)
    text: str = Field(max_length=MAX_MAP_BYTES)
    solve: bool = True


def _library(request: Request) -> MapLibrary:
    lib: MapLibrary = request.app.state.maps
    return lib


def _jobs(request: Request) -> SolveJobs:
    jobs: SolveJobs = request.app.state.solve_jobs
    return jobs


def solve_status(request: Request, manager: Any, name: str) -> dict[str, Any]:
    """Which planner drives sessions on the map, and its background solve if any."""
    world = manager.worlds[name]
    job = _jobs(request).get(name)
    policy = default_policy_path(world, manager.policy_dir) if manager.policy_dir else None
    return {"map": name, "planner": manager.planner(world).name,
            "policy_file": bool(policy and policy.is_file()),
            "solve": None if job is None else job.as_dict()}


@router.post("", status_code=201)
def upload_map(body: MapUpload, request: Request, _: Experimenter,
               manager: Manager) -> Response:
    lib = _library(request)
    try:
        world = add_map(lib, body.text, body.filename)
    except MapError as e:
        return JSONResponse(status_code=422, content={"detail": [
            {"file": p.file, "field": p.field, "reason": p.reason} for p in e.problems]})
    # (add_map put it in lib.worlds, which is the manager's own dict of maps.)
    if body.solve and manager.planner(world).name != "hierarchical":
        _jobs(request).start(world, lib.ref(world.name))
    return JSONResponse(status_code=201, content={
        "name": world.name, "digest": world.digest, "rooms": len(world.rooms),
        **solve_status(request, manager, world.name)})


@router.get("/problems")
def folder_problems(request: Request, _: Experimenter) -> list[dict[str, str]]:
    return [{"file": p.file, "field": p.field, "reason": p.reason}
            for p in _library(request).problems]


@router.get("/{name}/solve")
def get_solve(name: str, request: Request, _: User, manager: Manager) -> dict[str, Any]:
    if name not in manager.worlds:
        raise HTTPException(404, f"unknown map {name!r}")
    return solve_status(request, manager, name)


_PICTURES: dict[str, bytes] = {}  # by map digest: a drawing takes about a second
_PICTURE_LOCK = threading.Lock()


@router.get("/{name}/picture.png", response_class=Response)
def map_picture(name: str, _: User, manager: Manager) -> Response:
    """The map drawn (rooms, doors, objects and their fronts, camera views, the cop start)."""
    world = manager.worlds.get(name)
    if world is None:
        raise HTTPException(404, f"unknown map {name!r}")
    with _PICTURE_LOCK:  # matplotlib's pyplot is not thread-safe
        png = _PICTURES.get(world.digest)
        if png is None:
            from server.map_picture import draw_map

            buf = io.BytesIO()
            draw_map(world, buf, dpi=80)
            png = _PICTURES[world.digest] = buf.getvalue()
    return Response(png, media_type="image/png",
                    headers={"Cache-Control": "private, max-age=3600"})
