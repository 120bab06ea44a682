"""``cnr bench generalize`` (cnr/bench/generalize.py): reproducible bit for bit whatever the
number of workers, resumable, pooled figures equal to the per-map pairs put together."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cnr.bench.generalize import (
    GeneralizeSettings,
    SolveSettings,
    plot_forest,
    reliability,
    run_generalize,
)
from maps.generate import generate_map
from maps.model import Map

TINY = GeneralizeSettings(
    seeds=2, max_start_rooms=1, baselines=("greedy_room", "fixed_sweep"), max_steps=40,
    solve=SolveSettings(n_beliefs=6, max_iterations=1, upper_n_beliefs=10,
                        upper_max_iterations=10))
TIMING = ("solve_seconds", "solve", "run_seconds", "settings")


@pytest.fixture(scope="module")
def worlds() -> list[Map]:
    return [generate_map(4, 1, 0, name="tiny-a"), generate_map(4, 2, 1, name="tiny-b")]


def _without_timing(figures: dict[str, Any]) -> dict[str, Any]:
    maps = {n: {k: v for k, v in m.items() if k not in TIMING}
            for n, m in figures["maps"].items()}
    return {"maps": maps, "pooled": figures["pooled"]}


@pytest.fixture(scope="module")
def one_and_two(worlds: list[Map], tmp_path_factory: pytest.TempPathFactory
                ) -> tuple[dict[str, Any], dict[str, Any], Path, Path]:
    out = []
    for workers in (1, 2):
        base = tmp_path_factory.mktemp(f"w{workers}")
        figures = run_generalize(worlds, replace(TINY, workers=workers), base / "out",
                                 base / "cache")
        out.append((figures, base))
    (f1, b1), (f2, b2) = out
    return f1, f2, b1, b2


def test_one_and_two_workers_agree_bit_for_bit(one_and_two: Any) -> None:
    f1, f2, b1, b2 = one_and_two
    assert json.dumps(_without_timing(f1), sort_keys=True) == \
        json.dumps(_without_timing(f2), sort_keys=True)
    for name in ("tiny-a", "tiny-b"):
        assert (b1 / "out" / name / "runs.csv").read_bytes() == \
            (b2 / "out" / name / "runs.csv").read_bytes()
        assert (b1 / "cache" / "policies" / f"{name}.policy.json.gz").read_bytes() == \
            (b2 / "cache" / "policies" / f"{name}.policy.json.gz").read_bytes()


def test_the_figures_have_the_contracted_keys(one_and_two: Any) -> None:
    figures = one_and_two[0]
    assert set(figures["maps"]) == {"tiny-a", "tiny-b"}
    for m in figures["maps"].values():
        assert {"conditions", "baselines", "paired", "reliability"} <= set(m)
        assert set(m["conditions"]) == {"no_human", "push_only", "pull_only", "both"}
    paired = figures["pooled"]["paired"]
    for key in ("both - push_only", "both - pull_only", "pull_only - no_human",
                "hierarchy:both - greedy_room", "hierarchy:both - fixed_sweep"):
        assert set(paired[key]) == {"mean_diff_steps", "ci95", "pairs"}
    assert set(figures["solve_seconds"]) == {"tiny-a", "tiny-b"}


def test_pooled_pairs_are_the_maps_pairs_together(one_and_two: Any) -> None:
    figures = one_and_two[0]
    for key, p in figures["pooled"]["paired"].items():
        per_map = [m["paired"][key] for m in figures["maps"].values()]
        assert p["pairs"] == sum(m["pairs"] for m in per_map)
        mean = sum(m["mean_diff_steps"] * m["pairs"] for m in per_map) / p["pairs"]
        assert p["mean_diff_steps"] == pytest.approx(mean, abs=1e-12)


def test_a_second_run_resumes_without_running_again(one_and_two: Any, worlds: list[Map]
                                                    ) -> None:
    f1, _, b1, _ = one_and_two
    runs = b1 / "out" / "tiny-a" / "runs.csv"
    stamp = runs.stat().st_mtime_ns
    again = run_generalize(worlds, replace(TINY, workers=2), b1 / "out", b1 / "cache")
    assert runs.stat().st_mtime_ns == stamp  # neither solved nor run again
    assert again["maps"] == f1["maps"]


def test_forest_plot_is_drawn(one_and_two: Any, tmp_path: Path) -> None:
    png = plot_forest(one_and_two[0], tmp_path / "forest.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_reliability_bins_against_a_direct_count() -> None:
    rng = np.random.default_rng(4)
    p = rng.uniform(0.2, 1.0, 5000)
    hits = rng.random(5000) < p  # a calibrated belief: gaps are sampling noise only
    r = reliability(list(zip(p.tolist(), hits.tolist(), strict=True)))
    assert r["samples"] == 5000
    assert r["hit_rate"] == pytest.approx(hits.mean())
    assert sum(b["samples"] for b in r["bins"]) == 5000
    # 500-ish samples a bin: a binomial sd of at most 0.022, so 4 sd is 0.09.
    assert r["max_bin_gap"] < 0.09
    over = reliability([(0.9, bool(h)) for h in (rng.random(1000) < 0.5)])
    assert over["max_bin_gap"] == pytest.approx(0.4, abs=0.07)  # said 0.9, right half the time
