"""JPEG frames for the simulated cameras (Pillow): a security camera's plan view of its room,
and a cop's forward camera as a ray-cast perspective view.

The robber is drawn (a red disc) only when the camera can really see it
(:func:`robot_agent.sim_world.camera_sees` / line of sight within the field of view).
"""

from __future__ import annotations

import io
import math
from functools import lru_cache

import numpy as np
from PIL import Image, ImageColor, ImageDraw, ImageFont

from maps.model import Camera, Map, MapObject, Pose2D
from robot_agent.sim_world import Point, camera_sees, line_of_sight, wall_array, wrap_angle

Size = tuple[int, int]
#: Frames are shown in tiles about 270 px wide and enlarged to about 800: 480 x 360 stays sharp
#: enough for both, at 10 to 16 kB a JPEG.
FRAME_SIZE: Size = (480, 360)
ROBBER_RADIUS_M = 0.15
ROBBER_RGB = (220, 20, 20)
JPEG_QUALITY = 80
HALO_RGB = (250, 250, 245)  # around object names: legible on any object's colour
#: The cop's camera: horizontal field of view, height above the floor, and how far it sees.
COP_FOV_RAD = math.radians(60)
COP_CAMERA_HEIGHT_M = 0.3
COP_VIEW_RANGE_M = 8.0
WALL_HEIGHT_M = 2.0
OBJECT_HEIGHT_M = 0.8


def _rgb(name: str) -> tuple[int, int, int]:
    try:
        r, g, b = ImageColor.getrgb(name)[:3]
    except ValueError:  # a colour Pillow does not know is drawn grey, not an error
        return (128, 128, 128)
    return (r, g, b)


def _jpeg(img: Image.Image) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format="JPEG", quality=JPEG_QUALITY)
    return buf.getvalue()


