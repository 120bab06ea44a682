"""The chaos bench's kill rounds, short (``cnr bench chaos`` runs 100): SIGKILLs of a real
``cnr serve`` in the middle of a stream of operator statements lose nothing acknowledged,
leave an intact database, and the restarted server serves the full replay's belief."""

from __future__ import annotations

from pathlib import Path

import pytest

from cnr.bench.chaos_kills import kill_rounds

pytestmark = pytest.mark.slow


def test_sigkills_lose_nothing_acknowledged(tmp_path: Path) -> None:
    figures = kill_rounds(tmp_path / "data", kills=3, seed=1)
    assert figures["kills"] == 3
    assert figures["acked_inputs"] > 0, "no statement was acknowledged: the test tested nothing"
    assert figures["lost_inputs"] == 0, figures["lost_seqs"]
    assert figures["integrity_ok"] and figures["replay_equal"]
