"""Throughput of the event store: durable single appends and batched odometry.

``bench_store(tmp_dir)`` returns rows/s figures for ``cnr bench store``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from server.event_payloads import EventKind
from server.store import EventStore, NewEvent


def bench_store(
    tmp_dir: Path | str, n_inputs: int = 300, n_odometry: int = 20_000, batch: int = 100
) -> dict[str, Any]:
    """Appends/s of durable human inputs (one fsynced commit each) and odometry rows/s in
    batches of ``batch`` (one transaction per batch), on a fresh file in ``tmp_dir``."""
    path = Path(tmp_dir) / "store_bench.sqlite"
    for stale in (path, path.with_name(path.name + "-wal"), path.with_name(path.name + "-shm")):
        stale.unlink(missing_ok=True)
    with EventStore(path) as store:
        sid = store.create_session("bench", "0" * 64, "both", stamp_s=0.0).id
        statement = {
            "positive": True, "relation": "inside", "reference": "kitchen", "kind": "room",
            "text": "I know Roy is inside the kitchen",
        }
        t0 = time.perf_counter()
        for i in range(n_inputs):
            store.append(sid, EventKind.STATEMENT, "human", statement, stamp_s=float(i))
        inputs_s = time.perf_counter() - t0

        t0 = time.perf_counter()
        for start in range(0, n_odometry, batch):
            rows = [
                NewEvent(EventKind.ODOMETRY, "robot/cop1",
                         {"robot_id": "cop1", "x_m": 0.01 * i, "y_m": 1.0, "heading_rad": 0.5},
                         0.1 * i)
                for i in range(start, min(start + batch, n_odometry))
            ]
            store.append_many(sid, rows)
        odom_s = time.perf_counter() - t0

        t0 = time.perf_counter()
        n_read = len(store.events(sid))
        read_s = time.perf_counter() - t0
    for f in (path, path.with_name(path.name + "-wal"), path.with_name(path.name + "-shm")):
        f.unlink(missing_ok=True)
    return {
        "durable_appends_per_s": n_inputs / inputs_s,
        "durable_append_ms_mean": 1e3 * inputs_s / n_inputs,
        "odometry_rows_per_s": n_odometry / odom_s,
        "odometry_batch": batch,
        "read_rows_per_s": n_read / read_s,
    }
