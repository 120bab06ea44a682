"""The operator's 3-D scene in viser: the map, the belief heatmap, the cop and (optionally) truth.

viser runs its own thread and event loop (docs/libraries.md, "viser"); every method here may
be called from any thread. viser has no authentication: it binds to loopback (the default
here), its raw port demands the process's secret key (:mod:`server.scene_key`), and browsers
reach it through :mod:`server.scene_proxy`, which checks their ticket or scene cookie.

World frame = map frame (x east, y north) with z up, metres. The truth (the robber's real
position and track) is drawn only when ``show_truth`` is set: one server per audience, so the
operator's server never holds it at all (the experimenter gets a second server).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import math
import threading
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import viser
from matplotlib.colors import to_rgb
from numpy.typing import ArrayLike, NDArray

from maps.model import Camera, Map
from server import scene_key
from server.heatmap import BeliefThrottle, Bounds, as_picture

log = logging.getLogger(__name__)


@contextlib.contextmanager
def _viser_prints_to_debug_log() -> Iterator[None]:
    """viser prints a banner with its raw port and "Server stopped" on stdout even with
    ``verbose=False``; that port refuses browsers (``scene_key``), so the banner only misleads
    operators and breaks ``--json`` output. Kept in the debug log instead."""
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            yield
    finally:
        if out.getvalue().strip():
            log.debug("viser: %s", " ".join(out.getvalue().split()))

WALL_HEIGHT_M = 1.0  # low walls: the operator looks into rooms from above at an angle
WALL_THICKNESS_M = 0.08
OBJECT_HEIGHT_M = 0.5
BAR_MAX_HEIGHT_M = 1.2  # a room probability of 1 draws a bar this tall
TRACK_MAX_POINTS = 5000  # the truth track keeps the most recent points only

_BLUE = (40, 90, 220)
_ORANGE = (245, 130, 20)
_RED = (220, 30, 30)
_DOOR_GREEN = (30, 190, 60)


def yaw_wxyz(yaw_rad: float) -> tuple[float, float, float, float]:
    """Quaternion of a rotation by ``yaw_rad`` about +z: ``(cos(a/2), 0, 0, sin(a/2))``."""
    return (math.cos(yaw_rad / 2.0), 0.0, 0.0, math.sin(yaw_rad / 2.0))


def camera_wxyz(heading_rad: float) -> NDArray[np.float64]:
    """Orientation of a viser frustum (OpenCV axes: z forward, x right, y down) looking
    horizontally along ``heading_rad``: columns ``R = [right, down, forward]``."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    rot = np.array([[s, 0.0, c], [-c, 0.0, s], [0.0, -1.0, 0.0]])
    return np.asarray(viser.transforms.SO3.from_matrix(rot).wxyz)


def polyline_segments(xy: ArrayLike, z_m: float, closed: bool = False) -> NDArray[np.float32]:
    """Consecutive points ``(N, 2)`` as viser line segments ``(N - 1, 2, 3)`` at height z
    (``N`` segments if ``closed``)."""
    pts = np.asarray(xy, dtype=float).reshape(-1, 2)
    if closed and len(pts) >= 2:
        pts = np.vstack([pts, pts[:1]])
    p3 = np.column_stack([pts, np.full(len(pts), z_m)])
    return np.stack([p3[:-1], p3[1:]], axis=1).astype(np.float32)


