// Capture: the robot reports a detection; the operator confirms (capture) or rejects it.
// Non-modal: answering the robot's questions stays possible while it is open.
import { esc } from "./api.js";

const FRAME_WAIT_MS = 4000; // how long to wait for the cop's first frame before saying none
const FRAME_POLL_MS = 250;

export class CaptureDialog {
  /** onDecide(detection, confirm: bool) -> Promise. imageBlob() -> the cop camera's frame. */
  constructor(dialog, { onDecide, imageBlob = () => null } = {}) {
    this.dialog = dialog;
    this.onDecide = onDecide;
    this.imageBlob = imageBlob;
    this.imageUrl = null;
    this.current = null;
    this.decided = new Set();
    this.final = false;
    this.frameTimer = null;
    dialog.innerHTML = `
      <h2>The robot reports the robber</h2>
      <p class="what"></p>
      <p class="newer muted hidden"></p>
      <img alt="the cop's camera when the dialog opened" class="hidden">
      <p class="frame muted"></p>
      <p class="muted">Confirm only if you can see the robber there: a confirmed detection ends
        the search as a capture. <kbd>Esc</kbd>: decide later.</p>
      <div class="buttons">
        <button type="button" class="ok" data-decide="confirm">Confirm capture</button>
        <button type="button" class="bad" data-decide="reject">Reject</button>
        <button type="button" data-decide="later">Later</button>
      </div>`;
    dialog.addEventListener("click", (ev) => {
      const b = ev.target.closest("button[data-decide]");
      if (!b) return;
      if (b.dataset.decide === "later") this.defer();
      else this.decide(b.dataset.decide === "confirm");
    });
    // A non-modal dialog does not close on Escape by itself: Escape is "not now", the
    // detection stays pending and does not come back (a newer one does).
    document.addEventListener("keydown", (ev) => {
      if (ev.key === "Escape" && this.open) {
        ev.preventDefault();
        this.defer();
      }
    });
  }

  get open() {
    return this.dialog.open;
  }

  /** A captured or stopped session has nothing left to decide: close, and stay closed. */
  setFinal(final) {
    this.final = final;
    if (final) this.hide();
  }

  defer() {
    if (this.current) this.decided.add(this.current.seq);
    this.hide();
  }

  hide() {
    this.current = null;
    clearInterval(this.frameTimer);
    if (this.dialog.open) this.dialog.close();
  }

  /** The pending detections (oldest first). Opens on the newest not yet decided here; while
   * open it keeps showing that one (reports arrive several a second) and counts newer ones. */
  show(detections) {
    const pending = this.final ? [] : (detections || []).filter((d) => !this.decided.has(d.seq));
    if (this.current && pending.some((d) => d.seq === this.current.seq)) {
      const newer = pending.filter((d) => d.seq > this.current.seq).length;
      const el = this.dialog.querySelector(".newer");
      el.textContent = newer ? `${newer} newer report${newer > 1 ? "s" : ""} since this one.` : "";
      el.classList.toggle("hidden", !newer);
      return;
    }
    const d = pending[pending.length - 1];
    if (!d) {
      this.hide();
      return;
    }
    this.current = d;
    this.dialog.dataset.seq = String(d.seq);
    this.dialog.querySelector(".what").innerHTML =
      `Robot <strong>${esc(d.robot_id)}</strong> sees the robber at ` +
      `(${d.x_m.toFixed(2)} m, ${d.y_m.toFixed(2)} m), ` +
      `reported at ${esc(new Date(d.stamp_s * 1000).toLocaleTimeString())}.`;
    this.dialog.querySelector(".newer").classList.add("hidden");
    this.showFrame();
    for (const b of this.dialog.querySelectorAll("button")) b.disabled = false;
    if (!this.dialog.open) this.dialog.show();
  }

  /** The cop's frame as the dialog opens, kept while it stays open; waits for the first one. */
  showFrame() {
    const img = this.dialog.querySelector("img");
    const note = this.dialog.querySelector(".frame");
    clearInterval(this.frameTimer);
    const started = performance.now();
    const attempt = () => {
      const blob = this.imageBlob();
      if (blob) {
        // Our own URL of the frame: the camera grid revokes its URLs as new frames arrive.
        if (this.imageUrl) URL.revokeObjectURL(this.imageUrl);
        this.imageUrl = URL.createObjectURL(blob);
        img.src = this.imageUrl;
        img.classList.remove("hidden");
        note.textContent = "";
        return true;
      }
      const waited = performance.now() - started;
      note.textContent = waited < FRAME_WAIT_MS
        ? "Waiting for the cop's camera frame…"
        : "No frame from the cop's camera: check the camera tiles before confirming.";
      return waited >= FRAME_WAIT_MS;
    };
    img.classList.add("hidden");
    if (!attempt()) {
      this.frameTimer = setInterval(() => {
        if (attempt()) clearInterval(this.frameTimer);
      }, FRAME_POLL_MS);
    }
  }

  async decide(confirm) {
    const d = this.current;
    if (!d) return;
    for (const b of this.dialog.querySelectorAll("button")) b.disabled = true;
    try {
      await this.onDecide(d, confirm);
      this.decided.add(d.seq);
      this.hide();
    } catch {
      for (const b of this.dialog.querySelectorAll("button")) b.disabled = false;
    }
  }
}
