"""The command line's result tables (rich): numbers right-aligned, a label column on the left."""

from __future__ import annotations

from collections.abc import Sequence

from rich.table import Table


def results_table(title: str, columns: Sequence[str], label_left: bool = False) -> Table:
    """A table of ``columns``, all right-aligned but the first when ``label_left``."""
    table = Table(title=title)
    for i, col in enumerate(columns):
        table.add_column(col, justify="left" if label_left and i == 0 else "right")
    return table


__all__ = ["results_table"]
