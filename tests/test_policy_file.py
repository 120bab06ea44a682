"""Policy files are keyed by the code that solved them: a change to the solver's code makes a
cached file stale, with no version string to bump by hand; prose edits do not."""

from __future__ import annotations

import gzip
import importlib
import json
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest

from maps.model import Map
from policies.planning.policy_store import PolicySet, StalePolicyError
from policies.planning.solve_map import solve_policies
from server.policy_file import (
    PolicyFileError,
    code_digest,
    load_policy_set,
    module_digests,
    write_policy_set,
)

PKG = "cnr_digest_probe"


@pytest.fixture()
def probe(tmp_path: Path) -> Iterator[Path]:
    """A throwaway package on sys.path: ``a`` imports ``b``; ``c`` is imported by nobody."""
    root = tmp_path / PKG
    root.mkdir()
    (root / "__init__.py").write_text("")
    (root / "a.py").write_text(f"from {PKG}.b import twice\n\n\ndef f(x):\n    return twice(x)\n")
    (root / "b.py").write_text('def twice(x):\n    """Double it."""\n    return 2 * x  # exact\n')
    (root / "c.py").write_text("Z = 3\n")
    sys.path.insert(0, str(tmp_path))
    importlib.invalidate_caches()
    yield root
    sys.path.remove(str(tmp_path))
    for name in [m for m in sys.modules if m == PKG or m.startswith(PKG + ".")]:
        del sys.modules[name]


def _digest() -> dict[str, str]:
    return module_digests((f"{PKG}.a",), packages=(PKG,))


def test_the_digest_follows_imports_and_code_not_prose(probe: Path) -> None:
    before = _digest()
    assert set(before) == {f"{PKG}.a", f"{PKG}.b"}  # c is not imported by the solve
    (probe / "b.py").write_text(textwrap.dedent('''\
        def twice(x):
            """Double it, as the paper says."""
            return 2 * x  # exact, and a new comment
    '''))
    (probe / "c.py").write_text("Z = 4\n")
    assert _digest() == before  # a docstring, a comment, a module the solve does not run
    (probe / "b.py").write_text("def twice(x):\n    return 2.0 * x\n")
    after = _digest()
    assert after[f"{PKG}.b"] != before[f"{PKG}.b"]
    assert after[f"{PKG}.a"] == before[f"{PKG}.a"]


def test_the_solve_digest_covers_the_solvers_not_the_decisions() -> None:
    modules = set(code_digest())
    assert {"policies.planning.room_solver", "policies.planning.pbvi",
            "policies.planning.room_graph_pomdp", "policies.belief.vb_mixture",
            "policies.mixtures.reduction", "maps.geometry"} <= modules
    assert not modules & {"policies.planning.hierarchy", "policies.belief.filter_step",
                          "server.policy_file"}


@pytest.fixture(scope="module")
def policy_set(map_a: Map) -> PolicySet:
    ps, _ = solve_policies(map_a, seed=3, n_beliefs=6, max_iterations=1, upper_n_beliefs=10,
                           upper_max_iterations=10)
    return ps


def _rewrite(path: Path, edit: dict[str, object]) -> None:
    with gzip.open(path, "rt", encoding="utf-8") as fh:
        data = json.load(fh)
    data.update(edit)
    with gzip.open(path, "wt", encoding="utf-8") as fh:
        json.dump(data, fh)


def test_a_file_from_other_solver_code_is_refused_naming_the_module(
    tmp_path: Path, map_a: Map, policy_set: PolicySet
) -> None:
    path = tmp_path / "mapA.policy.json.gz"
    write_policy_set(path, policy_set)
    assert load_policy_set(path, map_a).map_digest == map_a.digest
    changed = dict(code_digest())
    changed["policies.planning.pbvi"] = "0" * 64
    _rewrite(path, {"code": changed})
    with pytest.raises(StalePolicyError, match=r"solver code changed since the file was "
                                               r"solved: policies\.planning\.pbvi"):
        load_policy_set(path, map_a)
    _rewrite(path, {"code": None})
    with pytest.raises(StalePolicyError, match="records no solver code digest"):
        load_policy_set(path, map_a)


def test_map_and_code_problems_are_named_together(tmp_path: Path, map_a: Map,
                                                  policy_set: PolicySet) -> None:
    path = tmp_path / "mapA.policy.json.gz"
    write_policy_set(path, policy_set)
    changed = {**code_digest(), "policies.planning.room_solver": "f" * 64}
    _rewrite(path, {"code": changed, "map_digest": "0" * 64})
    with pytest.raises(StalePolicyError) as err:
        load_policy_set(path, map_a)
    assert "map digest differs" in str(err.value)
    assert "policies.planning.room_solver" in str(err.value)


def test_an_unreadable_file_names_itself(tmp_path: Path, map_a: Map) -> None:
    bad = tmp_path / "x.policy.json.gz"
    bad.write_bytes(b"not gzip")
    with pytest.raises(PolicyFileError, match=r"x\.policy\.json\.gz: not a gzip JSON"):
        load_policy_set(bad, map_a)
