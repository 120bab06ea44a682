"""Helpers shared by the browser tests (no tests here): the real server (``server.app.create_app``,
uvicorn on a free loopback port, a tmp SQLite file, Zenoh on loopback) with simulated robots and
cameras on their own Zenoh session, Debian's headless Chromium driven by Playwright, and the
bodies of the ``stack`` and ``tab`` fixtures (tests/conftest.py). Importing this module skips the
importing test module when the server, Playwright or Chromium is missing."""

from __future__ import annotations

import io
import os
import shutil
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from test_server_support import OP_ID, free_port, wait_for

app_mod = pytest.importorskip("server.app", reason="server.app not available")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright not installed")
CHROMIUM = os.environ.get("CNR_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
if not Path(CHROMIUM).exists():
    # A missing browser fails the run (the browser tests are a third of what guards the
    # panel); skipping them is a choice the developer states.
    if os.environ.get("CNR_SKIP_BROWSER") == "1":
        pytest.skip("CNR_SKIP_BROWSER=1: browser tests skipped", allow_module_level=True)
    pytest.fail(f"Chromium not found at {CHROMIUM}: install Debian's chromium (apt-get install "
                "chromium), point CNR_CHROMIUM at one, or set CNR_SKIP_BROWSER=1 to skip the "
                "browser tests", pytrace=False)

import uvicorn  # noqa: E402
from PIL import Image  # noqa: E402

from maps import bundled_map_path  # noqa: E402
from maps.loader import load_map  # noqa: E402
from robot_agent.nodes import CameraNode, CopNode, RobberNode  # noqa: E402
from robot_agent.zenoh_config import ZenohSettings  # noqa: E402
from server.http_guard import uvicorn_config  # noqa: E402
from server.settings import Settings  # noqa: E402
from server.store import EventStore  # noqa: E402

OP, EXP = "op-token-1", "exp-token-1"
SITE, COP_ID = "lab", "cop1"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
         "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync"]


