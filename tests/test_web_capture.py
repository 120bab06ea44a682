"""The capture dialog in a real browser (tests/test_web_support.py): a detection reported over
Zenoh as the robot would, confirmed (a capture is stored) or deferred with Escape."""

from __future__ import annotations

import math
import time

import pytest
from test_web_support import COP_ID, SITE, Stack, Tab, open_panel

from robot_agent import wire

pytestmark = [pytest.mark.slow, pytest.mark.browser]


def test_capture_confirmed(stack: Stack, tab: Tab) -> None:
    sid = stack.new_session()
    page = open_panel(stack, tab, sid, defer_captures=False)
    x_m, y_m = 2.5, -1.5
    det = wire.Detection(robot_id=COP_ID, stamp_s=time.time(), target_x_m=x_m, target_y_m=y_m,
                         confidence=0.9)
    stack.zenoh.put(wire.detection_key(SITE, COP_ID), wire.encode(det))  # as the robot would
    page.wait_for_selector("dialog.capture[open]", timeout=10000)
    # The simulated cop may report the robber too: the dialog shows the newest pending one.
    seq = int(page.get_attribute("dialog.capture", "data-seq") or -1)
    shown = {d["seq"]: d for d in stack.api.get(f"/sessions/{sid}/detections").json()}[seq]
    assert f"({shown['x_m']:.2f} m, {shown['y_m']:.2f} m)" in (
        page.text_content("dialog.capture .what") or "")
    page.click("dialog.capture button[data-decide=confirm]")
    page.wait_for_selector("dialog.capture", state="hidden")
    page.wait_for_selector("[data-status=status][data-value=captured]", timeout=10000)
    confirmed = stack.events(sid, "detection_confirmed")
    assert [c.payload["detection_seq"] for c in confirmed] == [seq]
    cap = stack.events(sid, "capture")
    assert len(cap) == 1 and cap[0].payload["detection_seq"] == seq
    assert math.isclose(cap[0].payload["x_m"], shown["x_m"])
    tab.check_console()


def test_capture_deferred_with_escape(stack: Stack, tab: Tab) -> None:
    # Escape is "not now": the dialog closes, nothing is stored, the detection stays pending,
    # and the same detection does not come straight back (a new one does).
    sid = stack.new_session()
    page = open_panel(stack, tab, sid, defer_captures=False)

    def report(x_m: float) -> None:
        det = wire.Detection(robot_id=COP_ID, stamp_s=time.time(), target_x_m=x_m,
                             target_y_m=-1.5, confidence=0.9)
        stack.zenoh.put(wire.detection_key(SITE, COP_ID), wire.encode(det))

    report(2.5)
    page.wait_for_selector("dialog.capture[open]", timeout=10000)
    seq = int(page.get_attribute("dialog.capture", "data-seq") or -1)
    page.keyboard.press("Escape")
    page.wait_for_selector("dialog.capture", state="hidden")
    pending = stack.api.get(f"/sessions/{sid}/detections").json()
    assert seq in [d["seq"] for d in pending]
    # The same detections again (as a refresh brings them): the deferred one stays closed.
    # Only the deferred one: the simulated cop may have reported a newer one meanwhile.
    deferred = [d for d in pending if d["seq"] <= seq]
    assert page.evaluate("(ds) => { window.cnrPanel.capture.show(ds);"
                         " return document.querySelector('dialog.capture').open; }",
                         deferred) is False
    assert stack.events(sid, "detection_confirmed") == []
    assert stack.events(sid, "detection_rejected") == []
    report(3.0)
    page.wait_for_function(f"() => document.querySelector('dialog.capture').open"
                           f" && Number(document.querySelector('dialog.capture').dataset.seq)"
                           f" > {seq}", timeout=10000)
    tab.check_console()