def wall_mesh(
    segments: Sequence[tuple[tuple[float, float], tuple[float, float]]],
    thickness_m: float = WALL_THICKNESS_M,
    height_m: float = WALL_HEIGHT_M,
) -> tuple[NDArray[np.float32], NDArray[np.uint32]]:
    """One mesh of thin boxes, one per wall segment: vertices ``(8S, 3)``, faces ``(12S, 3)``.

    One node instead of S boxes keeps the scene tree (and the replay to each new browser)
    small. Face winding is irrelevant: the mesh is drawn double-sided.
    """
    # Corner order: bottom (0..3) then top (4..7), each going a-left, b-left, b-right, a-right.
    quads = [(0, 1, 2, 3), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    tris = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], dtype=np.uint32)
    verts: list[NDArray[np.float64]] = []
    faces: list[NDArray[np.uint32]] = []
    for a, b in segments:
        pa, pb = np.asarray(a, float), np.asarray(b, float)
        length = float(np.linalg.norm(pb - pa))
        if length == 0.0:
            continue
        d = (pb - pa) / length
        n = np.array([-d[1], d[0]]) * (thickness_m / 2.0)
        pa, pb = pa - d * thickness_m / 2.0, pb + d * thickness_m / 2.0  # close the corners
        ring = np.array([pa + n, pb + n, pb - n, pa - n])
        verts.append(np.vstack([np.column_stack([ring, np.zeros(4)]),
                                np.column_stack([ring, np.full(4, height_m)])]))
        faces.append(tris + np.uint32(8 * len(faces)))
    if not verts:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)
    return np.vstack(verts).astype(np.float32), np.vstack(faces).astype(np.uint32)


def camera_sector(cam: Camera, halfplanes: tuple[NDArray[np.float64], NDArray[np.float64]],
                  n_rays: int = 13) -> NDArray[np.float64]:
    """The camera's floor coverage: its position then ``n_rays`` ray ends, each ray stopped
    at ``range_m`` or where it leaves its (convex) room, whichever is nearer.

    Exit of ``p + t d`` from ``{x: n_f . x + o_f < 0}``: ``t = min_{n_f . d > 0}
    -(n_f . p + o_f) / (n_f . d)``.
    """
    normals, offsets = halfplanes
    p = np.asarray(cam.position_xy, dtype=float)
    angles = np.linspace(cam.heading_rad - cam.fov_rad / 2, cam.heading_rad + cam.fov_rad / 2,
                         n_rays)
    dirs = np.column_stack([np.cos(angles), np.sin(angles)])
    rate = dirs @ normals.T  # (R, F): how fast each ray approaches each face
    slack = -(normals @ p + offsets)  # (F,): distance to each face, >= 0 inside
    with np.errstate(divide="ignore", invalid="ignore"):
        t_face = np.where(rate > 1e-12, np.maximum(slack, 0.0) / rate, np.inf)
    reach = np.minimum(cam.range_m, t_face.min(axis=1))
    return np.vstack([p, p + dirs * reach[:, None]])


def _rgb255(color: str) -> tuple[int, int, int]:
    r, g, b = to_rgb(color)
    return (round(r * 255), round(g * 255), round(b * 255))


