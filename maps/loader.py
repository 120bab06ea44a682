"""Loading maps from YAML (our ``cnr-map/1`` format or the original testbed's) and writing them.

``load_map`` / ``parse_map`` collect every problem of a file and raise one :class:`MapError`;
a bad map never half-loads. The format is documented in ``maps/README.md``.
"""

from __future__ import annotations

import os
import textwrap
from collections import Counter
from typing import Any

import yaml

from maps import geometry as geo
from maps.fields import MISSING, Fields, MapError, MapProblem, join
from maps.import_cnr2 import is_cnr2, parse_cnr2
from maps.model import SHAPES, Camera, Door, Map, MapObject, Pose2D, Room
from maps.validation import Draft, Located, build_map

__all__ = [
    "DOCUMENT",
    "FORMAT_ID",
    "MapError",
    "MapProblem",
    "dump_map_yaml",
    "is_cnr2",
    "load_map",
    "parse_map",
    "read_yaml",
    "to_yaml_dict",
]

FORMAT_ID = "cnr-map/1"
UNITS = "metres, radians"
FRAME = "x east (right), y north (up), angles counter-clockwise from +x"
DOCUMENT = "(document)"

_TOP = ("format", "name", "units", "frame", "description", "bounds", "rooms", "doors",
        "objects", "cameras", "cop_start")
_BOUNDS = ("min_x", "min_y", "max_x", "max_y")


def load_map(path: str | os.PathLike[str]) -> Map:
    """Read and validate a map file in either format."""
    data, problems = read_yaml(path)
    f = Fields(str(path))
    f.problems.extend(problems)
    if data is MISSING:
        raise MapError(f.problems)
    return _parse(data, f)


def parse_map(data: Any, source: str) -> Map:
    """Validate already-parsed YAML ``data``; ``source`` names it in problem reports."""
    return _parse(data, Fields(source))


def read_yaml(path: str | os.PathLike[str]) -> tuple[Any, list[MapProblem]]:
    """The YAML document at ``path`` (MISSING if unreadable) and any reading problems,
    including duplicate keys, which PyYAML would otherwise silently collapse."""
    f = Fields(str(path))
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    except OSError as e:
        f.add("(file)", f"cannot read: {e.strerror or e}")
        return MISSING, f.problems
    except UnicodeDecodeError as e:
        # A binary file, or text in another encoding: say where, as a map problem.
        f.add("(file)", f"not UTF-8 text: byte 0x{e.object[e.start]:02x} at offset {e.start} "
                        "(map files are UTF-8 YAML)")
        return MISSING, f.problems
    if "\x00" in text:
        f.add("(file)", "not a text file (it holds NUL bytes)")
        return MISSING, f.problems
    loader = _StrictLoader(text)
    try:
        data = loader.get_single_data()
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else DOCUMENT
        f.add(where, f"invalid YAML: {getattr(e, 'problem', None) or e}")
        return MISSING, f.problems
    finally:
        loader.dispose()
    for line, key in loader.duplicates:
        f.add(f"line {line}", f"duplicate key {key!r} (YAML would keep only the last one)")
    return data, f.problems


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that records duplicate mapping keys."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self.duplicates: list[tuple[int, str]] = []


def _construct_mapping(loader: _StrictLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    loader.flatten_mapping(node)
    seen: set[Any] = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        try:
            if key in seen:
                loader.duplicates.append((key_node.start_mark.line + 1, str(key)))
            seen.add(key)
        except TypeError:  # unhashable key: construct_mapping reports it
            pass
    return loader.construct_mapping(node, deep=True)


_StrictLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG,
    _construct_mapping,
)


def _parse(data: Any, f: Fields) -> Map:
    if not isinstance(data, dict):
        got = "an empty file" if data is None else type(data).__name__
        f.add(DOCUMENT, f"expected a mapping at the top level, got {got}")
        raise MapError(f.problems)
    draft = parse_cnr2(data, f) if is_cnr2(data) else _parse_own(data, f)
    return build_map(draft, f)


def _labels(section: str, items: list[Any]) -> list[str]:
    """Entry paths: ``rooms.study`` for a uniquely named entry, ``rooms[2]`` otherwise."""
    names = [it.get("name") if isinstance(it, dict) else None for it in items]
    counts = Counter(n for n in names if isinstance(n, str))
    return [
        f"{section}.{n}" if isinstance(n, str) and n.strip() and counts[n] == 1
        else f"{section}[{i}]"
        for i, n in enumerate(names)
    ]


