"""The capture dialog in a real browser (tests/test_web_support.py): a detection reported over
Zenoh as the robot would, confirmed (a capture is stored) or deferred with Escape."""

from __future__ import annotations

import math
import time

import pytest
from test_server_support import wait_for
from test_web_support import COP_ID, SITE, Stack, Tab, open_panel, screenshot, sync_api

from robot_agent import wire

expect = sync_api.expect
pytestmark = [pytest.mark.slow, pytest.mark.browser]


def _report(stack: Stack, x_m: float, y_m: float = -1.5) -> None:
    det = wire.Detection(robot_id=COP_ID, stamp_s=time.time(), target_x_m=x_m, target_y_m=y_m,
                         confidence=0.9)
    stack.zenoh.put(wire.detection_key(SITE, COP_ID), wire.encode(det))  # as the robot would


def test_capture_confirmed_stays_closed_after_reload(stack: Stack, tab: Tab) -> None:
    # Issue #16: after a confirmed capture the dialog reopened for an older pending detection
    # (and on every reload), and confirming that gave a 409.
    sid = stack.new_session()
    page = open_panel(stack, tab, sid, defer_captures=False)
    for n, x_m in enumerate((2.5, 2.6), start=1):  # a step logs one detection: one each
        _report(stack, x_m)
        wait_for(lambda n=n: len(stack.api.get(f"/sessions/{sid}/detections").json()) >= n,
                 10.0, f"{n} pending detection(s)")
    page.wait_for_selector("dialog.capture[open]", timeout=10000)
    seq = int(page.get_attribute("dialog.capture", "data-seq") or -1)
    pending = stack.api.get(f"/sessions/{sid}/detections").json()
    shown = {d["seq"]: d for d in pending}[seq]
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
    # Nothing is left to decide on a captured session: the server lists no detection ...
    assert stack.api.get(f"/sessions/{sid}/detections").json() == []
    # ... and the page opens no dialog, even when handed the older ones still undecided.
    others = [d for d in pending if d["seq"] != seq]
    assert others, "the test needs a second pending detection"
    assert page.evaluate("(ds) => { window.cnrPanel.capture.show(ds);"
                         " return document.querySelector('dialog.capture').open; }",
                         others) is False
    page.reload()
    page.wait_for_function("() => window.cnrPanel && window.cnrPanel.detectionsApplied > 0"
                           " && document.body.dataset.connection === 'connected'", timeout=10000)
    page.wait_for_selector("[data-status=status][data-value=captured]", timeout=10000)
    assert page.evaluate("() => document.querySelector('dialog.capture').open") is False
    # A camera frame requested as the capture landed answers 404 (a finished session serves
    # no live frames); Chromium logs that. Any other error, and any 409, still fails.
    tab.check_console(allowed=("status of 404",))


def test_open_dialog_keeps_its_detection_and_is_not_modal(stack: Stack, tab: Tab) -> None:
    # Detections arrive several a second: the open dialog must not swap its text under the
    # operator's eyes, and must not block answering the robot's questions.
    sid = stack.new_session()
    page = open_panel(stack, tab, sid, defer_captures=False)
    _report(stack, 2.5)
    page.wait_for_selector("dialog.capture[open]", timeout=10000)
    seq = page.get_attribute("dialog.capture", "data-seq")
    text = page.text_content("dialog.capture .what")
    _report(stack, 3.5, -1.0)
    page.wait_for_function("() => /newer report/.test("
                           "document.querySelector('dialog.capture .newer').textContent)",
                           timeout=10000)
    assert page.get_attribute("dialog.capture", "data-seq") == seq
    assert page.text_content("dialog.capture .what") == text
    assert page.evaluate("() => document.querySelector('dialog.capture').matches(':modal')") \
        is False
    # The cop's frame is shown, or the dialog says it waits for it / there is none.
    page.wait_for_function("() => { const d = document.querySelector('dialog.capture');"
                           " return !d.querySelector('img').classList.contains('hidden')"
                           " || /frame/.test(d.querySelector('.frame').textContent); }",
                           timeout=10000)
    page.wait_for_selector("ol.questions li", timeout=15000)
    qid = page.locator("ol.questions li").first.get_attribute("data-qid")
    page.locator(f'ol.questions li[data-qid="{qid}"] button[data-answer=no]').click()
    page.wait_for_selector(f'ol.questions li[data-qid="{qid}"]', state="detached",
                           timeout=10000)
    assert [e.payload["question_id"] for e in stack.events(sid, "answer")] == [qid]
    # The events card says what was answered (it said only "answered no").
    expect(page.locator("#events li[data-kind=answer]").first).to_contain_text(
        "answered no to: Is the robber", timeout=10000)
    assert page.evaluate("() => document.querySelector('dialog.capture').open") is True
    screenshot(page, "capture-dialog")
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

