"""The README's layout table matches the tree: every folder it lists exists, and every Python
package of the project is listed."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOP = ("maps", "policies", "robot_agent", "server", "web", "cnr", "docs", "tests")


def _listed() -> set[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    table = text[text.index("## Layout"):].split("\n## ")[0]
    return {m.rstrip("/") for m in re.findall(r"^\| `([\w/]+)/` \|", table, flags=re.M)}


def test_every_listed_folder_exists() -> None:
    listed = _listed()
    assert set(TOP) <= listed
    missing = sorted(f for f in listed if not (ROOT / f).is_dir())
    assert not missing, f"README lists folders that do not exist: {missing}"


def test_every_package_is_listed() -> None:
    packages = {str(p.parent.relative_to(ROOT)) for top in TOP
                for p in (ROOT / top).rglob("__init__.py")}
    assert "policies/belief" in packages
    unlisted = sorted(p for p in packages if p not in _listed())
    assert not unlisted, f"packages missing from the README's layout table: {unlisted}"
