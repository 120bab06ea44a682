// Camera grid: the cop's camera and every security camera, refreshed about twice a second.
// Frames need the bearer header, so they are fetched as blobs and shown via object URLs.
// A tile is a button: click, Enter or Space enlarges it to the grid's width (frames keep
// coming), again or Esc restores it.
import { api, esc, getToken, sessionPath } from "./api.js";

/** [name, where]: the room only when the name does not say it already ("study camera"). */
export function captionParts(cam) {
  if (cam.id.startsWith("cop:")) return [cam.name, "on the robot"];
  const room = cam.room || "";
  return [cam.name, room && !cam.name.includes(room) ? room : ""];
}

export class CameraGrid {
  constructor(root, sessionId, { frameIntervalMs = 500, listIntervalMs = 2000 } = {}) {
    this.root = root;
    this.sessionId = sessionId;
    this.frameIntervalMs = frameIntervalMs;
    this.listIntervalMs = listIntervalMs;
    this.tiles = new Map(); // id -> {cam, fig, img, age, url, busy, shownStamp}
    this.timers = [];
    this.frameCount = 0;
    this.enlargedId = null;
    root.addEventListener("click", (ev) => {
      const fig = ev.target.closest("button.cam-view")?.closest("figure.cam");
      if (fig) this.enlarge(fig.dataset.camId === this.enlargedId ? null : fig.dataset.camId);
    });
  }

  start() {
    // Registered after the capture dialog's: an open dialog takes Esc first (and marks it
    // handled), the next Esc restores the tile.
    document.addEventListener("keydown", (ev) => {
      if (ev.key !== "Escape" || ev.defaultPrevented || this.enlargedId === null) return;
      ev.preventDefault();
      this.enlarge(null);
    });
    this.refreshList();
    this.timers.push(setInterval(() => this.refreshList(), this.listIntervalMs));
    this.timers.push(setInterval(() => this.refreshFrames(), this.frameIntervalMs));
    return this;
  }

  stop() {
    this.timers.forEach(clearInterval);
    this.timers = [];
  }

  /** A finished session: no live frames belong to it (none are recorded), so show none. */
  finish(status) {
    if (this.finished) return;
    this.finished = true;
    this.stop();
    for (const t of this.tiles.values()) if (t.url) URL.revokeObjectURL(t.url);
    this.tiles.clear();
    this.enlargedId = null;
    this.root.innerHTML = `<p class="muted" data-cams="finished">The session is ${esc(status)}: ` +
      "camera frames are live only and none are recorded.</p>";
  }

  async refreshList() {
    let cams;
    try {
      cams = await api(sessionPath(this.sessionId, "/cameras"));
    } catch {
      return; // the status bar already shows a lost server
    }
    this.setCameras(cams);
  }

  setCameras(cams) {
    if (this.finished) return; // a list asked for before the session ended
    for (const cam of cams) {
      let t = this.tiles.get(cam.id);
      if (!t) {
        const fig = document.createElement("figure");
        fig.className = "cam";
        fig.dataset.camId = cam.id;
        const [name, where] = captionParts(cam);
        fig.innerHTML =
          `<button type="button" class="cam-view" aria-pressed="false"` +
          ` aria-label="Enlarge ${esc(name)}" title="Enlarge (Esc restores)">` +
          `<span class="noframe">waiting for a frame</span>` +
          `<img class="hidden" alt="${esc(name)}"></button>` +
          `<figcaption><span>${esc(name)} <span class="muted">${esc(where)}</span></span>` +
          `<span class="age"></span></figcaption>`;
        this.root.append(fig);
        t = { fig, img: fig.querySelector("img"), placeholder: fig.querySelector(".noframe"),
              age: fig.querySelector(".age"), url: null, busy: false, shownStamp: null };
        this.tiles.set(cam.id, t);
      }
      t.cam = cam;
    }
    this.refreshAges();
  }

  /** Enlarge one tile to the grid's full width (null: none), in place. */
  enlarge(id) {
    this.enlargedId = this.tiles.has(id) ? id : null;
    for (const [tid, t] of this.tiles) {
      const on = tid === this.enlargedId;
      t.fig.classList.toggle("enlarged", on);
      const b = t.fig.querySelector("button.cam-view");
      b.setAttribute("aria-pressed", String(on));
      b.title = on ? "Restore (Esc)" : "Enlarge (Esc restores)";
    }
    this.tiles.get(this.enlargedId)?.fig.scrollIntoView({ block: "nearest" });
  }

  refreshAges() {
    const now = Date.now() / 1000;
    for (const t of this.tiles.values()) {
      const stamp = t.shownStamp;
      if (stamp == null) {
        t.age.textContent = t.cam.stamp_s == null ? "no frame" : "loading";
        continue;
      }
      const age = Math.max(0, now - stamp);
      t.age.textContent = age < 2 ? "live" : `${age.toFixed(0)} s old`;
      t.fig.classList.toggle("stale", age >= 5);
    }
  }

  refreshFrames() {
    if (document.hidden || this.finished) return;
    for (const [id, t] of this.tiles) {
      // Only cameras that have sent a frame: asking others would only get 404s.
      if (t.cam.stamp_s == null || t.busy) continue;
      this.fetchFrame(id, t);
    }
    this.refreshAges();
  }

  async fetchFrame(id, t) {
    t.busy = true;
    try {
      const path = sessionPath(this.sessionId, `/cameras/${encodeURIComponent(id)}/frame.jpg`);
      // The timestamp defeats any cache between us and the server.
      const resp = await fetch(`/api${path}?t=${Date.now()}`, {
        headers: { Authorization: `Bearer ${getToken()}` },
        cache: "no-store",
      });
      if (!resp.ok || this.finished) return;
      const stamp = Number.parseFloat(resp.headers.get("X-Stamp-S") || "");
      const blob = await resp.blob();
      const url = URL.createObjectURL(blob);
      const old = t.url;
      t.url = url;
      t.blob = blob;
      t.img.src = url;
      await t.img.decode().catch(() => {});
      t.img.classList.remove("hidden");
      t.placeholder.classList.add("hidden");
      t.shownStamp = Number.isFinite(stamp) ? stamp : t.cam.stamp_s;
      if (old) URL.revokeObjectURL(old);
      this.frameCount += 1;
      this.refreshAges();
    } catch {
      // Server away for a moment: keep the last frame, the next tick retries.
    } finally {
      t.busy = false;
    }
  }

  /** The latest frame of the cop's camera as a Blob (for the capture dialog), or null. */
  copFrameBlob() {
    for (const [id, t] of this.tiles) if (id.startsWith("cop:") && t.blob) return t.blob;
    return null;
  }
}
