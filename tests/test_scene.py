"""The viser scene, its heatmap helpers and the authenticating proxy, with real servers."""

from __future__ import annotations

import asyncio
import io
import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import msgspec
import numpy as np
import pytest
import uvicorn
import viser
import zstandard
from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from matplotlib import colormaps
from PIL import Image
from scipy.stats import multivariate_normal
from starlette.testclient import WebSocketDenialResponse
from websockets.asyncio.client import connect as ws_connect
from websockets.exceptions import InvalidStatus

from maps.model import Map
from policies.mixtures.gaussian import from_weights
from server import scene_key
from server.heatmap import BeliefThrottle, belief_heatmap, colorize, grid_centres, heatmap_png
from server.scene import SceneServer
from server.scene_proxy import SCENE_COOKIE, ViserProxy, mount_viser_proxy

GOOD = "ticket-1"  # the one ticket the test proxy redeems, for the cookie COOKIE
COOKIE = "scene-cookie-1"
SUBPROTOCOL = f"viser-v{viser.__version__}"


def wait_for(cond: Callable[[], bool], timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    tick = threading.Event()
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"condition not met within {timeout_s} s")
        tick.wait(0.01)


def decode_frame(raw: bytes) -> list[dict[str, Any]]:
    """viser's wire format: sizes (2 x uint64 LE), zstd msgpack, then raw buffers."""
    n_inner = int.from_bytes(raw[:8], "little")
    n_comp = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + n_comp],
                                                    max_output_size=n_inner)
    return list(msgspec.msgpack.decode(inner)["messages"])


def replay(recv: Callable[[], bytes]) -> list[dict[str, Any]]:
    """Messages a new client receives up to viser's end-of-replay marker."""
    out: list[dict[str, Any]] = []
    for _ in range(200):
        msgs = decode_frame(recv())
        out += msgs
        if any(m.get("type") == "ReplayDoneMessage" for m in msgs):
            return out
    raise AssertionError("no ReplayDoneMessage in 200 frames")


def node_names(msgs: list[dict[str, Any]]) -> set[str]:
    return {str(m["name"]) for m in msgs if isinstance(m.get("name"), str)}


def listening_addresses(port: int) -> set[str]:
    """Local addresses (hex, as the kernel writes them) of sockets listening on ``port``."""
    found: set[str] = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        p = Path(table)
        if not p.exists():
            continue
        for line in p.read_text().splitlines()[1:]:
            cols = line.split()
            addr, port_hex = cols[1].rsplit(":", 1)
            if cols[3] == "0A" and int(port_hex, 16) == port:  # 0A = LISTEN
                found.add(addr)
    return found


@pytest.fixture()
def scene(map_a: Map) -> Iterator[SceneServer]:
    with SceneServer(map_a) as s:
        yield s


# ---- heatmap helpers ---------------------------------------------------------------------

GM = from_weights([0.3, 0.7], [[-2.0, 0.5], [1.5, -1.0]],
                  [[[0.4, 0.1], [0.1, 0.2]], [[0.3, -0.05], [-0.05, 0.5]]])


def test_heatmap_matches_density_at_cell_centres() -> None:
    dens, covered = belief_heatmap(GM, (-5.0, -2.5, 5.0, 2.5), cell_m=0.25)
    assert dens.shape == (20, 40)
    assert covered == pytest.approx((-5.0, -2.5, 5.0, 2.5))
    xs, ys, _ = grid_centres(covered, 0.25)
    ref = [multivariate_normal(mean=GM.means[k], cov=GM.covs[k]) for k in range(2)]
    w = GM.weights / GM.weights.sum()
    for j, i in [(0, 0), (11, 12), (6, 26), (19, 39), (10, 20)]:
        expect = sum(w[k] * ref[k].pdf([xs[i], ys[j]]) for k in range(2))
        # Both sides evaluate the same closed form in float64: only round-off differs.
        assert dens[j, i] == pytest.approx(expect, rel=1e-9, abs=1e-300)
    # Row j is y_j (y up): the heavier mixand at y = -1 lies in the lower half of the rows.
    j_peak, i_peak = np.unravel_index(np.argmax(dens), dens.shape)
    assert ys[j_peak] < 0.0 < xs[i_peak]


