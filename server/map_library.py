"""The maps a server knows: the bundled ones and every map file in ``CNR_MAPS_DIR``.

A bad file in the folder is skipped and its problems kept (shown to experimenters), never a
reason not to start. A map uploaded by an experimenter is checked by the same loader, then
written to the folder atomically under its map name, so it is there after a restart.
"""

from __future__ import annotations

import logging
import os
import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from maps import BUNDLED, bundled_map_path
from maps.fields import MapError, MapProblem
from maps.loader import load_map
from maps.model import Map

log = logging.getLogger(__name__)
SUFFIXES = (".yaml", ".yml", ".json")
#: A map name becomes a file name: no path separators or dots to climb out of the folder.
_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
#: Within the server's default request body limit (64 KiB) with room for the JSON around it.
MAX_MAP_BYTES = 60_000


@dataclass
class MapLibrary:
    worlds: dict[str, Map] = field(default_factory=dict)
    #: Files of the folder that did not load, with their problems.
    problems: list[MapProblem] = field(default_factory=list)
    folder: Path | None = None
    #: The folder's file of each map loaded from it or uploaded.
    files: dict[str, Path] = field(default_factory=dict)

    def ref(self, name: str) -> str:
        """What ``cnr solve`` and the agents take for map ``name``: its file in the folder,
        or a bundled map's name."""
        path = self.files.get(name)
        return str(path) if path is not None else name


def load_library(folder: Path | None) -> MapLibrary:
    """The bundled maps, then each map file of ``folder`` (sorted by name)."""
    lib = MapLibrary({name: load_map(bundled_map_path(name)) for name in BUNDLED},
                     folder=folder)
    if folder is None or not folder.is_dir():
        return lib
    for path in sorted(p for p in folder.iterdir() if p.suffix.lower() in SUFFIXES):
        try:
            m = load_map(path)
        except MapError as e:
            lib.problems.extend(e.problems)
            log.warning("maps: %s skipped: %s", path, "; ".join(str(p) for p in e.problems))
            continue
        if m.name in lib.worlds:
            lib.problems.append(MapProblem(str(path), "name", f"map name {m.name!r} is "
                                           "already taken by another map; rename it"))
            log.warning("maps: %s skipped: its name %r is taken", path, m.name)
            continue
        lib.worlds[m.name] = m
        lib.files[m.name] = path
    return lib


def add_map(lib: MapLibrary, text: str, filename: str = "upload.yaml") -> Map:
    """Check ``text`` as a map file; if it loads and its name is free (or the same map),
    write it to the folder and add it. ``MapError`` names every problem."""
    source = Path(filename).name or "upload.yaml"
    if lib.folder is None:
        raise MapError([MapProblem(source, "(server)", "this server has no maps folder "
                                   "(set CNR_MAPS_DIR)")])
    if len(text.encode("utf-8")) > MAX_MAP_BYTES:
        raise MapError([MapProblem(source, "(file)", f"larger than {MAX_MAP_BYTES} bytes")])
    suffix = Path(source).suffix.lower() if Path(source).suffix.lower() in SUFFIXES else ".yaml"
    lib.folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".upload-", suffix=suffix, dir=lib.folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        try:
            m = load_map(tmp)
        except MapError as e:  # name the upload, not the temp file
            raise MapError([MapProblem(source, p.field, p.reason) for p in e.problems]) from None
        check_file_name(m, source)
        old = lib.worlds.get(m.name)
        if old is not None:
            if old.digest != m.digest:
                raise MapError([MapProblem(source, "name", f"map name {m.name!r} is taken by "
                                           "a different map; rename it")])
            return old  # the same map again: nothing to write
        dest = lib.folder / f"{m.name}{suffix}"
        os.replace(tmp, dest)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    lib.worlds[m.name] = m
    lib.files[m.name] = dest
    return m


def check_file_name(world: Map, source: str) -> None:
    """A map's name becomes its file's name in the folder: ``MapError`` unless it is safe."""
    if not _SAFE_NAME.match(world.name):
        raise MapError([MapProblem(source, "name", f"{world.name!r}: use letters, digits, "
                                   "'-' and '_' (it names a file on the server)")])


def replace_map_file(folder: Path, world: Map, source: Path) -> Path:
    """Copy the checked map file ``source`` into ``folder`` as ``<name><suffix>``, replacing
    any older file of that map name (the file given wins); the copy is atomic."""
    check_file_name(world, str(source))
    folder.mkdir(parents=True, exist_ok=True)
    suffix = source.suffix.lower() if source.suffix.lower() in SUFFIXES else ".yaml"
    fd, tmp = tempfile.mkstemp(prefix=".copy-", suffix=suffix, dir=folder)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(source.read_bytes())
        for old in folder.iterdir():
            if old.stem == world.name and old.suffix.lower() in SUFFIXES:
                old.unlink()
        dest = folder / f"{world.name}{suffix}"
        os.replace(tmp, dest)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return dest
