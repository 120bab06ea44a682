"""``server.chaos_probes``: the figures ``cnr bench chaos`` reports, each from real parts (a real
``cnr robot`` process frozen or killed; real Zenoh and SQLite), and the bounds issue #15 sets."""

from __future__ import annotations

import pytest

from server.chaos_probes import freeze_detect_ms, kill_detect_ms, replay_check, replay_equal

pytestmark = pytest.mark.slow


def test_live_belief_equals_the_replay_after_injected_failures() -> None:
    c = replay_check(steps=14, fail_attempts=frozenset({3, 4, 9}),
                     fail_planner_calls=frozenset({5, 6}))
    assert c.steps_failed == 5 and c.steps_ok == 9  # planner call 5 is attempt 7, and so on
    assert c.equal, "the live belief differs from the belief replayed from the store"
    # Every acknowledged statement and answer is in some step's input, or still pending.
    assert c.inputs_fused + c.inputs_pending == c.inputs_acked and c.inputs_acked >= 14
    assert c.odometry_rejected == {"odom_outside_map": 1, "odom_heading": 1,
                                   "odom_stamp_back": 1, "odom_too_fast": 1}


def test_replay_equal_is_the_bench_figure() -> None:
    assert replay_equal(steps=6, fail_attempts=frozenset({2, 3}),
                        fail_planner_calls=frozenset()) is True


@pytest.mark.parametrize("rate_hz", [2.0, 0.2])  # 0.2 Hz: no step comes in time, the watchdog
def test_a_frozen_robot_is_noticed_by_its_stale_odometry_in_under_1_5_s(rate_hz: float) -> None:
    ms = freeze_detect_ms(rate_hz=rate_hz)
    # Not before the 1 s staleness (its last odometry is at most 0.1 s older than the freeze):
    # it is the odometry that noticed, not the 10 s Zenoh lease.
    assert 850.0 < ms < 1500.0


def test_a_killed_robot_is_noticed_at_once() -> None:
    assert 0.0 < kill_detect_ms() < 1500.0
