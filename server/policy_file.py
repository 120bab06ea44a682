"""Policy files: a map's solved policies as gzip JSON, keyed by the code that solved them.

The file holds :meth:`PolicySet.to_dict` (map digest and the upper, room and fusion
parameters) plus ``"code"``: a digest of every module the solve runs, taken from their
syntax trees (docstrings and comments left out, so editing prose does not invalidate a
policy). :func:`load_policy_set` refuses a file whose map, parameters or solver code
differ from the live ones and names each difference, so no version string is bumped by
hand. Files are written atomically (temp file + rename): a reader never sees half a file.
"""

from __future__ import annotations

import ast
import functools
import gzip
import hashlib
import importlib.util
import json
import os
import tempfile
from pathlib import Path
from typing import Any

from maps.model import Map
from policies.belief.params import FusionParams
from policies.planning.policy_store import PolicySet, StalePolicyError
from policies.planning.room_graph_pomdp import UpperParams
from policies.planning.room_pomdp import RoomPOMDPParams

__all__ = ["DATA_DIR", "PolicyFileError", "code_digest", "default_policy_path",
           "load_policy_set", "module_digests", "read_policy_file", "write_policy_set"]

DATA_DIR = Path("cnr-data")
#: The solve's entry points: the room VB-POMDP solver and the upper room-graph PBVI.
SOLVE_ROOTS = ("policies.planning.solve_map",)
#: Decision-time code the solve's entry module imports but whose changes leave the alphas
#: valid (the hierarchy reads a policy; it does not make one).
DECISION_ONLY = frozenset({"policies.planning.policy_store", "policies.planning.hierarchy",
                           "policies.planning.room_paths", "policies.belief.room_probability"})
_PACKAGES = ("policies", "maps")


class PolicyFileError(ValueError):
    """A policy file that cannot be read at all (missing, not gzip, not JSON)."""


def default_policy_path(world: Map, data_dir: Path = DATA_DIR) -> Path:
    """Where ``cnr solve`` caches the policy of ``world`` under ``data_dir``."""
    return data_dir / "policies" / f"{world.name}.policy.json.gz"


def _module_source(name: str) -> tuple[str, Path]:
    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError(name)
    path = Path(spec.origin)
    return path.read_text(encoding="utf-8"), path


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
                and body and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return tree


def _imports(tree: ast.AST, module: str, is_package: bool,
             packages: tuple[str, ...]) -> set[str]:
    """Project modules that ``module`` imports (``from a.b import c`` counts ``a.b.c`` when
    that is a module, else ``a.b``)."""
    out: set[str] = set()
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = module.split(".")[: len(module.split(".")) - node.level + is_package]
                base = ".".join([*parts, base] if base else parts)
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        out.update(n for n in names if n.split(".")[0] in packages and _is_module(n))
    return out


def _is_module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:  # ``a.b.attr`` where ``a.b`` is a module, not a package
        return False


def module_digests(roots: tuple[str, ...], skip: frozenset[str] = frozenset(),
                   packages: tuple[str, ...] = _PACKAGES) -> dict[str, str]:
    """``{module: sha256 of its docstring-free syntax tree}`` for ``roots`` and every module
    of ``packages`` they import, transitively; ``skip`` modules (and what only they import)
    left out."""
    seen: dict[str, str] = {}
    todo = list(roots)
    while todo:
        name = todo.pop()
        if name in seen or name in skip:
            continue
        source, path = _module_source(name)
        tree = _strip_docstrings(ast.parse(source, filename=str(path)))
        seen[name] = hashlib.sha256(ast.dump(tree).encode("utf-8")).hexdigest()
        todo.extend(_imports(tree, name, path.name == "__init__.py", packages))
    return dict(sorted(seen.items()))


@functools.cache
def code_digest() -> dict[str, str]:
    """The digests of every module the solve runs (:data:`SOLVE_ROOTS`, decision-only
    modules aside): what a policy file is keyed by."""
    return module_digests(SOLVE_ROOTS, DECISION_ONLY)


def write_policy_set(path: Path, policy_set: PolicySet) -> int:
    """Write gzip JSON with the solver code's digest, atomically; returns the size in bytes."""
    path.parent.mkdir(parents=True, exist_ok=True)
    record = {**policy_set.to_dict(), "code": code_digest()}
    data = json.dumps(record, separators=(",", ":")).encode("utf-8")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o644)  # mkstemp's 0600 would survive the rename
        with os.fdopen(fd, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as gz:
            gz.write(data)
            gz.flush()
            raw.flush()
            os.fsync(raw.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path.stat().st_size


def read_policy_file(path: Path) -> dict[str, Any]:
    """The file's JSON object; :class:`PolicyFileError` naming the file when unreadable."""
    try:
        with gzip.open(path, "rt", encoding="utf-8") as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise PolicyFileError(f"{path}: no policy file; solve it with `cnr solve`") from None
    except (OSError, EOFError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise PolicyFileError(f"{path}: not a gzip JSON policy file ({e})") from None
    if not isinstance(data, dict):
        raise PolicyFileError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def code_changes(stored: object, now: dict[str, str]) -> list[str]:
    """What differs between a file's code digest and the live one, module by module."""
    if not isinstance(stored, dict):
        return ["the file records no solver code digest (solved before policies were keyed "
                "by code)"]
    changed = sorted(m for m in now if m in stored and stored[m] != now[m])
    added = sorted(set(now) - set(stored))
    gone = sorted(set(stored) - set(now))
    out = []
    if changed:
        out.append(f"solver code changed since the file was solved: {', '.join(changed)}")
    if added:
        out.append(f"the solve now also runs {', '.join(added)}")
    if gone:
        out.append(f"the solve no longer runs {', '.join(gone)}")
    return out


def load_policy_set(
    path: Path, world: Map, upper_params: UpperParams | None = None,
    room_params: RoomPOMDPParams | None = None, fusion_params: FusionParams | None = None,
) -> PolicySet:
    """The policy set in ``path`` for ``world``, the live parameters and the live solver
    code; raises ``StalePolicyError`` (naming what differs) or ``PolicyFileError``."""
    data = read_policy_file(path)
    stale = code_changes(data.get("code"), code_digest())
    try:
        policy = PolicySet.from_dict(data, world, upper_params, room_params, fusion_params)
    except StalePolicyError as e:
        raise StalePolicyError(f"{path}: {'; '.join([str(e), *stale])}") from None
    except (KeyError, TypeError, ValueError) as e:
        raise PolicyFileError(f"{path}: malformed policy file ({type(e).__name__}: {e})") from None
    if stale:
        raise StalePolicyError(f"{path}: stale policy set for map {world.name!r}; re-solve it "
                               f"(cnr solve): {'; '.join(stale)}")
    return policy
