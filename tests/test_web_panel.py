"""The operator and experimenter pages in a real browser (tests/test_web_support.py: the real
server, simulated robots and cameras, headless Chromium): login and load time, answering and
pushing, valid-only statements, layouts, the experimenter's create/export/plots, reconnecting
after a server restart, a lost robot and two operators at once."""

from __future__ import annotations

import time
import zipfile

import numpy as np
import pytest
from test_server_support import wait_for
from test_web_support import COP_ID, EXP, OP, Stack, Tab, open_panel, png

pytestmark = [pytest.mark.slow, pytest.mark.browser]

# Chromium's own lines while the server is down on purpose (the restart test only).
RESTART_NOISE = ("WebSocket connection", "ERR_CONNECTION_REFUSED", "Failed to load resource")


def test_login_pick_session_and_load_time(stack: Stack, tab: Tab) -> None:
    sid = stack.new_session()
    page = tab.page
    page.goto("/")
    page.fill("#token", "wrong-token")
    page.click("#login button[type=submit]")
    page.wait_for_selector("text=That token is not valid.")
    tab.errors.clear()  # the refused whoami's 401 was the point of that step
    page.fill("#token", OP)
    page.click("#login button[type=submit]")
    page.wait_for_selector(f'tr[data-session="{sid}"]')
    assert page.text_content("#who") == "operator"
    t0 = time.monotonic()
    open_panel(stack, tab, sid)
    ready_s = time.monotonic() - t0
    nav = page.evaluate("() => performance.getEntriesByType('navigation')[0].toJSON()")
    # The budget: the panel loads in under 2 s on loopback (page load event, and the
    # whole panel ready: first heatmap drawn and the live feed connected).
    assert nav["loadEventEnd"] < 2000, nav
    assert ready_s < 2.0, f"panel ready after {ready_s:.2f} s"
    assert page.text_content("[data-status=condition]") == "both"
    assert page.get_attribute("[data-status=status]", "data-value") == "running"
    tab.check_console()



def test_answer_and_statement_are_stored_and_fused(stack: Stack, tab: Tab) -> None:
    sid = stack.new_session()
    page = open_panel(stack, tab, sid)
    page.wait_for_selector("ol.questions li", timeout=15000)
    first = page.locator("ol.questions li").first
    qid = first.get_attribute("data-qid")
    page.keyboard.press("1")  # select the first question, then answer it from the keyboard
    assert page.evaluate("() => document.activeElement.dataset.qid") == qid
    page.keyboard.press("y")
    page.wait_for_selector(f'ol.questions li[data-qid="{qid}"]', state="detached")
    answers = stack.events(sid, "answer")
    assert [(a.payload["question_id"], a.payload["answer"]) for a in answers] == [(qid, "yes")]
    wait_for(lambda: stack.api.get(f"/sessions/{sid}/belief").json()["seq"] > answers[0].seq,
             10.0, "a belief computed after the answer")

    probs = stack.api.get(f"/sessions/{sid}/belief").json()["room_probs"]
    room = min(probs, key=probs.get)  # the least likely room: the statement must lift it
    page.select_option("select[name=relation]", "inside")
    page.select_option("select[name=reference]", room)
    page.click("#composer button[type=submit]")
    page.wait_for_selector("text=Sent:")
    sent = page.text_content(".sent") or ""
    st = stack.events(sid, "statement")
    assert len(st) == 1 and st[0].payload["reference"] == room and st[0].payload["positive"]
    assert sent == f"Sent: {st[0].payload['text']}"

    def lifted() -> bool:
        b = stack.api.get(f"/sessions/{sid}/belief").json()
        p = b["room_probs"][room]
        return b["seq"] > st[0].seq and p > 2 * probs[room] and p > probs[room] + 0.1

    # A positive "inside" statement multiplies the room's odds about six-fold (measured with
    # the pure core: 0.06 -> 0.28 on mapA); the motion model moves a room's mass by < 0.02 per
    # step, so doubling and +0.1 within these few steps can only come from the statement.
    wait_for(lifted, 10.0, f"the statement to lift P({room}) from {probs[room]:.3f}")
    page.wait_for_function(f"() => parseFloat(document.querySelector('[data-room=\"{room}\"]')"
                           f".textContent) >= {100 * probs[room] + 10}", timeout=5000)
    tab.check_console()


def test_composer_offers_only_valid_statements(stack: Stack, tab: Tab) -> None:
    sid = stack.new_session()
    page = open_panel(stack, tab, sid)
    vocab = stack.api.get(f"/sessions/{sid}/vocabulary").json()
    for relation in vocab["relations"]:
        page.select_option("select[name=relation]", relation)
        offered = page.eval_on_selector_all("select[name=reference] option",
                                            "os => os.map(o => o.value)")
        want = vocab["rooms"] if relation == "inside" else vocab["objects"] + vocab["cop"]
        assert offered == want, relation
    tab.check_console()


@pytest.mark.parametrize("size", [(1024, 768), (1280, 800)])
def test_layout_has_no_horizontal_overflow(stack: Stack, tab: Tab, size: tuple[int, int]) -> None:
    sid = stack.new_session()
    page = open_panel(stack, tab, sid)
    page.set_viewport_size({"width": size[0], "height": size[1]})
    for url in ("/index.html", "/experimenter.html", f"/operator.html?session={sid}"):
        page.goto(url)
        page.wait_for_load_state("load")
        page.wait_for_timeout(300)  # let the canvases take their width from the layout
        over = page.evaluate("() => document.documentElement.scrollWidth"
                             " - document.documentElement.clientWidth")
        assert over <= 0, f"{url} at {size}: {over} px of horizontal overflow"
    page.wait_for_selector("ol.questions li", timeout=15000)
    boxes = {k: page.locator(k).bounding_box() for k in ("#map", "#questions", "#composer")}
    assert all(boxes.values()), boxes
    m, q = boxes["#map"], boxes["#questions"]
    assert m["x"] + m["width"] <= q["x"], "the map and the questions overlap"
    assert m["width"] >= 0.45 * size[0], "the map is too small to read"
    # The answer buttons are in view without scrolling: the operator's main task.
    yes = page.locator("ol.questions li button[data-answer=yes]").first.bounding_box()
    assert yes and yes["y"] + yes["height"] <= size[1] and yes["x"] + yes["width"] <= size[0]
    tab.check_console()