def _parse_own(data: dict[str, Any], f: Fields) -> Draft:
    d = Draft()
    f.known_keys(data, _TOP, "")
    fmt = f.get(data, "format", "", required=False)
    if fmt is MISSING:
        f.add("format", f"required field is missing (expected {FORMAT_ID!r})")
    elif fmt != FORMAT_ID:
        f.add("format", f"unsupported format {fmt!r}; expected {FORMAT_ID!r}")
    units = f.get(data, "units", "")
    if units is not MISSING and units != UNITS:
        f.add("units", f"expected {UNITS!r}, got {units!r}")
    for key in ("frame", "description"):  # free prose: any string
        prose = f.get(data, key, "", required=False)
        if prose is not MISSING and not isinstance(prose, str):
            f.add(key, f"expected a string, got {prose!r}")
    d.name = f.text(f.get(data, "name", ""), "name")
    d.bounds = _bounds(f.get(data, "bounds", ""), "bounds", f)
    sections = (("rooms", _room, 1), ("doors", _door, 0), ("objects", _object, 0),
                ("cameras", _camera, 0))
    for section, read, min_len in sections:
        items = f.seq(f.get(data, section, ""), section, min_len=min_len)
        if items is None:
            d.incomplete = d.incomplete or section in ("rooms", "doors")
            d.rooms_known = d.rooms_known and section != "rooms"
            continue
        for path, entry in zip(_labels(section, items), items, strict=True):
            read(entry, path, d, f)
    cop = f.mapping(f.get(data, "cop_start", ""), "cop_start")
    if cop is not None:
        f.known_keys(cop, ("x", "y", "heading_rad"), "cop_start")
        v = [f.number(f.get(cop, k, "cop_start"), join("cop_start", k))
             for k in ("x", "y", "heading_rad")]
        if all(x is not None for x in v):
            d.cop_start = Located("cop_start", Pose2D(*(float(x) for x in v if x is not None)))
    return d


def _bounds(v: Any, path: str, f: Fields) -> tuple[float, float, float, float] | None:
    b = f.vector(v, path, _BOUNDS)
    if b is None:
        return None
    if b[2] <= b[0] or b[3] <= b[1]:
        f.add(path, f"max must exceed min in x and y, got {list(b)}")
        return None
    return (b[0], b[1], b[2], b[3])


def _entry(entry: Any, path: str, keys: tuple[str, ...], f: Fields) -> dict[str, Any] | None:
    e = f.mapping(entry, path)
    if e is not None:
        f.known_keys(e, keys, path)
    return e


def _room(entry: Any, path: str, d: Draft, f: Fields) -> None:
    e = _entry(entry, path, ("name", "box", "polygon"), f)
    if e is None:
        d.incomplete, d.rooms_known = True, False
        return
    name = f.text(f.get(e, "name", path), join(path, "name"), lower=True)
    poly: tuple[geo.Point, ...] | None = None
    renames: dict[str, str] = {}
    if "box" in e and "polygon" in e:
        f.add(path, "give either box or polygon, not both")
    elif "box" in e:
        renames = {"polygon": join(path, "box")}
        box = _bounds(e["box"], join(path, "box"), f)
        poly = None if box is None else geo.box_polygon(*box)
    elif "polygon" in e:
        raw = f.seq(e["polygon"], join(path, "polygon"), min_len=3)
        pts = [f.point(v, f"{path}.polygon[{i}]") for i, v in enumerate(raw or [])]
        if raw is not None and all(p is not None for p in pts):
            poly = tuple(p for p in pts if p is not None)
    else:
        f.add(join(path, "box"), "required field is missing (give box or polygon)")
    if name is None:
        d.incomplete, d.rooms_known = True, False
    elif poly is None:
        d.broken_rooms.add(name)
    else:
        d.rooms.append(Located(path, Room(name, poly), renames))


def _door(entry: Any, path: str, d: Draft, f: Fields) -> None:
    e = _entry(entry, path, ("name", "rooms", "segment"), f)
    if e is None:
        d.incomplete = True
        return
    name = f.text(f.get(e, "name", path), join(path, "name"))
    rooms = f.get(e, "rooms", path)
    pair: list[str | None] = [None, None]
    if rooms is not MISSING:
        if isinstance(rooms, list) and len(rooms) == 2:
            pair = [f.text(r, join(path, "rooms"), lower=True) for r in rooms]
        else:
            f.add(join(path, "rooms"), f"expected a list of two room names, got {rooms!r}")
    seg = f.get(e, "segment", path)
    ends: list[geo.Point | None] = [None, None]
    if seg is not MISSING:
        if isinstance(seg, list) and len(seg) == 2:
            ends = [f.point(p, join(path, "segment")) for p in seg]
        else:
            f.add(join(path, "segment"), f"expected [[x, y], [x, y]], got {seg!r}")
    a, b = pair
    p, q = ends
    if name is None or a is None or b is None or p is None or q is None:
        d.incomplete = True
        return
    d.doors.append(Located(path, Door(name, (a, b), p, q)))


