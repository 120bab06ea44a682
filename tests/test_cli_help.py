"""Every option's help text reaches ``--help`` whole: units in brackets ("[m]", "[Hz]") are
not eaten as markup, and nothing is cut off at 80 columns."""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

import typer.main
from typer.testing import CliRunner

from cnr.cli import app


def _commands(cmd: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    if hasattr(cmd, "commands"):  # a group (typer's own, not necessarily click's)
        for name, sub in cmd.commands.items():
            yield from _commands(sub, (*path, name))
    else:
        yield path, cmd


def test_help_texts_keep_their_bracketed_units() -> None:
    root = typer.main.get_command(app)
    runner = CliRunner()
    checked = 0
    for path, cmd in _commands(root):
        out = runner.invoke(app, [*path, "--help"], env={"COLUMNS": "80"}, prog_name="cnr")
        assert out.exit_code == 0, (path, out.output)
        flat = " ".join(out.output.split())
        for p in cmd.params:
            text = getattr(p, "help", None) or ""
            for unit in re.findall(r"\[[^\]]+\]", text):
                assert unit in flat, f"cnr {' '.join(path)} --help lost {unit!r} of {p.name}"
                checked += 1
    assert checked >= 3  # the test looks at something: solve's [reward] and [m], serve's [Hz]


def test_help_shows_every_default_whole_at_80_columns() -> None:
    # Rich's boxes truncated long defaults with "…" at 80 columns; plain help wraps them.
    root = typer.main.get_command(app)
    runner = CliRunner()
    seen = 0
    for path, cmd in _commands(root):
        out = runner.invoke(app, [*path, "--help"], env={"COLUMNS": "80"}, prog_name="cnr")
        dense = "".join(out.output.split())
        assert "…" not in out.output, f"cnr {' '.join(path)} --help truncates"
        for p in cmd.params:
            if (getattr(p, "show_default", False) and not isinstance(p.default, bool)
                    and p.default not in (None, "")):
                default = p.default if not isinstance(p.default, list | tuple) else \
                    ",".join(map(str, p.default))
                if isinstance(default, str | int | float):
                    assert "".join(str(default).split()) in dense, (path, p.name, default)
                    seen += 1
    assert seen >= 10