def test_heatmap_integrates_to_one_and_marginalises() -> None:
    # 4-D state (x, y, vx, vy): the heatmap shows the (x, y) marginal of the normalised mixture.
    gm4 = from_weights([2.0, 6.0], [[0.0, 0.0, 1.0, 1.0], [1.0, 0.5, -1.0, 0.0]],
                       [np.diag([0.2, 0.3, 5.0, 5.0]), np.diag([0.1, 0.1, 1.0, 1.0])])
    dens, covered = belief_heatmap(gm4, (-6.0, -6.0, 7.0, 6.0), cell_m=0.05)
    # The midpoint rule is spectrally accurate for smooth, fast-decaying integrands and the
    # tails beyond the bounds (> 10 sigma) are ~1e-20: 1e-6 leaves room only for round-off.
    assert dens.sum() * 0.05**2 == pytest.approx(1.0, abs=1e-6)
    assert covered == pytest.approx((-6.0, -6.0, 7.0, 6.0))


def test_heatmap_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="cell_m"):
        belief_heatmap(GM, (0.0, 0.0, 1.0, 1.0), cell_m=0.0)
    with pytest.raises(ValueError, match="bounds"):
        belief_heatmap(GM, (1.0, 0.0, 0.0, 1.0), cell_m=0.1)
    with pytest.raises(ValueError, match=r"gm\.dim"):
        belief_heatmap(from_weights([1.0], [[0.0]], [[[1.0]]]), (0.0, 0.0, 1.0, 1.0), 0.1)


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 12), st.integers(1, 12)),
              elements=st.floats(0.0, 1e6, allow_nan=False)))
def test_colorize_shape_dtype_and_ends(values: np.ndarray) -> None:
    rgb = colorize(values)
    assert rgb.shape == (*values.shape, 3)
    assert rgb.dtype == np.uint8
    lut = colormaps["viridis"]
    low = np.array(lut(0.0, bytes=True)[:3])
    assert np.array_equal(rgb[values == 0.0], np.broadcast_to(low, rgb[values == 0.0].shape))
    if values.max() > 0.0:
        high = np.array(lut(1.0, bytes=True)[:3])
        assert np.array_equal(rgb[np.unravel_index(np.argmax(values), values.shape)], high)


def test_colorize_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match=">= 0"):
        colorize(np.array([[0.0, -1.0]]))
    with pytest.raises(ValueError, match="finite"):
        colorize(np.array([[np.nan]]))
    with pytest.raises(ValueError, match="2-D"):
        colorize(np.ones(3))
    with pytest.raises(ValueError, match="cmap"):
        colorize(np.ones((2, 2)), cmap="no-such-map")


def test_heatmap_png_is_north_up() -> None:
    dens, _ = belief_heatmap(GM, (-5.0, -2.5, 5.0, 2.5), cell_m=0.25)
    img = Image.open(io.BytesIO(heatmap_png(dens)))
    assert img.size == (40, 20)
    pixels = np.asarray(img.convert("RGB"))
    assert np.array_equal(pixels, np.flipud(colorize(dens)))


# ---- the viser scene ---------------------------------------------------------------------


def test_scene_listens_on_loopback_only(scene: SceneServer) -> None:
    assert scene.port > 0
    addrs = listening_addresses(scene.port)
    # 0100007F is 127.0.0.1 in the kernel's little-endian hex; 0.0.0.0 / :: would be all zeros.
    assert addrs == {"0100007F"}, addrs
    page = httpx.get(f"http://127.0.0.1:{scene.port}/", headers=scene_key.upstream_headers(),
                     timeout=10.0)  # without the key: 403 (next tests)
    assert page.status_code == 200 and "<title>Viser</title>" in page.text


