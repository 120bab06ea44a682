"""Health (up/down without a token, the parts with one), who am I, the operators, the maps."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request
from pydantic import Field

from maps.model import Map
from robot_agent.wire import camera_id_for
from server.auth import (
    Caller,
    Experimenter,
    User,
    bearer,
    operator_ids,
    principal_of,
)
from server.routers.deps import Manager
from server.schemas import Health, HealthBrief, MapSummary

router = APIRouter(tags=["health", "maps"])


class HealthOut(Health):
    """Health plus where the 3-D scenes are served (paths behind the token check; their raw
    loopback ports bypass it and are never advertised, so ``viser_port`` stays null), the
    odometry the plausibility gate accepted and refused (by reason), and the sessions whose
    policy loop failed (any makes the status ``degraded``)."""

    viser: dict[str, str] | None = None
    odometry: dict[str, object] = Field(default_factory=dict)
    failed_sessions: list[dict[str, str]] = Field(default_factory=list)


@router.get("/health", response_model=HealthOut | HealthBrief)
def health(request: Request) -> dict[str, Any]:
    """Without a valid token only ``status`` (its size must not grow with what robots send);
    with one, the parts too."""
    state = request.app.state
    try:
        state.store.last_seq("__health__")
        database = "ok"
    except KeyError:  # the unknown session answered: the database is readable
        database = "ok"
    except Exception as err:
        database = f"error: {err}"
    bridge = state.bridge
    zenoh = "ok" if bridge is not None and bridge.session is not None else "down"
    manager = getattr(state, "manager", None)
    failed = [] if manager is None else manager.failed()
    ok = database == "ok" and zenoh == "ok" and not failed
    if principal_of(state.tokens, bearer(request)) is None:
        return {"status": "ok" if ok else "degraded"}
    # Details only for a token: built after the check, not for every unauthenticated probe.
    robots = [] if bridge is None else [
        {"id": a.id, "role": a.role, "alive": a.alive} for a in bridge.agents()
    ]
    return {"status": "ok" if ok else "degraded", "database": database, "zenoh": zenoh,
            "robots": robots, "viser_port": None, "viser": getattr(state, "scene_paths", None),
            "wire": {} if bridge is None else bridge.stats.snapshot(),
            "odometry": {} if bridge is None else bridge.odom_stats.snapshot(),
            "failed_sessions": failed}


@router.get("/whoami")
def whoami(who: Caller) -> dict[str, str | None]:
    return {"role": who.role.value, "operator_id": who.operator_id}


@router.get("/operators")
def operators(request: Request, _: Experimenter) -> list[dict[str, str]]:
    """The configured operator tokens by their public ids (what grants name)."""
    return [{"id": i} for i in operator_ids(request.app.state.tokens)]


@router.get("/maps", response_model=list[MapSummary])
def list_maps(_: User, manager: Manager) -> list[dict[str, str]]:
    return [{"name": w.name, "digest": w.digest} for w in manager.worlds.values()]


def map_json(w: Map) -> dict[str, Any]:
    return {
        "name": w.name, "digest": w.digest, "bounds": list(w.bounds),
        "rooms": [{"name": r.name, "polygon": [list(p) for p in r.polygon_xy]} for r in w.rooms],
        "doors": [{"name": d.name, "rooms": list(d.rooms), "a": list(d.a_xy), "b": list(d.b_xy)}
                  for d in w.doors],
        "objects": [{"name": o.name, "room": o.room, "centroid": list(o.centroid_xy),
                     "size": list(o.size_xy), "orientation_rad": o.orientation_rad,
                     "shape": o.shape, "color": o.color, "front": list(o.front_unit_xy)}
                    for o in w.objects],
        "cameras": [{"name": c.name, "id": camera_id_for(c.name), "room": c.room,
                     "position": list(c.position_xy), "heading_rad": c.heading_rad,
                     "fov_rad": c.fov_rad, "range_m": c.range_m} for c in w.cameras],
        "cop_start": [w.cop_start.x_m, w.cop_start.y_m, w.cop_start.heading_rad],
    }


@router.get("/maps/{name}")
def get_map(name: str, _: User, manager: Manager) -> dict[str, Any]:
    w = manager.worlds.get(name)
    if w is None:
        raise HTTPException(404, f"unknown map {name!r}; known: {', '.join(manager.worlds)}")
    return map_json(w)