@lru_cache(maxsize=16)
def _font(px: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    # Pillow's bundled scalable font: text sized to the frame (the bitmap default is 10 px
    # whatever the frame, unreadable once the browser scales the frame down to a tile).
    return ImageFont.load_default(size=px)


def _text_px(h: int, fraction: float) -> int:
    """A font size as a fraction of the frame's height, never below 8 px."""
    return max(8, round(h * fraction))


def _name(draw: ImageDraw.ImageDraw, text: str, x: float, bottom: float, px: int,
          fill: tuple[int, int, int], w: int, h: int, top: int) -> None:
    """An object's name centred on x above ``bottom``, with a light halo (legible on any
    colour), moved inside the frame below ``top`` rather than cut at its edges."""
    font = _font(px)
    half = font.getlength(text) / 2.0 + 2.0
    x = min(max(x, half), w - half)
    bottom = min(max(bottom, top + px + 2.0), h - 2.0)
    draw.text((x, bottom), text, fill=fill, anchor="mb", font=font,
              stroke_width=max(1, px // 8), stroke_fill=HALO_RGB)


def _check_size(size: Size) -> tuple[int, int]:
    w, h = int(size[0]), int(size[1])
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise ValueError(f"size must be between 16 and 4096 px per side, got {size}")
    return w, h


def _outline(o: MapObject) -> list[Point]:
    if o.shape == "oval":
        c, s = math.cos(o.orientation_rad), math.sin(o.orientation_rad)
        hx, hy = o.size_xy[0] / 2.0, o.size_xy[1] / 2.0
        pts = []
        for k in range(24):
            t = 2.0 * math.pi * k / 24
            u, v = hx * math.cos(t), hy * math.sin(t)
            pts.append((o.centroid_xy[0] + c * u - s * v, o.centroid_xy[1] + s * u + c * v))
        return pts
    return list(o.footprint_polygon_xy())


def render_camera_frame(world: Map, camera: Camera, robber_xy: Point | None,
                        size: Size = FRAME_SIZE) -> bytes:
    """Plan view (north up) of ``camera.room`` and a little around it, as JPEG bytes."""
    w, h = _check_size(size)
    title_px, name_px = _text_px(h, 0.055), _text_px(h, 0.05)
    x0, y0, x1, y1 = world.room(camera.room).bounds
    pad = 0.4
    x0, y0, x1, y1 = x0 - pad, y0 - pad, x1 + pad, y1 + pad
    top = max(12, round(h * 0.08))  # title strip
    scale = min(w / (x1 - x0), (h - top) / (y1 - y0))
    ox = (w - scale * (x1 - x0)) / 2.0
    oy = top + ((h - top) - scale * (y1 - y0)) / 2.0

    def px(p: Point) -> tuple[float, float]:
        return (ox + (p[0] - x0) * scale, oy + (y1 - p[1]) * scale)

    img = Image.new("RGB", (w, h), (70, 70, 70))
    draw = ImageDraw.Draw(img)
    for room in world.rooms:
        fill = (235, 232, 225) if room.name == camera.room else (180, 178, 172)
        draw.polygon([px(p) for p in room.polygon_xy], fill=fill)
    wedge = [camera.position_xy]
    for k in range(17):
        a = camera.heading_rad - camera.fov_rad / 2.0 + camera.fov_rad * k / 16
        wedge.append((camera.position_xy[0] + camera.range_m * math.cos(a),
                      camera.position_xy[1] + camera.range_m * math.sin(a)))
    draw.polygon([px(p) for p in wedge], outline=(120, 160, 220), width=max(1, h // 180))
    for o in world.objects:
        draw.polygon([px(p) for p in _outline(o)], fill=_rgb(o.color), outline=(30, 30, 30))
    for (ax, ay), (bx, by) in wall_array(world):
        draw.line([px((ax, ay)), px((bx, by))], fill=(20, 20, 20), width=max(2, int(scale * 0.1)))
    for o in world.objects:
        if o.room == camera.room:
            cx, cy = px(o.centroid_xy)
            _name(draw, o.name, cx, cy + name_px / 2, name_px, (0, 0, 90), w, h, top)
    if robber_xy is not None and camera_sees(world, camera, robber_xy):
        rx, ry = px(robber_xy)
        r = max(3.0, ROBBER_RADIUS_M * scale)
        draw.ellipse([rx - r, ry - r, rx + r, ry + r], fill=ROBBER_RGB, outline=(90, 0, 0))
    cx, cy = px(camera.position_xy)
    r = max(3, h // 60)  # the camera itself
    draw.ellipse([cx - r, cy - r, cx + r, cy + r], fill=(40, 90, 200))
    draw.rectangle([0, 0, w, top - 1], fill=(20, 20, 20))
    # The room only when the name does not already say it ("study camera (study)").
    title = camera.name if camera.room in camera.name else f"{camera.name} ({camera.room})"
    draw.text((max(4, top // 4), top // 2), title, fill=(255, 255, 255), anchor="lm",
              font=_font(title_px))
    return _jpeg(img)


def _ray_hits(origin: Point, angles: np.ndarray, segs: np.ndarray) -> tuple[np.ndarray,
                                                                              np.ndarray]:
    """Nearest hit distance per ray and the index of the segment hit (-1: none).

    Ray o + t r meets segment a + u e where t = (a-o)xe / rxe, u = (a-o)xr / rxe, t > 0,
    0 <= u <= 1 (the 2-D cross product a x b = a_x b_y - a_y b_x).
    """
    n_rays = len(angles)
    if len(segs) == 0:
        return np.full(n_rays, np.inf), np.full(n_rays, -1)
    rx, ry = np.cos(angles)[:, None], np.sin(angles)[:, None]
    ax, ay = segs[None, :, 0, 0] - origin[0], segs[None, :, 0, 1] - origin[1]
    ex, ey = segs[None, :, 1, 0] - segs[None, :, 0, 0], segs[None, :, 1, 1] - segs[None, :, 0, 1]
    den = rx * ey - ry * ex
    ok = np.abs(den) > 1e-12
    safe = np.where(ok, den, 1.0)
    t = (ax * ey - ay * ex) / safe
    u = (ax * ry - ay * rx) / safe
    t = np.where(ok & (t > 1e-9) & (u >= 0.0) & (u <= 1.0), t, np.inf)
    idx = np.argmin(t, axis=1)
    best = t[np.arange(n_rays), idx]
    return best, np.where(np.isfinite(best), idx, -1)


def _object_edges(world: Map) -> tuple[np.ndarray, list[int]]:
    segs, owner = [], []
    for i, o in enumerate(world.objects):
        pts = _outline(o)
        for k in range(len(pts)):
            segs.append([pts[k], pts[(k + 1) % len(pts)]])
            owner.append(i)
    return np.array(segs, dtype=float).reshape(-1, 2, 2), owner


def render_cop_frame(world: Map, cop_pose: Pose2D, robber_xy: Point | None,
                     size: Size = FRAME_SIZE, fov_rad: float = COP_FOV_RAD) -> bytes:
    """Perspective view from the cop's forward camera (one ray per image column), JPEG.

    Pinhole camera at height h_c with focal length f = (W/2) / tan(fov/2): a point at height z
    and forward distance d projects to row H/2 - f (z - h_c) / d.
    """
    w, h = _check_size(size)
    f = (w / 2.0) / math.tan(fov_rad / 2.0)
    cols = np.arange(w) + 0.5
    offsets = np.arctan((w / 2.0 - cols) / f)  # left columns look left (counter-clockwise)
    angles = cop_pose.heading_rad + offsets
    origin = (cop_pose.x_m, cop_pose.y_m)
    rows = np.arange(h)[:, None] + 0.5

    img = np.empty((h, w, 3), dtype=np.uint8)
    img[: h // 2] = (200, 205, 215)  # ceiling
    img[h // 2:] = (150, 140, 125)  # floor
    wall_d, _ = _ray_hits(origin, angles, wall_array(world))
    depth = np.minimum(wall_d, COP_VIEW_RANGE_M) * np.cos(offsets)  # perpendicular: no fish-eye

    def band(d: np.ndarray, z0: float, z1: float) -> np.ndarray:
        top = h / 2.0 - f * (z1 - COP_CAMERA_HEIGHT_M) / d
        bottom = h / 2.0 - f * (z0 - COP_CAMERA_HEIGHT_M) / d
        return (rows >= top[None, :]) & (rows <= bottom[None, :])

    visible = np.isfinite(wall_d) & (wall_d <= COP_VIEW_RANGE_M)
    shade = np.clip(1.0 - depth / COP_VIEW_RANGE_M, 0.25, 1.0)
    mask = band(depth, 0.0, WALL_HEIGHT_M) & visible[None, :]
    wall_rgb = (shade[None, :, None] * np.array([235.0, 225.0, 200.0])).astype(np.uint8)
    img[mask] = np.broadcast_to(wall_rgb, (h, w, 3))[mask]

    segs, owner = _object_edges(world)
    obj_d, obj_i = _ray_hits(origin, angles, segs)
    for col in np.flatnonzero((obj_i >= 0) & (obj_d < wall_d) & (obj_d <= COP_VIEW_RANGE_M)):
        o = world.objects[owner[obj_i[col]]]
        z0, z1 = (1.0, 1.6) if min(o.size_xy) < 0.1 else (0.0, OBJECT_HEIGHT_M)  # posters
        d = np.array([obj_d[col] * math.cos(offsets[col])])
        colmask = band(d, z0, z1)[:, 0]
        img[colmask, col] = _rgb(o.color)

    out = Image.fromarray(img, "RGB")
    draw = ImageDraw.Draw(out)
    for o in world.objects:
        _label(draw, o.name, o.centroid_xy, cop_pose, world, f, w, h, fov_rad)
    if robber_xy is not None:
        _draw_robber(draw, robber_xy, cop_pose, world, f, w, h, fov_rad)
    return _jpeg(out)


def _bearing(target: Point, pose: Pose2D, fov_rad: float) -> tuple[float, float] | None:
    dx, dy = target[0] - pose.x_m, target[1] - pose.y_m
    dist = math.hypot(dx, dy)
    off = wrap_angle(math.atan2(dy, dx) - pose.heading_rad)
    if dist < 0.05 or dist > COP_VIEW_RANGE_M or abs(off) > fov_rad / 2.0:
        return None
    return off, dist * math.cos(off)


def _label(draw: ImageDraw.ImageDraw, text: str, xy: Point, pose: Pose2D, world: Map,
           f: float, w: int, h: int, fov_rad: float) -> None:
    b = _bearing(xy, pose, fov_rad)
    if b is None or not line_of_sight(world, (pose.x_m, pose.y_m), xy):
        return
    off, depth = b
    col = w / 2.0 - f * math.tan(off)
    row = h / 2.0 - f * (OBJECT_HEIGHT_M + 0.2 - COP_CAMERA_HEIGHT_M) / depth
    _name(draw, text, col, row, _text_px(h, 0.05), (10, 10, 80), w, h, 0)


def _draw_robber(draw: ImageDraw.ImageDraw, xy: Point, pose: Pose2D, world: Map, f: float,
                 w: int, h: int, fov_rad: float) -> None:
    b = _bearing(xy, pose, fov_rad)
    if b is None or not line_of_sight(world, (pose.x_m, pose.y_m), xy):
        return
    off, depth = b
    col = w / 2.0 - f * math.tan(off)
    r = f * ROBBER_RADIUS_M / depth
    row = h / 2.0 - f * (ROBBER_RADIUS_M - COP_CAMERA_HEIGHT_M) / depth  # a ball on the floor
    draw.ellipse([col - r, row - r, col + r, row + r], fill=ROBBER_RGB, outline=(90, 0, 0))
