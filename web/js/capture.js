// Capture: the robot reports a detection; the operator confirms (capture) or rejects it.
import { esc } from "./api.js";

export class CaptureDialog {
  /** onDecide(detection, confirm: bool) -> Promise. imageBlob() -> the cop camera's frame. */
  constructor(dialog, { onDecide, imageBlob = () => null } = {}) {
    this.dialog = dialog;
    this.onDecide = onDecide;
    this.imageBlob = imageBlob;
    this.imageUrl = null;
    this.current = null;
    this.decided = new Set();
    dialog.innerHTML = `
      <h2>The robot reports the robber</h2>
      <p class="what"></p>
      <img alt="the cop's camera" class="hidden">
      <p class="muted">Confirm only if you can see the robber there: a confirmed detection ends
        the search as a capture.</p>
      <div class="buttons">
        <button type="button" class="ok" data-decide="confirm">Confirm capture</button>
        <button type="button" class="bad" data-decide="reject">Reject</button>
      </div>`;
    dialog.addEventListener("click", (ev) => {
      const b = ev.target.closest("button[data-decide]");
      if (b) this.decide(b.dataset.decide === "confirm");
    });
    // Escape closes a modal dialog: treat it as "not now", the detection stays pending. On
    // "close", not "cancel": Chrome may close without a cancel event when Escape is pressed
    // again without a user activation in between, and the dialog would come straight back.
    // The event comes as a queued task: if show() re-opened the dialog for a newer detection
    // in between, this close is stale and must not defer the detection now shown.
    dialog.addEventListener("close", () => {
      if (this.dialog.open) return;
      if (this.current) this.decided.add(this.current.seq);
      this.current = null;
    });
  }

  get open() {
    return this.dialog.open;
  }

  /** The pending detections (oldest first); shows the newest not yet decided here. */
  show(detections) {
    const pending = (detections || []).filter((d) => !this.decided.has(d.seq));
    const d = pending[pending.length - 1];
    if (!d) {
      this.current = null;
      if (this.dialog.open) this.dialog.close();
      return;
    }
    this.current = d;
    this.dialog.dataset.seq = String(d.seq);
    this.dialog.querySelector(".what").innerHTML =
      `Robot <strong>${esc(d.robot_id)}</strong> sees the robber at ` +
      `(${d.x_m.toFixed(2)} m, ${d.y_m.toFixed(2)} m).`;
    const img = this.dialog.querySelector("img");
    const blob = this.imageBlob();
    // Our own URL of the frame: the camera grid revokes its URLs as new frames arrive.
    if (this.imageUrl) URL.revokeObjectURL(this.imageUrl);
    this.imageUrl = blob ? URL.createObjectURL(blob) : null;
    img.classList.toggle("hidden", !blob);
    if (this.imageUrl) img.src = this.imageUrl;
    for (const b of this.dialog.querySelectorAll("button")) b.disabled = false;
    if (!this.dialog.open) this.dialog.showModal();
  }

  async decide(confirm) {
    const d = this.current;
    if (!d) return;
    for (const b of this.dialog.querySelectorAll("button")) b.disabled = true;
    try {
      await this.onDecide(d, confirm);
      this.decided.add(d.seq);
      this.current = null;
      this.dialog.close();
    } catch {
      for (const b of this.dialog.querySelectorAll("button")) b.disabled = false;
    }
  }
}