def test_belief_updates_at_10hz_are_rate_limited(map_a: Map) -> None:
    probs = dict.fromkeys(map_a.room_names(), 1.0 / len(map_a.rooms))
    statuses: list[str] = []
    with SceneServer(map_a, max_belief_hz=5.0) as s:
        tick = threading.Event()
        start = time.monotonic()
        for n in range(20):  # 10 Hz for 2 s, each belief different
            gm = from_weights([1.0], [[-4.0 + 0.4 * n, 0.0]], [np.eye(2) * 0.2])
            dens, bounds = belief_heatmap(gm, map_a.bounds, 0.1)
            statuses.append(s.update_belief(dens, bounds, probs))
            tick.wait(max(0.0, start + 0.1 * (n + 1) - time.monotonic()))  # pacing only
        wait_for(lambda: not s.belief_pending)
        elapsed = time.monotonic() - start
        sends = s.image_sends
    assert statuses[0] == "sent" and "deferred" in statuses
    # At most one per 0.2 s plus the first; at least 60 % of that when the content changes
    # every tick (timer wake-ups run late on a loaded 2-core machine, never early).
    assert sends <= math.floor(elapsed * 5.0) + 1
    assert sends >= 0.6 * elapsed * 5.0


def test_unchanged_belief_is_not_resent(scene: SceneServer, map_a: Map) -> None:
    dens, bounds = belief_heatmap(GM, map_a.bounds, 0.1)
    results = [scene.update_belief(dens.copy(), bounds, {"study": 0.25}) for _ in range(20)]
    assert results == ["sent"] + ["unchanged"] * 19
    assert (scene.image_sends, scene.belief_skips) == (1, 19)
    assert scene.update_belief(dens, bounds, {"study": 0.5}) in ("sent", "deferred")


def test_throttle_defers_and_close_cancels() -> None:
    sent: list[int] = []
    now = [100.0]
    thr = BeliefThrottle(60.0, sent.append, clock=lambda: now[0])
    assert thr.offer(1, b"a") == "sent"
    assert thr.offer(2, b"b") == "deferred" and thr.pending
    assert thr.offer(3, b"a") == "unchanged" and not thr.pending  # back to what is shown
    assert thr.offer(4, b"c") == "deferred"
    thr.close()  # cancels the 60 s timer: nothing more is ever sent
    assert sent == [1]
    with pytest.raises(RuntimeError, match="closed"):
        thr.offer(5, b"d")


def test_scene_rejects_bad_updates(scene: SceneServer) -> None:
    dens = np.ones((4, 4))
    with pytest.raises(ValueError, match="unknown room 'attic'"):
        scene.update_belief(dens, (-5.0, -2.5, 5.0, 2.5), {"attic": 0.1})
    with pytest.raises(ValueError, match=r"room_probs\['study'\]"):
        scene.update_belief(dens, (-5.0, -2.5, 5.0, 2.5), {"study": 1.5})
    with pytest.raises(ValueError, match="pose_xyh"):
        scene.update_cop((0.0, float("nan"), 0.0))
    with pytest.raises(ValueError, match="path_xy"):
        scene.update_cop((0.0, 0.0, 0.0), path_xy=[1.0, 2.0, 3.0])


# ---- the proxy ---------------------------------------------------------------------------


def proxied_app(scene: SceneServer) -> FastAPI:
    app = FastAPI()
    mount_viser_proxy(app, ViserProxy(lambda: scene.port, lambda c: c == COOKIE,
                                      lambda t: COOKIE if t == GOOD else None,
                                      upstream_headers=scene_key.upstream_headers()))
    return app


