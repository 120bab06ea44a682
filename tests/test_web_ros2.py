"""A Nav2 robot behind zenoh-bridge-ros2dds (the fake CDR-only robot of tests/ros2_fake_robot.py)
and the ROS 2 adapter, driven through a session from the browser: the experimenter creates it in
the panel, the operator answers the robot's questions and confirms the capture there, with no
code on the robot's side."""

from __future__ import annotations

import math
import re
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import ros2_fake_robot as fake
from test_server_support import free_port, wait_for
from test_web_support import CHROMIUM, EXP, FLAGS, OP, LiveServer, sync_api

from maps.model import Map
from robot_agent.nodes import RobberNode
from robot_agent.ros2_adapter import Ros2Adapter
from robot_agent.zenoh_config import ZenohSettings
from server.settings import Settings

pytestmark = [pytest.mark.slow, pytest.mark.browser]
QUESTION = re.compile(r"inside the (.+)\?")


def _operate(page: Any, world: Map, robber: RobberNode) -> bool:
    """One look at the panel: confirm an open capture dialog, else answer the first question
    truthfully; True once the session shows as captured."""
    if page.locator("[data-status=status][data-value=captured]").count():
        return True
    if page.locator("dialog.capture[open]").count():
        confirm = page.locator("dialog.capture button[data-decide=confirm]")
        # The dialog disables its buttons while the decision is sent and closes after it.
        if confirm.is_visible() and confirm.is_enabled():
            try:
                confirm.click(timeout=2000)
            except sync_api.TimeoutError:
                pass  # closed meanwhile (a newer detection, or the capture went through)
        page.wait_for_timeout(200)
        return False
    items = page.locator("ol.questions li")
    if items.count():
        text = items.first.locator(".qtext").text_content() or ""
        m = QUESTION.search(text)
        p = robber.sim.pose
        yes = m is not None and m.group(1) == world.room_at(p.x_m, p.y_m)
        button = items.first.locator(f"button[data-answer={'yes' if yes else 'no'}]")
        if button.is_enabled():
            button.click()
    page.wait_for_timeout(200)
    return False


def test_ros2_robot_driven_from_the_browser_to_capture(tmp_path: Path, map_a: Map) -> None:
    zport, aport = free_port(), free_port()
    cfg = Settings(host="127.0.0.1", port=free_port(), data_dir=tmp_path,
                   db_path=tmp_path / "cnr.sqlite", operator_tokens=OP, experimenter_tokens=EXP,
                   zenoh_listen=f"tcp/127.0.0.1:{zport}", viser_enabled=False,
                   policy_rate_hz=4.0)
    server = LiveServer(cfg).start()
    server_ep = f"tcp/127.0.0.1:{zport}"
    sessions = [ZenohSettings(listen=(f"tcp/127.0.0.1:{aport}",), connect=(server_ep,)).open(),
                ZenohSettings.agent_default(f"tcp/127.0.0.1:{aport}").open(),
                ZenohSettings.agent_default(server_ep).open()]
    adapter_zs, robot_zs, sim_zs = sessions
    robber = RobberNode(sim_zs, "lab", "robber1", map_a, np.random.default_rng(1),
                        start_xy=(3.3, 2.2), speed_mps=0.02)
    robot = fake.FakeRos2Robot(robot_zs, "/cop1", map_a,
                               target=lambda: (robber.sim.pose.x_m, robber.sim.pose.y_m))
    adapter = Ros2Adapter(adapter_zs, "lab", "cop1", "/cop1")
    pw = sync_api.sync_playwright().start()
    browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
    api = server.client()
    try:
        with robber, robot, adapter:
            wait_for(lambda: any(r["id"] == "cop1" and r["alive"]
                                 for r in api.get("/health").json()["robots"]), 20.0, "cop1")
            page = browser.new_page(base_url=server.url)
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"/experimenter.html?token={EXP}")
            page.wait_for_selector("#map-select option[value=mapA]", state="attached")
            page.click("#create button[type=submit]")
            page.wait_for_selector("text=Created session")
            (sid,) = [s["id"] for s in api.get("/sessions").json()]
            # The form starts the session it creates (its "start" box is ticked by default).
            page.wait_for_selector(f'tr[data-session="{sid}"][data-status=running]')
            # The operator logs in as the demo prints (?token=) and picks the session.
            page.goto(f"/?token={OP}")
            page.locator(f'tr[data-session="{sid}"] a').click()
            page.wait_for_url(f"**/operator.html?session={sid}")
            page.wait_for_function("() => document.body.dataset.connection === 'connected'",
                                   timeout=10000)
            try:
                wait_for(lambda: _operate(page, map_a, robber), timeout_s=90.0,
                         what="a capture confirmed in the browser", poll_s=0.0)
            except AssertionError as err:  # say where the search was when time ran out
                kinds = Counter(e["kind"] for e in api.get(f"/sessions/{sid}/events").json())
                raise AssertionError(f"{err}; events {dict(kinds)}, robot at {robot.sim.pose}, "
                                     f"robber at {robber.sim.pose}, {robot.detections} "
                                     f"detection(s), adapter {adapter.describe()}") from None
            session = api.get(f"/sessions/{sid}").json()
            assert errors == []
        assert session["status"] == "captured"
        events = api.get(f"/sessions/{sid}/events").json()
        kinds = {e["kind"] for e in events}
        assert {"answer", "detection_confirmed", "capture"} <= kinds
        cap = next(e["payload"] for e in events if e["kind"] == "capture")
        p = robber.sim.pose
        assert math.hypot(cap["x_m"] - p.x_m, cap["y_m"] - p.y_m) < 0.5
        assert robot.goals and adapter.stats.rejected == {}
    finally:
        api.close()
        browser.close()
        pw.stop()
        for s in sessions:
            s.close()
        server.stop()
