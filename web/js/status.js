// Session status bar: condition, status, elapsed time, robots (lost ones marked), connection.
import { esc, fmtDuration } from "./api.js";

const CONNECTION = {
  connecting: ["connecting…", "warn"],
  connected: ["live", "ok"],
  reconnecting: ["reconnecting…", "bad"],
  closed: ["offline", "bad"],
  refused: ["refused", "bad"],
};
const STATUS_CLASS = { running: "ok", paused: "warn", failed: "bad", created: "", stopped: "bad", captured: "ok" };

/** A finished session's robot, as recorded: when it was last seen, and whether it was lost. */
export function robotRecordedText(r) {
  const seen = r.last_seen_s == null ? "never seen"
    : `last seen ${new Date(r.last_seen_s * 1000).toLocaleTimeString()}`;
  return `as recorded: ${seen}${r.lost_at_end ? ", lost at the end" : ""}`;
}

/** Which planner drives, and how far the background solve is: [text, chip class, title]. */
export function plannerText(s) {
  if (!s.planner) return ["unknown", "", ""];
  if (s.planner === "hierarchical") return ["POMDP policy", "ok", "the solved hierarchical POMDP policy"];
  const solve = s.solve;
  if (!solve) return [`${s.planner}`, "warn", "the greedy fallback planner: no solved policy for this map"];
  if (solve.state === "failed") return [`${s.planner} (solve failed)`, "bad", solve.message || "the background solve failed"];
  const pct = `${Math.floor(100 * solve.fraction)} %`;
  return [`${s.planner} · solving ${pct}`, "warn",
    `the greedy fallback planner until the background solve ends: ${solve.tasks_done}/${solve.tasks} tasks done`];
}

/** A robot's chip: live (green), lost (red) or as recorded (a finished session's). */
export function robotChip(r, { withRole = true } = {}) {
  const attrs = `data-robot="${esc(r.id)}" data-alive="${r.alive}"`;
  const name = withRole ? `${esc(r.role)} ${esc(r.id)}` : esc(r.id);
  if (r.recorded) return `<span class="chip" ${attrs} data-recorded="true" ` +
    `title="${esc(robotRecordedText(r))}">${name} (recorded)</span>`;
  return `<span class="chip ${r.alive ? "ok" : "bad"}" ${attrs}>${name}${r.alive ? "" : " lost"}</span>`;
}

export class StatusBar {
  constructor(root) {
    this.root = root;
    this.el = {
      condition: root.querySelector("[data-status=condition]"),
      status: root.querySelector("[data-status=status]"),
      elapsed: root.querySelector("[data-status=elapsed]"),
      robots: root.querySelector("[data-status=robots]"),
      planner: root.querySelector("[data-status=planner]"),
      connection: root.querySelector("[data-status=connection]"),
    };
    this.started = null; // {elapsed_s, at_ms} from the last server answer
    this.stopped = false;
    this.timer = setInterval(() => this.tick(), 1000);
  }

  setSession(s) {
    this.el.condition.textContent = s.condition.replace("_", " ");
    this.setStatus(s.status, s.status_reason);
    this.started = s.elapsed_s == null ? null : { elapsed_s: s.elapsed_s, at_ms: performance.now() };
    if (s.robots) this.setRobots(s.robots);
    if (this.el.planner) {
      const [text, cls, title] = plannerText(s);
      this.el.planner.textContent = text;
      this.el.planner.className = `chip ${cls}`;
      this.el.planner.title = title;
      this.el.planner.dataset.value = s.planner ?? "";
    }
    this.tick();
  }

  setStatus(status, reason = null) {
    this.status = status;
    this.stopped = status === "stopped" || status === "captured";
    // Why it is paused or failed (stale odometry, lost robot, policy loop), from the server.
    this.el.status.textContent = reason ? `${status}: ${reason}` : status;
    this.el.status.title = reason || "";
    this.el.status.className = `chip ${STATUS_CLASS[status] ?? ""}`;
    this.el.status.dataset.value = status;
  }

  setRobots(robots) {
    this.el.robots.innerHTML = robots.map((r) => robotChip(r)).join(" ");
  }

  setConnection(state, extra = "") {
    const [text, cls] = CONNECTION[state] || [state, ""];
    this.el.connection.textContent = extra ? `${text} ${extra}` : text;
    this.el.connection.className = `chip ${cls}`;
    this.el.connection.dataset.state = state;
  }

  tick() {
    if (!this.started) {
      this.el.elapsed.textContent = "not started";
      return;
    }
    const live = this.status === "running" || this.status === "paused" || this.status === "failed";
    const extra = live ? (performance.now() - this.started.at_ms) / 1000 : 0;
    this.el.elapsed.textContent = fmtDuration(this.started.elapsed_s + extra);
  }
}