def test_proxy_refuses_missing_and_wrong_tokens(scene: SceneServer) -> None:
    with TestClient(proxied_app(scene)) as client:
        assert client.get("/viser/").status_code == 401
        assert client.get("/viser/?ticket=nope").status_code == 403
        client.cookies.set(SCENE_COOKIE, "nope")
        assert client.get("/viser/").status_code == 403
        with pytest.raises(WebSocketDenialResponse) as denied:
            with client.websocket_connect("/viser", subprotocols=[SUBPROTOCOL]):
                pass
        assert denied.value.status_code == 403
        client.cookies.clear()
        with pytest.raises(WebSocketDenialResponse) as denied:
            with client.websocket_connect("/viser", subprotocols=[SUBPROTOCOL]):
                pass
        assert denied.value.status_code == 401
        assert client.post(f"/viser/?ticket={GOOD}").status_code == 405


def test_raw_port_refuses_requests_without_the_scene_key(scene: SceneServer) -> None:
    raw = f"127.0.0.1:{scene.port}"
    assert httpx.get(f"http://{raw}/", timeout=10.0).status_code == 403
    assert httpx.get(f"http://{raw}/", headers={scene_key.HEADER: "guess"},
                     timeout=10.0).status_code == 403
    page = httpx.get(f"http://{raw}/", headers=scene_key.upstream_headers(), timeout=10.0)
    assert page.status_code == 200 and "<title>Viser</title>" in page.text

    async def handshake() -> int:
        with pytest.raises(InvalidStatus) as refused:
            async with ws_connect(f"ws://{raw}", subprotocols=[SUBPROTOCOL]):  # type: ignore[list-item]
                pass
        return int(refused.value.response.status_code)

    assert asyncio.run(handshake()) == 403  # the scene (truth included) is not sent


def test_proxy_fails_closed_when_the_checker_raises(scene: SceneServer) -> None:
    def broken(_: str) -> bool:
        raise RuntimeError("token store down")

    app = FastAPI()
    mount_viser_proxy(app, ViserProxy(lambda: scene.port, broken, broken))
    with TestClient(app) as client:
        assert client.get(f"/viser/?ticket={GOOD}").status_code == 403


def test_proxy_serves_viser_and_relays_the_websocket(scene: SceneServer, map_a: Map) -> None:
    dens, bounds = belief_heatmap(GM, map_a.bounds, 0.1)
    scene.update_belief(dens, bounds, {"study": 0.4})
    scene.update_cop((0.0, -1.5, 0.3), [[0.0, -1.5], [1.0, -1.0], [2.0, 0.0]],
                     [[0.0, -1.5], [2.0, -2.3], [2.0, -0.7]])
    with TestClient(proxied_app(scene)) as client:
        page = client.get(f"/viser/?ticket={GOOD}")
        assert page.status_code == 200
        assert "<title>Viser</title>" in page.text
        cookie = page.headers["set-cookie"]
        assert f"{SCENE_COOKIE}={COOKIE}" in cookie and "HttpOnly" in cookie
        assert "SameSite=Strict" in cookie and "Path=/viser" in cookie
        assert client.get("/viser/").status_code == 200  # the cookie alone now suffices
        with pytest.raises(WebSocketDenialResponse) as denied:  # cross-site page: refused
            with client.websocket_connect("/viser", subprotocols=[SUBPROTOCOL],
                                          headers={"origin": "http://evil.example"}):
                pass
        assert denied.value.status_code == 403
        # The page connects to the prefix without its slash, carrying the cookie.
        with client.websocket_connect("/viser", subprotocols=[SUBPROTOCOL]) as ws:
            assert ws.accepted_subprotocol == SUBPROTOCOL
            names = node_names(replay(ws.receive_bytes))
    assert {"/map/walls", "/map/doors", "/map/object_fronts", "/belief/heatmap",
            "/cop/body", "/cop/path", "/cop/viewcone"} <= names
    assert {f"/map/objects/{i}" for i in range(len(map_a.objects))} <= names
    assert {f"/map/cameras/{i}" for i in range(len(map_a.cameras))} <= names
    assert {f"/map/rooms/{i}/label" for i in range(len(map_a.rooms))} <= names


