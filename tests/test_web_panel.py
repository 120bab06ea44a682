"""The operator panel in a real browser: Playwright drives Debian's headless Chromium against the
real server (``server.app.create_app``, uvicorn on a free loopback port, a tmp SQLite file,
Zenoh on loopback) with simulated robots and cameras on their own Zenoh session."""

from __future__ import annotations

import base64
import io
import math
import shutil
import socket
import threading
import time
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from matplotlib import colormaps
from scipy.spatial import cKDTree

pytestmark = [pytest.mark.slow, pytest.mark.browser]

app_mod = pytest.importorskip("server.app", reason="server.app not available")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright not installed")
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
if not Path(CHROMIUM).exists():
    pytest.skip("Debian's chromium is not installed (apt-get install chromium)",
                allow_module_level=True)

import uvicorn  # noqa: E402
from PIL import Image  # noqa: E402

from maps import bundled_map_path  # noqa: E402
from maps.loader import load_map  # noqa: E402
from robot_agent import wire  # noqa: E402
from robot_agent.nodes import CameraNode, CopNode, RobberNode  # noqa: E402
from robot_agent.zenoh_config import ZenohSettings  # noqa: E402
from server.settings import Settings  # noqa: E402
from server.store import EventStore  # noqa: E402

OP, EXP = "op-token-1", "exp-token-1"
SITE, COP_ID = "lab", "cop1"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
         "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync"]
# Chromium's own lines while the server is down on purpose (the restart test only).
RESTART_NOISE = ("WebSocket connection", "ERR_CONNECTION_REFUSED", "Failed to load resource")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(cond: Callable[[], Any], timeout_s: float, what: str, every_s: float = 0.05) -> Any:
    """Poll ``cond`` until it returns something truthy; fail naming ``what``."""
    end = time.monotonic() + timeout_s
    while True:
        got = cond()
        if got:
            return got
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        threading.Event().wait(every_s)  # a pause between polls, not a hope-for-the-best sleep