class SceneServer:
    """A viser server showing one map, updated live by the service."""

    def __init__(self, world: Map, host: str = "127.0.0.1", port: int = 0,
                 show_truth: bool = False, *, max_belief_hz: float = 10.0,
                 cmap: str = "viridis") -> None:
        if not (math.isfinite(max_belief_hz) and max_belief_hz > 0.0):
            raise ValueError(f"max_belief_hz must be a positive number, got {max_belief_hz!r}")
        if not 0 <= int(port) <= 65535:
            raise ValueError(f"port must be in 0..65535, got {port!r}")
        self.world = world
        self.host = host
        self.show_truth = bool(show_truth)
        self._requested_port = int(port)
        self._cmap = cmap
        self._server: viser.ViserServer | None = None
        self._lock = threading.RLock()
        self._throttle = BeliefThrottle(1.0 / max_belief_hz, self._send_belief)
        self._room_names = set(world.room_names())
        self._floor: Any = None
        self._floor_bounds: Bounds | None = None
        self._bars: dict[str, Any] = {}
        self._prob_labels: dict[str, Any] = {}
        self._track: list[tuple[float, float]] = []
        self._cone: tuple[Any, ...] = ()
        self.truth_draws = 0
        self.cop_draws = 0

    # ---- lifecycle -------------------------------------------------------------------------

    def start(self) -> SceneServer:
        """Bind viser and build the static map (once)."""
        with self._lock:
            if self._server is not None:
                raise RuntimeError("SceneServer already started")
            scene_key.install()  # the raw port refuses requests without the proxy's key
            with _viser_prints_to_debug_log():
                self._server = viser.ViserServer(host=self.host, port=self._requested_port,
                                                 verbose=False)
            self._build_static(self._server.scene)
            x0, y0, x1, y1 = self.world.bounds
            span = max(x1 - x0, y1 - y0)
            self._server.initial_camera.position = ((x0 + x1) / 2, y0 - 0.6 * span, 0.8 * span)
            self._server.initial_camera.look_at = ((x0 + x1) / 2, (y0 + y1) / 2, 0.0)
        return self

    def stop(self) -> None:
        self._throttle.close()
        with self._lock:
            if self._server is not None:
                with _viser_prints_to_debug_log():
                    self._server.stop()
                self._server = None

    def __enter__(self) -> SceneServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def port(self) -> int:
        """The port viser actually bound (it moves on when the requested one is busy)."""
        return self._viser().get_port()

    @property
    def image_sends(self) -> int:
        """Heatmap images handed to viser so far (after rate limiting)."""
        return self._throttle.sends

    @property
    def belief_skips(self) -> int:
        """Belief updates dropped because nothing on screen would change."""
        return self._throttle.skips

    @property
    def belief_pending(self) -> bool:
        """A rate-limited belief update is waiting to be sent."""
        return self._throttle.pending

    def _viser(self) -> viser.ViserServer:
        if self._server is None:
            raise RuntimeError("SceneServer is not running: call start() first")
        return self._server

    # ---- static map ------------------------------------------------------------------------

    def _build_static(self, scene: Any) -> None:
        w = self.world
        verts, faces = wall_mesh(w.wall_segments())
        scene.add_mesh_simple("/map/walls", verts, faces, color=(150, 150, 160),
                              side="double", flat_shading=True)
        for i, room in enumerate(w.rooms):
            cx, cy = room.centroid_xy
            self._prob_labels[room.name] = scene.add_label(
                f"/map/rooms/{i}/label", room.name, position=(cx, cy, WALL_HEIGHT_M + 0.3),
                anchor="bottom-center")
            self._bars[room.name] = scene.add_box(
                f"/belief/bars/{i}", color=_ORANGE, dimensions=(0.25, 0.25, 0.01),
                position=(cx, cy - 0.35, 0.005), visible=False)
        if w.doors:
            door_pts = np.array([[[*d.a_xy, 0.01], [*d.b_xy, 0.01]] for d in w.doors],
                                dtype=np.float32)
            scene.add_line_segments("/map/doors", door_pts, _DOOR_GREEN, thickness=0.1)
        arrows = []
        for i, obj in enumerate(w.objects):
            cx, cy = obj.centroid_xy
            scene.add_box(f"/map/objects/{i}", color=_rgb255(obj.color),
                          dimensions=(obj.size_xy[0], obj.size_xy[1], OBJECT_HEIGHT_M),
                          wxyz=yaw_wxyz(obj.orientation_rad),
                          position=(cx, cy, OBJECT_HEIGHT_M / 2.0))
            scene.add_label(f"/map/object_names/{i}", obj.name,
                            position=(cx, cy, OBJECT_HEIGHT_M + 0.05), anchor="bottom-center",
                            font_screen_scale=0.8)
            fx, fy = obj.front_unit_xy
            reach = obj.size_xy[1] / 2.0 + 0.3  # from the centre to just past the front face
            arrows.append([[cx, cy, OBJECT_HEIGHT_M + 0.02],
                           [cx + fx * reach, cy + fy * reach, OBJECT_HEIGHT_M + 0.02]])
        if arrows:
            scene.add_arrows("/map/object_fronts", np.array(arrows, np.float32), _ORANGE,
                             shaft_radius=0.02, head_radius=0.05, head_length=0.1)
        for i, cam in enumerate(w.cameras):
            aspect = 1.5
            fov_v = 2.0 * math.atan(math.tan(cam.fov_rad / 2.0) / aspect)  # viser's fov is vertical
            scene.add_camera_frustum(f"/map/cameras/{i}", fov=fov_v, aspect=aspect, scale=0.4,
                                     color=(60, 60, 60), wxyz=camera_wxyz(cam.heading_rad),
                                     position=(*cam.position_xy, cam.height_m))
            scene.add_label(f"/map/camera_names/{i}", cam.name, anchor="bottom-center",
                            position=(*cam.position_xy, cam.height_m + 0.15),
                            font_screen_scale=0.7)
            sector = camera_sector(cam, w.room(cam.room).halfplanes())
            scene.add_line_segments(f"/map/camera_coverage/{i}",
                                    polyline_segments(sector, 0.015, closed=True),
                                    (90, 90, 90), thickness=0.02)

    # ---- belief ----------------------------------------------------------------------------

    def update_belief(self, density: NDArray[np.generic], bounds: Bounds,
                      room_probs: Mapping[str, float] | None = None) -> str:
        """Show a density grid ``(ny, nx)`` (row 0 at y_min) or a north-up RGB picture
        ``(ny, nx, 3) uint8`` (see :mod:`server.heatmap`) over ``bounds``, with per-room
        probabilities ``{room: p}`` as label text and bars.

        Rate-limited: returns ``"sent"``, ``"deferred"`` (the latest one is sent when the
        period has passed) or ``"unchanged"``.
        """
        self._viser()
        # viser maps texture row 0 to the quad's -y edge: send grid order (row 0 = south).
        rgb = np.ascontiguousarray(np.flipud(as_picture(density, self._cmap)))
        x0, y0, x1, y1 = (float(v) for v in bounds)
        if not all(math.isfinite(v) for v in (x0, y0, x1, y1)) or x1 <= x0 or y1 <= y0:
            raise ValueError(f"bounds must be finite (x_min, y_min, x_max, y_max), got {bounds!r}")
        probs = self._check_probs(room_probs or {})
        key = hashlib.blake2b(rgb.tobytes(), digest_size=16)
        key.update(repr((rgb.shape, (x0, y0, x1, y1), sorted(probs.items()))).encode())
        return self._throttle.offer((rgb, (x0, y0, x1, y1), probs), key.digest())

    def _check_probs(self, room_probs: Mapping[str, float]) -> dict[str, float]:
        out: dict[str, float] = {}
        for name, p in room_probs.items():
            if name not in self._room_names:
                raise ValueError(f"room_probs: unknown room {name!r}; rooms: "
                                 f"{sorted(self._room_names)}")
            pf = float(p)
            # 1e-9 forgives round-off in probabilities that were normalised to sum to one.
            if not (math.isfinite(pf) and -1e-9 <= pf <= 1.0 + 1e-9):
                raise ValueError(f"room_probs[{name!r}] must be in [0, 1], got {p!r}")
            out[name] = round(min(max(pf, 0.0), 1.0), 3)  # finer changes are invisible
        return out

    def _send_belief(self, payload: tuple[NDArray[np.uint8], Bounds, dict[str, float]]) -> None:
        rgb, bounds, probs = payload
        with self._lock:
            if self._server is None:
                return
            scene = self._server.scene
            if self._floor is None or bounds != self._floor_bounds:
                x0, y0, x1, y1 = bounds
                self._floor = scene.add_image(
                    "/belief/heatmap", rgb, render_width=x1 - x0, render_height=y1 - y0,
                    format="png", position=((x0 + x1) / 2, (y0 + y1) / 2, 0.0),
                    cast_shadow=False, receive_shadow=False)
                self._floor_bounds = bounds
            else:
                self._floor.image = rgb
            for room in self.world.rooms:
                p = probs.get(room.name)
                label = room.name if p is None else f"{room.name} {100.0 * p:.0f}%"
                if self._prob_labels[room.name].text != label:
                    self._prob_labels[room.name].text = label
                bar = self._bars[room.name]
                if p is None:
                    bar.visible = False
                    continue
                height = max(BAR_MAX_HEIGHT_M * p, 0.01)
                cx, cy = room.centroid_xy
                bar.dimensions = (0.25, 0.25, height)
                bar.position = (cx, cy - 0.35, height / 2.0)
                bar.visible = True

    # ---- cop and truth ---------------------------------------------------------------------

    def update_cop(self, pose_xyh: Sequence[float], path_xy: ArrayLike | None = None,
                   viewcone_polygon: ArrayLike | None = None) -> None:
        """Cop pose ``(x_m, y_m, heading_rad)``, planned path ``(N, 2)`` and viewcone polygon
        ``(M, 2)`` (counter-clockwise, first vertex at the cop)."""
        if len(pose_xyh) != 3 or not all(math.isfinite(float(v)) for v in pose_xyh):
            raise ValueError(f"pose_xyh must be 3 finite numbers (x, y, heading), got {pose_xyh!r}")
        x, y, h = (float(v) for v in pose_xyh)
        with self._lock:
            scene = self._viser().scene
            scene.add_box("/cop/body", color=_BLUE, dimensions=(0.4, 0.3, 0.3),
                          wxyz=yaw_wxyz(h), position=(x, y, 0.15))
            head = np.array([[[x, y, 0.35], [x + 0.45 * math.cos(h), y + 0.45 * math.sin(h),
                                             0.35]]], np.float32)
            scene.add_arrows("/cop/heading", head, _BLUE, shaft_radius=0.03, head_radius=0.07,
                             head_length=0.12)
            path = _points(path_xy, "path_xy")
            scene.add_line_segments("/cop/path", polyline_segments(path, 0.03)
                                    if len(path) >= 2 else np.zeros((1, 2, 3), np.float32),
                                    _BLUE, thickness=0.05, visible=len(path) >= 2)
            cone = _points(viewcone_polygon, "viewcone_polygon")
            if len(cone) >= 3:
                # Fan from vertex 0 (the cop): exact for the convex or star-shaped cones a
                # clipped field of view gives.
                verts = np.column_stack([cone, np.full(len(cone), 0.02)]).astype(np.float32)
                faces = np.array([[0, k, k + 1] for k in range(1, len(cone) - 1)], np.uint32)
                self._cone = (
                    scene.add_mesh_simple("/cop/viewcone", verts, faces, color=(120, 170, 255),
                                          opacity=0.35, side="double", cast_shadow=False),
                    scene.add_line_segments("/cop/viewcone_edge",
                                            polyline_segments(cone, 0.025, closed=True),
                                            _BLUE, thickness=0.02),
                )
            else:
                for handle in self._cone:
                    handle.visible = False
            self.cop_draws += 1

    def update_truth(self, xy: Sequence[float] | None) -> None:
        """The robber's true position (None: unknown now). Drawn only when ``show_truth``."""
        if not self.show_truth:
            return  # never even queued: a browser on this server cannot receive it
        with self._lock:
            scene = self._viser().scene
            if xy is not None:
                px, py = float(xy[0]), float(xy[1])
                if not (math.isfinite(px) and math.isfinite(py)):
                    raise ValueError(f"truth xy must be finite, got {xy!r}")
                self._track.append((px, py))
                del self._track[:-TRACK_MAX_POINTS]
                scene.add_icosphere("/truth/robber", radius=0.15, color=_RED,
                                    position=(px, py, 0.15))
            else:
                scene.add_icosphere("/truth/robber", radius=0.15, color=_RED, visible=False)
            if len(self._track) >= 2:
                scene.add_line_segments("/truth/track", polyline_segments(self._track, 0.04),
                                        _RED, thickness=0.03)
            self.truth_draws += 1


def _points(xy: ArrayLike | None, field: str) -> NDArray[np.float64]:
    if xy is None:
        return np.zeros((0, 2))
    pts = np.asarray(xy, dtype=float)
    if pts.size == 0:
        return np.zeros((0, 2))
    if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
        raise ValueError(f"{field} must be finite (N, 2) points, got shape {pts.shape}")
    return pts