def _object(entry: Any, path: str, d: Draft, f: Fields) -> None:
    keys = ("name", "room", "centroid", "size", "orientation_rad", "shape", "color")
    e = _entry(entry, path, keys, f)
    if e is None:
        return
    name = f.text(f.get(e, "name", path), join(path, "name"), lower=True)
    room = f.text(f.get(e, "room", path), join(path, "room"), lower=True)
    centroid = f.point(f.get(e, "centroid", path), join(path, "centroid"))
    size = f.vector(f.get(e, "size", path), join(path, "size"), positive=True)
    theta = f.number(f.get(e, "orientation_rad", path), join(path, "orientation_rad"))
    shape = f.get(e, "shape", path)
    if shape is not MISSING and shape not in SHAPES:
        f.add(join(path, "shape"), f"expected one of {', '.join(SHAPES)}, got {shape!r}")
    color = f.text(f.get(e, "color", path), join(path, "color"))
    if (name is None or room is None or centroid is None or size is None or theta is None
            or shape not in SHAPES or color is None):
        return
    d.objects.append(Located(path, MapObject(name, room, centroid, (size[0], size[1]), theta,
                                             shape, color)))


def _camera(entry: Any, path: str, d: Draft, f: Fields) -> None:
    keys = ("name", "room", "position", "heading_rad", "fov_rad", "range_m", "height_m")
    e = _entry(entry, path, keys, f)
    if e is None:
        return
    name = f.text(f.get(e, "name", path), join(path, "name"))
    room = f.text(f.get(e, "room", path), join(path, "room"), lower=True)
    pos = f.point(f.get(e, "position", path), join(path, "position"))
    heading = f.number(f.get(e, "heading_rad", path), join(path, "heading_rad"))
    rest = [f.positive(f.get(e, k, path), join(path, k)) for k in keys[4:]]
    if name is None or room is None or pos is None or heading is None or None in rest:
        return
    fov, reach, height = (float(x) for x in rest if x is not None)
    d.cameras.append(Located(path, Camera(name, room, pos, heading, fov, reach, height)))


# --- writing -----------------------------------------------------------------------------


def to_yaml_dict(m: Map, description: str | None = None) -> dict[str, Any]:
    """``m`` in our format, ready for ``yaml.dump``; reads back to the same map and digest."""
    out: dict[str, Any] = {"format": FORMAT_ID, "name": m.name, "units": UNITS, "frame": FRAME}
    if description:
        out["description"] = textwrap.fill(description, 90) + "\n"
    out["bounds"] = list(m.bounds)
    out["rooms"] = [_room_dict(r) for r in m.rooms]
    out["doors"] = [
        {"name": d.name, "rooms": list(d.rooms), "segment": [list(d.a_xy), list(d.b_xy)]}
        for d in m.doors
    ]
    out["objects"] = [
        {"name": o.name, "room": o.room, "centroid": list(o.centroid_xy),
         "size": list(o.size_xy), "orientation_rad": o.orientation_rad, "shape": o.shape,
         "color": o.color}
        for o in m.objects
    ]
    out["cameras"] = [
        {"name": c.name, "room": c.room, "position": list(c.position_xy),
         "heading_rad": c.heading_rad, "fov_rad": c.fov_rad, "range_m": c.range_m,
         "height_m": c.height_m}
        for c in m.cameras
    ]
    p = m.cop_start
    out["cop_start"] = {"x": p.x_m, "y": p.y_m, "heading_rad": p.heading_rad}
    return out


def _room_dict(r: Room) -> dict[str, Any]:
    if r.polygon_xy == geo.box_polygon(*r.bounds):
        return {"name": r.name, "box": list(r.bounds)}
    return {"name": r.name, "polygon": [list(p) for p in r.polygon_xy]}


class _Dumper(yaml.SafeDumper):
    """Block style for structure, flow style for coordinate lists such as ``[x, y]``."""


def _represent_list(dumper: yaml.SafeDumper, data: list[Any]) -> yaml.Node:
    def flat(v: Any) -> bool:
        return isinstance(v, int | float | str)

    flow = all(flat(v) or (isinstance(v, list) and all(flat(w) for w in v)) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


def _represent_str(dumper: yaml.SafeDumper, data: str) -> yaml.Node:
    style = "|" if "\n" in data else None  # keep long prose readable as a block
    return dumper.represent_scalar("tag:yaml.org,2002:str", data, style=style)


_Dumper.add_representer(list, _represent_list)
_Dumper.add_representer(str, _represent_str)


def dump_map_yaml(m: Map, header: str = "", description: str | None = None) -> str:
    """YAML text of ``m`` (floats written exactly), with ``header`` as leading comments."""
    body = yaml.dump(to_yaml_dict(m, description), Dumper=_Dumper, sort_keys=False,
                     allow_unicode=True, width=100)
    comments = "".join(f"# {line}".rstrip() + "\n" for line in header.splitlines())
    return comments + body