@pytest.mark.parametrize("show_truth", [False, True])
def test_truth_only_on_the_experimenters_scene(map_a: Map, show_truth: bool) -> None:
    with SceneServer(map_a, show_truth=show_truth) as s:
        for n in range(10):
            s.update_truth((-3.0 + 0.3 * n, -1.5))
        s.update_truth(None)
        with TestClient(proxied_app(s)) as client:
            client.cookies.set(SCENE_COOKIE, COOKIE)
            with client.websocket_connect("/viser/", subprotocols=[SUBPROTOCOL]) as ws:
                names = node_names(replay(ws.receive_bytes))
    truth = {n for n in names if n.startswith("/truth")}
    if show_truth:
        assert s.truth_draws == 11 and {"/truth/robber", "/truth/track"} <= truth
    else:
        assert s.truth_draws == 0 and truth == set()


# ---- through a real uvicorn server -------------------------------------------------------


@pytest.fixture()
def served(scene: SceneServer) -> Iterator[int]:
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    config = uvicorn.Config(proxied_app(scene), log_level="warning", lifespan="off")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    wait_for(lambda: server.started)
    try:
        yield sock.getsockname()[1]
    finally:
        server.should_exit = True
        thread.join(timeout=10.0)
        sock.close()


def test_uvicorn_proxy_end_to_end(served: int) -> None:
    base = f"127.0.0.1:{served}"
    assert httpx.get(f"http://{base}/viser/", timeout=10.0).status_code == 401

    async def go() -> set[str]:
        with pytest.raises(InvalidStatus) as refused:
            async with ws_connect(f"ws://{base}/viser", subprotocols=[SUBPROTOCOL]):  # type: ignore[list-item]
                pass
        assert refused.value.response.status_code == 401
        async with ws_connect(f"ws://{base}/viser", subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
                              additional_headers={"cookie": f"{SCENE_COOKIE}={COOKIE}"},
                              max_size=None) as ws:
            assert ws.subprotocol == SUBPROTOCOL
            msgs: list[dict[str, Any]] = []
            while not any(m.get("type") == "ReplayDoneMessage" for m in msgs):
                msgs += decode_frame(bytes(await asyncio.wait_for(ws.recv(), 10.0)))
            return node_names(msgs)

    assert "/map/walls" in asyncio.run(go())


# ---- optional: a real browser ------------------------------------------------------------

CHROMIUM = Path("/usr/bin/chromium")


@pytest.mark.slow
@pytest.mark.skipif(not CHROMIUM.exists(), reason="chromium not installed")
def test_browser_renders_the_proxied_scene(served: int, scene: SceneServer, map_a: Map) -> None:
    from playwright.sync_api import sync_playwright

    dens, bounds = belief_heatmap(GM, map_a.bounds, 0.1)
    scene.update_belief(dens, bounds, {"study": 0.4})
    # Playwright launches with a fresh temporary profile of its own (it refuses --user-data-dir).
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
             "--disable-quic", "--no-first-run", "--disable-background-networking",
             "--disable-component-update", "--disable-sync",
             "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=flags)
        page = browser.new_page(viewport={"width": 800, "height": 600})
        page.goto(f"http://127.0.0.1:{served}/viser/?ticket={GOOD}")
        # Scene labels are drawn in the canvas; the scene tree panel is DOM text, and it
        # lists /belief only once the replay over the proxied WebSocket has arrived.
        page.get_by_text("/belief").first.wait_for(timeout=30_000)
        page.wait_for_timeout(1500)  # let the renderer draw a few frames
        shot = page.locator("canvas").first.screenshot()
        browser.close()
    pixels = np.asarray(Image.open(io.BytesIO(shot)).convert("RGB")).reshape(-1, 3)
    assert len(np.unique(pixels, axis=0)) > 50  # walls, heatmap and labels, not a blank canvas
    # The heatmap's peak in viridis yellow; 60 levels forgive shading and texture filtering.
    peak = np.array(colormaps["viridis"](1.0, bytes=True)[:3], dtype=int)
    assert int((np.abs(pixels.astype(int) - peak).max(axis=1) <= 60).sum()) >= 20
