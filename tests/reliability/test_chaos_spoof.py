"""The chaos bench's spoofing figure: under the deployment's ACL no peer other than the cop
gets a message accepted in its name; the same attack on an open router gets through (so the
0 is a measurement, not a broken probe)."""

from __future__ import annotations

from cnr.bench.chaos_spoof import ATTACKERS, spoof_figures


def test_no_spoof_is_accepted_under_the_acl_and_all_are_without() -> None:
    f = spoof_figures(count=3)
    assert set(f["attackers"]) == {a or "anonymous" for a in ATTACKERS}
    assert f["spoof_accepted"] == 0 and f["spoof_read"] == 0, f["attackers"]
    assert f["spoof_accepted_without_acl"] > 0
    # The deployment's own traffic got through meanwhile: the ACL does not just block all.
    assert all(a["legit_delivered"] == {"odom": 3, "waypoint": 3}
               for a in f["attackers"].values())