class LiveServer:
    """The real app under uvicorn on a thread; :meth:`restart` keeps port and database."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.url = f"http://127.0.0.1:{settings.port}"
        self.server: uvicorn.Server | None = None
        self.thread: threading.Thread | None = None

    def start(self) -> LiveServer:
        app = app_mod.create_app(self.settings)
        config = uvicorn_config(app, self.settings, log_level="warning",
                                timeout_graceful_shutdown=2)
        self.server = server = uvicorn.Server(config)
        self.thread = threading.Thread(target=server.run, name="cnr-test-uvicorn", daemon=True)
        self.thread.start()
        thread = self.thread
        wait_for(lambda: server.started or not thread.is_alive(), 30.0, "uvicorn to start")
        assert server.started, "uvicorn stopped during start-up (see the log above)"
        return self

    def stop(self) -> None:
        if self.server is not None and self.thread is not None:
            self.server.should_exit = True
            self.thread.join(timeout=20.0)
            assert not self.thread.is_alive(), "uvicorn did not stop within 20 s"
        self.server = self.thread = None

    def restart(self) -> None:
        self.stop()
        self.start()

    def client(self, token: str = EXP) -> httpx.Client:
        return httpx.Client(base_url=f"{self.url}/api", timeout=10.0,
                            headers={"Authorization": f"Bearer {token}"})


@dataclass
class Stack:
    server: LiveServer
    db_path: Path
    zenoh: Any
    browser: Any
    api: httpx.Client
    cop: CopNode
    sessions: list[str] = field(default_factory=list)

    def new_session(self, condition: str = "both") -> str:
        for old in self.sessions:  # one running session per robot: the earlier ones stop
            self.api.post(f"/sessions/{old}/stop")
        r = self.api.post("/sessions", json={"map": "mapA", "condition": condition,
                                             "operators": [OP_ID]})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        assert self.api.post(f"/sessions/{sid}/start").status_code == 200
        self.sessions.append(sid)
        return sid

    def events(self, sid: str, kind: str) -> list[Any]:
        with EventStore(self.db_path) as store:  # a separate connection: what is on disk
            return store.events(sid, kinds=[kind])


def live_stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """The ``stack`` fixture (tests/conftest.py): one live stack per browser test module."""
    tmp = tmp_path_factory.mktemp("cnr-web")
    zport = free_port()
    settings = Settings(host="127.0.0.1", port=free_port(), data_dir=tmp,
                        db_path=tmp / "cnr.sqlite", operator_tokens=OP,
                        experimenter_tokens=EXP, site=SITE, default_robot_id=COP_ID,
                        zenoh_listen=f"tcp/127.0.0.1:{zport}", viser_enabled=False,
                        # maps uploaded in a test solve at tiny settings (seconds, not minutes)
                        solve_args="--beliefs 6 --iterations 2 --upper-beliefs 10 "
                                   "--upper-iterations 20 --workers 1")
    server = LiveServer(settings).start()
    world = load_map(bundled_map_path("mapA"))
    zsession = ZenohSettings.agent_default(f"tcp/127.0.0.1:{zport}").open()
    rng = np.random.default_rng(11)
    cop = CopNode(zsession, SITE, COP_ID, world, rng).start()
    nodes = [cop, RobberNode(zsession, SITE, "robber1", world, rng).start(),
             CameraNode(zsession, SITE, world).start()]
    pw = sync_api.sync_playwright().start()
    # launch() gives Chromium a fresh temporary profile of its own (no --user-data-dir here).
    browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
    api = server.client()
    st = Stack(server, settings.database_path, zsession, browser, api, cop)
    try:
        wait_for(lambda: any(r["id"] == COP_ID and r["alive"]
                             for r in api.get("/health").json()["robots"]), 20.0, "the cop")
        yield st
    finally:
        api.close()
        browser.close()
        pw.stop()
        for n in nodes:
            n.stop()
        zsession.close()
        server.stop()


@dataclass
class Tab:
    page: Any
    errors: list[str]

    def check_console(self, allowed: tuple[str, ...] = ()) -> None:
        bad = [e for e in self.errors if not any(a in e for a in allowed)]
        assert not bad, f"console errors: {bad}"


def browser_tab(stack: Stack) -> Iterator[Tab]:
    """The ``tab`` fixture (tests/conftest.py): a fresh browser context per test."""
    ctx = stack.browser.new_context(viewport={"width": 1280, "height": 800},
                                    base_url=stack.server.url, accept_downloads=True)
    page = ctx.new_page()
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(f"uncaught: {e}"))
    try:
        yield Tab(page, errors)
    finally:
        ctx.close()
        for sid in stack.sessions:  # idle sessions would keep computing heatmaps for nothing
            stack.api.post(f"/sessions/{sid}/stop")
        stack.sessions.clear()


def open_panel(stack: Stack, tab: Tab, sid: str, defer_captures: bool = True) -> Any:
    """Log in with ``#token=`` (as the demo prints) and pick the session on the index page.

    The simulated cop reports the robber whenever it sees it, and the capture dialog covers a
    corner of the page: with ``defer_captures`` the panel answers it with Escape ("not now",
    the detection stays pending and nothing is stored) whenever it would hide a step of a test
    about something else.
    """
    page = tab.page
    if defer_captures:
        page.add_locator_handler(page.locator("dialog.capture[open]"),
                                 lambda: page.keyboard.press("Escape"))
    page.goto(f"/#token={OP}")
    page.locator(f'tr[data-session="{sid}"] a').click()
    page.wait_for_url(f"**/operator.html?session={sid}")
    page.wait_for_function("() => window.cnrPanel && window.cnrPanel.map.heatmap !== null"
                           " && document.body.dataset.connection === 'connected'", timeout=10000)
    return page


def screenshot(page: Any, name: str) -> None:
    """A 1440 x 900 screenshot into ``$CNR_SCREENSHOTS/<name>.png``, only when that is set
    (for looking at what a change does; the tests never depend on it)."""
    folder = os.environ.get("CNR_SCREENSHOTS")
    if not folder:
        return
    Path(folder).mkdir(parents=True, exist_ok=True)
    page.set_viewport_size({"width": 1440, "height": 900})
    page.screenshot(path=str(Path(folder) / f"{name}.png"))


def png(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), dtype=np.int16)

