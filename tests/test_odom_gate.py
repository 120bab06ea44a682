"""``server.odom_gate.OdomGate``: finite but absurd odometry is refused with a named reason, and
a refusal changes nothing (the next message is judged against the last good one)."""

from __future__ import annotations

import pytest

from robot_agent import wire
from server.odom_gate import BAD_HEADING, OUTSIDE_MAP, STAMP_BACK, TOO_FAST, OdomGate, OdomLimits

BOUNDS = (-5.0, -2.5, 5.0, 2.5)


def odom(stamp: float, x: float = 0.0, y: float = 0.0, heading: float = 0.0) -> wire.Odometry:
    return wire.Odometry(robot_id="cop1", stamp_s=stamp, x_m=x, y_m=y, heading_rad=heading,
                         v_mps=0.0, omega_rps=0.0)


@pytest.fixture
def gate() -> OdomGate:
    g = OdomGate(OdomLimits(max_speed_mps=2.0, margin_m=1.0, jump_slack_m=0.5))
    g.check(odom(100.0), BOUNDS)
    return g


@pytest.mark.parametrize(("msg", "reason", "named"), [
    (odom(101.0, x=1e300), OUTSIDE_MAP, "1e+300"),
    (odom(101.0, y=-3.6), OUTSIDE_MAP, "-3.6"),
    (odom(101.0, heading=1e308), BAD_HEADING, "1e+308"),
    (odom(99.0), STAMP_BACK, "99.0"),
    (odom(100.0), STAMP_BACK, "100.0"),  # a repeat is not news
    (odom(100.5, x=2.0), TOO_FAST, "2 m in 0.5 s"),
])
def test_absurd_odometry_is_refused_with_its_reason(gate: OdomGate, msg: wire.Odometry,
                                                    reason: str, named: str) -> None:
    with pytest.raises(wire.WireError) as err:
        gate.check(msg, BOUNDS)
    assert err.value.reason == reason and named in str(err.value)


def test_plausible_odometry_passes(gate: OdomGate) -> None:
    gate.check(odom(100.1, x=0.2), BOUNDS)  # 2 m/s
    gate.check(odom(103.0, x=5.9, y=2.4, heading=-40.0), None)  # no map known: no bounds
    gate.check(odom(103.5, x=5.9, y=3.4), BOUNDS)  # inside the 1 m margin


def test_a_refusal_keeps_the_last_good_reference(gate: OdomGate) -> None:
    with pytest.raises(wire.WireError):
        gate.check(odom(200.0, x=1e300), BOUNDS)
    # Judged against stamp 100 at x = 0, not against the refused message.
    gate.check(odom(100.2, x=0.8), BOUNDS)
    with pytest.raises(wire.WireError, match=STAMP_BACK):
        gate.check(odom(100.1, x=0.8), BOUNDS)


def test_a_real_relocalisation_is_accepted_once_the_robot_could_have_driven_there(
        gate: OdomGate) -> None:
    with pytest.raises(wire.WireError, match=TOO_FAST):
        gate.check(odom(100.5, x=4.0), BOUNDS)
    gate.check(odom(101.8, x=4.0), BOUNDS)  # 4 m <= 2 m/s * 1.8 s + 0.5 m


def test_reset_forgets_a_robot(gate: OdomGate) -> None:
    gate.reset("cop1")  # e.g. it came back after a restart, elsewhere, with an older clock
    gate.check(odom(50.0, x=4.0), BOUNDS)
