"""Links and session views in a real browser (tests/test_web_support.py): the links the demo
prints open their pages, and a finished session shows what was recorded, not live presence."""

from __future__ import annotations

import pytest
from test_server_support import wait_for
from test_web_support import EXP, OP, Stack, Tab, open_panel, screenshot, sync_api

from server.panel_links import panel_link
from server.solve_progress import SolveProgress, SolvingFallback, progress_line

expect = sync_api.expect  # imported through test_web_support: skipped without Playwright
pytestmark = [pytest.mark.slow, pytest.mark.browser]


def test_demo_links_open_their_pages(stack: Stack, tab: Tab) -> None:
    # Issue #16: the printed "experimenter:" link opened the operator's panel.
    sid = stack.new_session()
    page = tab.page
    page.goto(panel_link(stack.server.url, EXP, sid, "experimenter"))
    page.wait_for_url(f"**/experimenter.html?session={sid}", timeout=10000)
    page.wait_for_selector(f'tr.current[data-session="{sid}"]', timeout=10000)
    page.wait_for_selector("#plots-card:not(.hidden)", timeout=10000)
    assert sid[:8] in (page.text_content("#plots-id") or "")
    screenshot(page, "experimenter-link")
    page.goto(panel_link(stack.server.url, OP, sid))
    page.wait_for_url(f"**/operator.html?session={sid}", timeout=10000)
    page.wait_for_function("() => window.cnrPanel && window.cnrPanel.session", timeout=10000)
    tab.check_console()


def test_panel_link_names_a_known_page() -> None:
    with pytest.raises(ValueError, match="page"):
        panel_link("http://x", "t", "s", "admin")


def test_finished_session_shows_recorded_robots_not_live_ones(stack: Stack, tab: Tab) -> None:
    # Issue #16: a finished session's panel and API still showed the live cop and cameras,
    # and two sessions both showed cop1 in green while it served only one.
    sid = stack.new_session()
    wait_for(lambda: stack.events(sid, "odometry"), 10.0, "an odometry event")
    assert stack.api.post(f"/sessions/{sid}/stop").status_code == 200
    last = stack.events(sid, "odometry")[-1]
    other = stack.new_session()  # the live cop now serves this one
    wait_for(lambda: stack.events(other, "odometry"), 10.0, "the other session's odometry")
    (robot,) = stack.api.get(f"/sessions/{sid}").json()["robots"]
    assert robot["recorded"] is True and robot["alive"] is False
    assert robot["pose"] == [last.payload["x_m"], last.payload["y_m"],
                             last.payload["heading_rad"]]
    assert robot["last_seen_s"] == last.stamp_s and robot["lost_at_end"] is False
    (live,) = stack.api.get(f"/sessions/{other}").json()["robots"]
    assert live["alive"] is True and live["recorded"] is False
    assert stack.api.get(f"/sessions/{sid}/belief").json()["cop"] == robot["pose"]
    assert all(c["stamp_s"] is None for c in stack.api.get(f"/sessions/{sid}/cameras").json())
    r = stack.api.get(f"/sessions/{sid}/cameras/cop:cop1/frame.jpg")
    assert r.status_code == 404 and "none are recorded" in r.json()["detail"]

    page = open_panel(stack, tab, sid)
    page.wait_for_selector('[data-status=robots] [data-robot=cop1][data-recorded=true]',
                           timeout=10000)
    assert page.locator("[data-status=robots] .chip.ok").count() == 0
    page.wait_for_selector("#cams [data-cams=finished]", timeout=10000)
    assert page.locator("#cams figure.cam").count() == 0
    screenshot(page, "finished-session")
    tab.check_console()


def test_planner_and_solve_progress_are_shown(stack: Stack, tab: Tab) -> None:
    # Issue #16: nothing said which planner drives, or how far the background solve is.
    manager = stack.server.server.config.app.state.manager  # type: ignore[union-attr]
    world = manager.worlds["mapA"]
    before = manager.planner(world)
    progress = SolveProgress("mapA", ["upper", "study"])
    progress.feed_line(progress_line("upper", 300, 300))
    progress.feed_line(progress_line("study", 15, 30))
    manager.set_planner(world, SolvingFallback(world, progress))
    try:
        sid = stack.new_session()
        s = stack.api.get(f"/sessions/{sid}").json()
        assert s["planner"] == "fallback" and s["solve"]["state"] == "solving"
        assert s["solve"]["fraction"] == pytest.approx(0.75)
        page = open_panel(stack, tab, sid)
        chip = page.locator("[data-status=planner]")
        expect(chip).to_have_text("fallback · solving 75 %", timeout=10000)
        assert "1/2 tasks done" in (chip.get_attribute("title") or "")
        screenshot(page, "planner-solving")
        progress.finish(False, "cnr solve exited with code 1")
        expect(chip).to_have_text("fallback (solve failed)", timeout=10000)  # 5 s refresh
        page.goto(f"/experimenter.html?token={EXP}")
        expect(page.locator(f'tr[data-session="{sid}"] [data-planner]')).to_have_text(
            "fallback (solve failed)", timeout=10000)
    finally:
        manager.set_planner(world, before)
    tab.check_console()


@pytest.mark.parametrize("size", [(1440, 900), (1024, 768)])
def test_plan_view_labels_do_not_overlap(stack: Stack, tab: Tab, size: tuple[int, int]) -> None:
    # Issue #16: "fern" on "HALLWAY", the filing cabinet over "STUDY", "mars poster" on the
    # wall. The page reports the boxes it drew the labels in (CSS pixels).
    sid = stack.new_session()
    page = open_panel(stack, tab, sid)
    page.set_viewport_size({"width": size[0], "height": size[1]})
    page.wait_for_function("(w) => window.cnrPanel.map.labelBoxes"
                           " && window.cnrPanel.map.canvas.clientWidth < w", arg=size[0],
                           timeout=10000)
    page.wait_for_function("() => { const m = window.cnrPanel.map; const n = m.drawCount;"
                           " return new Promise((r) => requestAnimationFrame(() => r(true)))"
                           ".then(() => m.labelBoxes.length > 0); }", timeout=10000)
    got = page.evaluate("() => ({labels: window.cnrPanel.map.labelBoxes,"
                        " objects: window.cnrPanel.map.objectBoxesCss,"
                        " rooms: window.cnrPanel.map.map.rooms.length,"
                        " n_objects: window.cnrPanel.map.map.objects.length})")
    labels, objects = got["labels"], got["objects"]
    assert len(labels) == got["rooms"] + got["n_objects"]

    def overlap(a: list[float], b: list[float]) -> float:
        w = min(a[2], b[2]) - max(a[0], b[0])
        h = min(a[3], b[3]) - max(a[1], b[1])
        return w * h if w > 0 and h > 0 else 0.0

    pairs = [(a["text"], b["text"]) for i, a in enumerate(labels) for b in labels[i + 1:]
             if overlap(a["box"], b["box"]) > 0]
    assert pairs == [], f"overlapping labels: {pairs}"
    on_objects = [lab["text"] for lab in labels for o in objects
                  if overlap(lab["box"], o) > 1.0 and lab["kind"] == "room"]
    assert on_objects == [], f"room names under objects: {on_objects}"
    screenshot(page, f"labels-{size[0]}")
    tab.check_console()