def test_experimenter_creates_exports_and_plots(stack: Stack, tab: Tab) -> None:
    page = tab.page
    page.goto(f"/experimenter.html?token={EXP}")
    page.wait_for_selector("#map-select option[value=mapA]", state="attached")
    before = {s["id"] for s in stack.api.get("/sessions").json()}
    page.select_option("#condition-select", "push_only")
    page.click("#create button[type=submit]")
    page.wait_for_selector("text=Created session")
    new = [s for s in stack.api.get("/sessions").json() if s["id"] not in before]
    assert len(new) == 1 and new[0]["condition"] == "push_only"
    sid = new[0]["id"]
    stack.sessions.append(sid)
    row = page.locator(f'tr[data-session="{sid}"]')
    wait_for(lambda: len(stack.events(sid, "belief_summary")) >= 2, 10.0, "two policy steps")
    row.locator("button[data-act=stop]").click()
    page.wait_for_selector(f'tr[data-session="{sid}"][data-status=stopped]')
    with page.expect_download() as dl:
        row.locator("button[data-act=export-jsonl]").click()
    with zipfile.ZipFile(dl.value.path()) as zf:
        names = zf.namelist()
        assert names and all(n.startswith(f"{sid}/") for n in names), names
    row.locator("button[data-act=plots]").click()
    page.wait_for_selector("#plots-card:not(.hidden)")
    for cid in ("#plot-rooms", "#plot-mean", "#plot-paths"):
        pix = png(page.locator(cid).screenshot())
        assert len(np.unique(pix.reshape(-1, 3), axis=0)) > 20, f"{cid} looks empty"
    tab.check_console()


def test_panel_reconnects_after_server_restart(stack: Stack, tab: Tab) -> None:
    sid = stack.new_session()
    page = open_panel(stack, tab, sid)
    tab.check_console()
    beliefs = page.evaluate("() => window.cnrPanel.beliefCount")
    stack.server.stop()
    page.wait_for_selector("[data-status=connection][data-state=reconnecting]", timeout=10000)
    stack.server.start()
    page.wait_for_selector("[data-status=connection][data-state=connected]", timeout=20000)
    # Back by itself, with fresh data: the resync after the reconnect fetched the belief again.
    page.wait_for_function(f"() => window.cnrPanel.beliefCount > {beliefs}", timeout=10000)
    assert page.get_attribute("[data-status=status]", "data-value") in ("running", "paused")
    tab.check_console(allowed=RESTART_NOISE)


def test_lost_robot_is_shown(stack: Stack, tab: Tab) -> None:
    # After the restart test too: the cop's Zenoh session must have found the new server.
    wait_for(lambda: any(r["id"] == COP_ID and r["alive"]
                         for r in stack.api.get("/health").json()["robots"]), 20.0, "the cop")
    sid = stack.new_session()
    page = open_panel(stack, tab, sid)
    page.wait_for_selector(f'[data-robot="{COP_ID}"][data-alive=true]')
    stack.cop.stop()  # its liveliness token goes: the server hears of it within milliseconds
    try:
        page.wait_for_selector(f'[data-robot="{COP_ID}"][data-alive=false]', timeout=10000)
        assert "lost" in (page.text_content(f'[data-robot="{COP_ID}"]') or "")
        page.wait_for_selector("[data-status=status][data-value=paused]", timeout=10000)
        # And why, as the server says it (lost, and its odometry stale soon after).
        reason = page.get_attribute("[data-status=status]", "title") or ""
        assert COP_ID in reason and "lost" in reason, reason
    finally:
        stack.cop.start()
    page.wait_for_selector(f'[data-robot="{COP_ID}"][data-alive=true]', timeout=10000)
    tab.check_console()


def test_two_operators_see_each_others_answers(stack: Stack, tab: Tab) -> None:
    # Several operators at once: a second browser context on the same session. An answer
    # given in one panel leaves the question list of both, and both stay error-free.
    sid = stack.new_session()
    page = open_panel(stack, tab, sid)
    ctx2 = stack.browser.new_context(viewport={"width": 1024, "height": 768},
                                     base_url=stack.server.url)
    try:
        other = Tab(ctx2.new_page(), [])
        other.page.on("console", lambda m: other.errors.append(m.text) if m.type == "error"
                      else None)
        page2 = open_panel(stack, other, sid)
        page.wait_for_selector("ol.questions li", timeout=15000)
        qid = page.locator("ol.questions li").first.get_attribute("data-qid")
        page2.wait_for_selector(f'ol.questions li[data-qid="{qid}"]', timeout=15000)
        page.locator(f'ol.questions li[data-qid="{qid}"] button', has_text="No").click()
        page2.wait_for_selector(f'ol.questions li[data-qid="{qid}"]', state="detached",
                                timeout=10000)
        answers = stack.events(sid, "answer")
        assert [(a.payload["question_id"], a.payload["answer"]) for a in answers] == [(qid, "no")]
        tab.check_console()
        other.check_console()
    finally:
        ctx2.close()
