"""The layers of the code (docs/architecture.md): no import from a lower layer to a higher one,
and no import circle between modules.

Layers, lowest first: ``maps`` (the map model and geometry), ``policies`` (the numerical core:
``mixtures`` < ``belief`` < ``planning``), ``robot_agent`` (the wire contract and simulated
agents), ``server``, ``cnr`` (the command line, experiments, benchmarks). Every import counts,
also those inside functions, since a lazy import is a dependency all the same.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("maps", "policies", "robot_agent", "server", "cnr")
#: Rank of each layer; a module may import only modules of its own rank or lower.
RANKS = {
    "maps": 0,
    "policies": 1,  # policies/__init__.py and policies/param_checks.py: shared by the core
    "policies.mixtures": 2,
    "policies.belief": 3,
    "policies.planning": 4,
    "robot_agent": 5,
    "server": 6,
    "cnr": 7,
}


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _rank(module: str) -> int:
    best = max((k for k in RANKS if module == k or module.startswith(k + ".")), key=len)
    return RANKS[best]


def _imports(module: str, path: Path, top_level_only: bool) -> set[str]:
    """Project modules imported by ``module`` (``from a import b`` counts ``a.b`` if that is a
    module, else ``a``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    found: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names)
    return {m for m in found if m in MODULES and m != module}


def test_the_layers_cover_every_module() -> None:
    assert len(MODULES) > 80, sorted(MODULES)
    assert {_rank(m) for m in MODULES} == set(RANKS.values())


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_import_from_a_lower_layer_to_a_higher_one(module: str) -> None:
    upward = sorted(m for m in _imports(module, MODULES[module], top_level_only=False)
                    if _rank(m) > _rank(module))
    assert not upward, f"{module} (layer {_rank(module)}) imports higher layers: {upward}"


def test_no_import_circle() -> None:
    """Module-level imports form no cycle (a package's ``__init__`` aside, which its own
    modules import implicitly anyway)."""
    graph = {m: _imports(m, p, top_level_only=True) for m, p in MODULES.items()}
    state: dict[str, int] = {}  # 1 = on the current path, 2 = done
    path: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        path.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycle = [*path[path.index(n):], n]
                raise AssertionError("import circle: " + " -> ".join(cycle))
            if n not in state:
                visit(n)
        path.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