class LiveServer:
    """The real app under uvicorn on a thread; :meth:`restart` keeps port and database."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.url = f"http://127.0.0.1:{settings.port}"
        self.server: uvicorn.Server | None = None
        self.thread: threading.Thread | None = None

    def start(self) -> LiveServer:
        app = app_mod.create_app(self.settings)
        config = uvicorn.Config(app, host="127.0.0.1", port=self.settings.port,
                                log_level="warning", timeout_graceful_shutdown=2)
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
        r = self.api.post("/sessions", json={"map": "mapA", "condition": condition})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        assert self.api.post(f"/sessions/{sid}/start").status_code == 200
        self.sessions.append(sid)
        return sid

    def events(self, sid: str, kind: str) -> list[Any]:
        with EventStore(self.db_path) as store:  # a separate connection: what is on disk
            return store.events(sid, kinds=[kind])


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    tmp = tmp_path_factory.mktemp("cnr-web")
    zport = free_port()
    settings = Settings(host="127.0.0.1", port=free_port(), data_dir=tmp,
                        db_path=tmp / "cnr.sqlite", operator_tokens=OP,
                        experimenter_tokens=EXP, site=SITE, default_robot_id=COP_ID,
                        zenoh_listen=f"tcp/127.0.0.1:{zport}", viser_enabled=False)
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


@pytest.fixture
def tab(stack: Stack) -> Iterator[Tab]:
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
    """Log in with ``?token=`` (as the demo prints) and pick the session on the index page.

    The simulated cop reports the robber whenever it sees it, and the capture dialog is modal:
    with ``defer_captures`` the panel answers it with Escape ("not now", the detection stays
    pending and nothing is stored) whenever it would block a step of a test about something else.
    """
    page = tab.page
    if defer_captures:
        page.add_locator_handler(page.locator("dialog.capture[open]"),
                                 lambda: page.keyboard.press("Escape"))
    page.goto(f"/?token={OP}")
    page.locator(f'tr[data-session="{sid}"] a').click()
    page.wait_for_url(f"**/operator.html?session={sid}")
    page.wait_for_function("() => window.cnrPanel && window.cnrPanel.map.heatmap !== null"
                           " && document.body.dataset.connection === 'connected'", timeout=10000)
    return page


def palette_distance(rgb: np.ndarray, palette: np.ndarray) -> np.ndarray:
    """Per pixel, the RGB distance to the nearest colour of ``palette`` (k, 3)."""
    dist, _ = cKDTree(palette.astype(float)).query(rgb.reshape(-1, 3).astype(float))
    return np.asarray(dist).reshape(rgb.shape[:2])


def png(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), dtype=np.int16)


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


def test_heatmap_and_camera_pixels(stack: Stack, tab: Tab) -> None:
    sid = stack.new_session()
    page = open_panel(stack, tab, sid)
    shot = png(page.locator("#map").screenshot())
    heat = stack.api.get(f"/sessions/{sid}/belief").json()["heatmap"]["png_base64"]
    palette = np.unique(png(base64.b64decode(heat)).reshape(-1, 3), axis=0)
    # Most of the map shows the server's heatmap colours; with no heatmap drawn it is white.
    # 30 (RGB distance) absorbs the browser's smoothing and the translucent overlays.
    near = (palette_distance(shot, palette) < 30.0).mean()
    assert near > 0.4, f"only {near:.3f} of the map shows heatmap colours"
    assert len(np.unique(shot.reshape(-1, 3), axis=0)) > 200, "the map looks flat"
    n_cams = len(load_map(bundled_map_path("mapA")).cameras) + 1  # + the cop's camera
    page.wait_for_function(f"() => document.querySelectorAll('.cam img:not(.hidden)').length"
                           f" >= {n_cams}", timeout=10000)
    for img in page.locator(".cam img:not(.hidden)").all():
        pix = png(img.screenshot())
        # A rendered frame has walls, floor and labels: far from one flat colour.
        assert pix.std() > 10.0, f"camera {img.get_attribute('alt')} looks blank"
    tab.check_console()


VIRIDIS = colormaps["viridis"](np.arange(256), bytes=True)[:, :3].astype(np.int16)
# The plan view's translucent overlays that may lie over the heatmap (web/js/mapview.js): the
# security cameras' fields of view and the cop's viewcone, as (RGB, alpha).
TINTS = (((31, 95, 191), 0.12), ((255, 159, 28), 0.35))


def heat_index(rgb: np.ndarray, tol: float) -> np.ndarray:
    """Per pixel, the viridis index (0 cold .. 255 hot) of the nearest heatmap colour, plain or
    under one of the plan view's translucent overlays; -1 where no such colour is within
    ``tol`` (walls, labels, objects, the cop: not heatmap)."""
    palettes = [VIRIDIS] + [np.round((1 - a) * VIRIDIS + a * np.array(c)) for c, a in TINTS]
    dist, idx = cKDTree(np.vstack(palettes).astype(float)).query(
        rgb.reshape(-1, 3).astype(float))
    out = np.where(np.asarray(dist) <= tol, np.asarray(idx) % 256, -1)
    return out.reshape(rgb.shape[:2])


def test_heatmap_is_drawn_where_the_belief_peaks(stack: Stack, tab: Tab) -> None:
    # The robber put in the library (south-east) by the human; the session is then stopped so
    # that the belief holds still (the cop's "no detection" steps would move the peak). The
    # east-west mirror image of the library is the west of the study and the dining room.
    world = load_map(bundled_map_path("mapA"))
    room = "library"
    sid = stack.new_session("push_only")
    for _ in range(3):
        r = stack.api.post(f"/sessions/{sid}/statements",
                           json={"positive": True, "relation": "inside", "reference": room})
        assert r.status_code == 200, r.text
    # Three "inside" statements take the library from 0.15 to ~0.88 (pure core, human error
    # 0.15); 0.8 leaves room for the cop's viewcone steps in between.
    wait_for(lambda: stack.api.get(f"/sessions/{sid}/belief").json()["room_probs"][room] > 0.8,
             15.0, f"the statements to put the robber in the {room}")
    assert stack.api.post(f"/sessions/{sid}/stop").status_code == 200
    page = open_panel(stack, tab, sid)
    got = page.evaluate("""() => {
      const mv = window.cnrPanel.map;
      mv.draw();  // the panel's own drawing, now: the pixels belong to this very heatmap
      return {canvas: mv.canvas.toDataURL("image/png"), heat: mv.heatmap.img.src,
              bounds: mv.heatmap.bounds, x: [mv.X(0), mv.X(1)], y: [mv.Y(0), mv.Y(1)]};
    }""")
    canvas = png(base64.b64decode(got["canvas"].split(",", 1)[1]))
    heat = png(base64.b64decode(got["heat"].split(",", 1)[1]))
    # The plan view's own map -> canvas pixel transform (linear in x and in y).
    (x_0, x_1), (y_0, y_1) = got["x"], got["y"]

    def to_px(x_m: float, y_m: float) -> tuple[float, float]:
        return (x_0 + (x_1 - x_0) * x_m, y_0 + (y_1 - y_0) * y_m)

    # The heatmap the panel drew, cell by cell: a lossless PNG of exact viridis colours.
    cells = heat_index(heat, 0.0)
    assert (cells >= 0).all(), "the heatmap PNG has colours that are not viridis"
    hx0, hy0, hx1, hy1 = got["bounds"]
    ny, nx = cells.shape
    cw, ch = (hx1 - hx0) / nx, (hy1 - hy0) / ny

    def cell_xy(j: int, i: int) -> tuple[float, float]:  # row 0 is north (server.heatmap)
        return (hx0 + (i + 0.5) * cw, hy1 - (j + 0.5) * ch)

    peaks = [cell_xy(int(j), int(i))
             for j, i in zip(*np.nonzero(cells == cells.max()), strict=True)]
    assert {world.room_at(*xy) for xy in peaks} == {room}, peaks
    # The east-west mirror image (about the heatmap's centre line, x = 0 on map A) is clearly
    # another place: another room, and cold there.
    for x, y in peaks:
        mx = hx0 + hx1 - x
        assert world.room_at(mx, y) not in (room, None), (x, y)
        mj, mi = int((hy1 - y) / ch), int((mx - hx0) / cw)
        assert cells[mj, mi] < 128, (x, y, int(cells[mj, mi]))

    # The canvas: each pixel's heat, where it shows the heatmap (walls, labels, objects and
    # markers drawn over it do not). 15 (RGB distance): the browser's bilinear blend of
    # neighbouring cells lies within a few units of the palette, every other drawn colour is
    # further than 15 from it (measured: the same hottest pixels for 3 to 30).
    heat_px = heat_index(canvas, 15.0)
    k = int(heat_px.max())
    # The peak's neighbourhood (here 4 cells at >= 97.7 % of the peak density, ~130 px) is
    # larger than any marker drawn over it: its top colours are visible.
    assert k >= 250, f"the hottest heatmap colour on the canvas is only {k}"
    rows, cols = np.nonzero(heat_px == k)
    hot = [cell_xy(int(j), int(i)) for j, i in zip(*np.nonzero(cells >= k), strict=True)]
    hot_px = np.array([to_px(*xy) for xy in hot])
    # Bilinear smoothing: a pixel is a blend of its 4 nearest cell centres, so it shows the
    # top colour k only within one cell diagonal of a cell of colour >= k; +1 px for the
    # pixel grid.
    reach_px = math.hypot(cw, ch) * abs(x_1 - x_0) + 1.0
    bx0, by0, bx1, by1 = world.room(room).bounds
    (left, top), (right, bottom) = to_px(bx0, by1), to_px(bx1, by0)
    for r_, c_ in zip(rows, cols, strict=True):
        centre = np.array([c_ + 0.5, r_ + 0.5])
        dist = np.linalg.norm(hot_px - centre, axis=1)
        n = int(np.argmin(dist))
        assert dist[n] <= reach_px, (
            f"the hottest canvas pixel ({c_}, {r_}) is {dist[n]:.1f} px from the nearest "
            f"heatmap cell as hot, ({hot[n][0]:.2f}, {hot[n][1]:.2f}) m drawn at "
            f"({hot_px[n][0]:.1f}, {hot_px[n][1]:.1f}) px (allowed {reach_px:.1f} px)")
        assert left <= centre[0] <= right and top <= centre[1] <= bottom, (
            f"the hottest canvas pixel ({c_}, {r_}) is outside the {room}'s drawn area "
            f"x {left:.0f}..{right:.0f}, y {top:.0f}..{bottom:.0f}")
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
