// The operator's page: wires the REST client, the live feed and the panel's parts together.
import { api, ApiError, esc, requireToken, sessionPath, showError } from "./api.js";
import { CameraGrid } from "./cameras.js";
import { CaptureDialog } from "./capture.js";
import { Composer } from "./composer.js";
import { EventList } from "./events.js";
import { MapView } from "./mapview.js";
import { QuestionList } from "./questions.js";
import { StatusBar } from "./status.js";
import { LiveSocket } from "./ws.js";

const PULL = new Set(["pull_only", "both"]);
const PUSH = new Set(["push_only", "both"]);

const $ = (sel) => document.querySelector(sel);

const askedText = new Map(); // question id -> its text, so an answer says what it answered

function eventText(ev) {
  const p = ev.payload || {};
  switch (ev.kind) {
    case "question_asked": askedText.set(p.question_id, p.text); return `asked: ${p.text}`;
    case "answer": {
      const q = askedText.get(p.question_id);
      return q ? `answered ${p.answer} to: ${q}` : `answered ${p.answer}`;
    }
    case "statement": return `told: ${p.text}`;
    case "detection": return `detection at (${p.x_m.toFixed(2)}, ${p.y_m.toFixed(2)})`;
    case "detection_confirmed": return "detection confirmed";
    case "detection_rejected": return "detection rejected";
    case "capture": return "robber captured";
    case "robot_lost": return `robot ${p.robot_id} lost`;
    case "robot_returned": return `robot ${p.robot_id} back`;
    case "waypoint": return `heading for ${p.room ?? "a waypoint"}`;
    default: return ev.kind.replaceAll("_", " ");
  }
}

class OperatorPage {
  constructor(sessionId) {
    this.id = sessionId;
    this.status = new StatusBar($("#status"));
    this.map = new MapView($("#map"));
    this.cams = new CameraGrid($("#cams"), sessionId);
    this.events = new EventList($("#events"), $("#events-more"));
    this.seenEvents = new Set();
    window.cnrPanel = this; // the browser tests read counters from here
  }

  async init() {
    const [session, vocab, health] = await Promise.all([
      api(sessionPath(this.id)),
      api(sessionPath(this.id, "/vocabulary")),
      api("/health").catch(() => null),
    ]);
    this.session = session;
    $("#session-name").textContent = `${session.map} · ${session.id.slice(0, 8)}`;
    document.title = `cnr: ${session.map} (${session.condition})`;
    this.status.setSession(session);
    this.questions = new QuestionList($("#questions"), {
      onAnswer: (q, a) => this.answer(q, a),
      enabled: PULL.has(session.condition),
    });
    if (!PULL.has(session.condition)) {
      this.questions.setEnabled(false, `No robot questions in condition "${session.condition}".`);
    }
    this.composer = new Composer($("#composer"), vocab, {
      onSend: (v) => this.push(v),
      enabled: PUSH.has(session.condition),
      disabledReason: `No pushed statements in condition "${session.condition}".`,
    });
    this.capture = new CaptureDialog($("#capture"), {
      onDecide: (d, ok) => this.decide(d, ok),
      imageBlob: () => this.cams.copFrameBlob(),
    });
    // The capture dialog is not modal: the question shortcuts work while it is open.
    document.addEventListener("keydown", (ev) => {
      if (ev.key !== "Escape" && this.questions.handleKey(ev)) ev.preventDefault();
    });
    // The server advertises the authenticated proxy paths of its 3-D scenes (never raw ports).
    if (health && health.viser && health.viser.operator) {
      this.scenePath = health.viser.operator;
      this.enableScene();
    }
    this.map.setMap(await api(`/maps/${encodeURIComponent(session.map)}`));
    this.cams.start();
    this.socket = new LiveSocket(this.id, {
      onMessage: (m) => this.onMessage(m),
      onState: (s) => this.onSocketState(s),
      onOpen: () => this.resync(),
    }).start();
    $("#reconnect").addEventListener("click", () => this.socket.retryNow());
    document.addEventListener("visibilitychange", () => {
      if (!document.hidden) this.socket.retryNow();
    });
    // A slow REST refresh as well: it keeps elapsed time and presence right between messages.
    setInterval(() => this.refreshSession(), 5000);
    await this.resync();
  }

  enableScene() {
    const tab = document.querySelector("[data-tab=scene]");
    tab.classList.remove("hidden");
    for (const b of document.querySelectorAll("[data-tab]")) {
      b.addEventListener("click", () => {
        const which = b.dataset.tab;
        for (const t of document.querySelectorAll("[data-tab]")) t.setAttribute("aria-selected", String(t === b));
        for (const p of document.querySelectorAll("[data-pane]")) p.classList.toggle("hidden", p.dataset.pane !== which);
        const pane = document.querySelector("[data-pane=scene]");
        if (which === "scene" && !pane.querySelector("iframe")) {
          // Loaded only on demand: the 3-D client is heavy and the plan view is enough. A
          // one-time ticket, never the token, goes into the iframe's URL (it becomes a cookie).
          const scene = this.scenePath.includes("viser-exp") ? "experimenter" : "operator";
          api(`/scene-ticket?scene=${scene}`, { method: "POST" })
            .then((t) => {
              pane.innerHTML = `<iframe class="viser" title="3-D scene" src="${this.scenePath}?ticket=${encodeURIComponent(t.ticket)}"></iframe>`;
            })
            .catch((err) => showError(err));
        }
      });
    }
  }

  /** Fetch everything again (first load, and after every reconnect). */
  async resync() {
    try {
      const [session, belief, questions, detections] = await Promise.all([
        api(sessionPath(this.id)),
        api(sessionPath(this.id, "/belief")),
        api(sessionPath(this.id, "/questions")),
        api(sessionPath(this.id, "/detections")),
      ]);
      this.applySession(session);
      this.applyBelief(belief);
      this.questions.set(questions);
      this.applyDetections(detections);
      this.loadEvents().catch(() => {});
    } catch (err) {
      if (!(err instanceof ApiError && err.status === 0)) showError(err);
    }
  }

  async refreshSession() {
    const asked = performance.now();
    try {
      const s = await api(sessionPath(this.id));
      // Presence pushed on the WebSocket while this answer was on its way is newer than the
      // answer's: keep it (a robot lost meanwhile would otherwise show alive again).
      if (this.robotsPushedAt > asked) delete s.robots;
      this.applySession(s);
    } catch {
      // shown by the connection chip
    }
  }

  /** The event log since the last one seen, page by page (odometry and summaries skipped). */
  async loadEvents() {
    const limit = 1000;
    for (let page = 0; page < 50; page += 1) {
      const since = this.lastPolledSeq ?? 0;
      const events = await api(sessionPath(this.id, `/events?since=${since}&limit=${limit}`));
      for (const ev of events) {
        this.lastPolledSeq = Math.max(this.lastPolledSeq ?? 0, ev.seq);
        if (ev.kind !== "odometry" && ev.kind !== "belief_summary") this.addEvent(ev);
      }
      if (events.length < limit) break;
    }
  }

  /** Once stopped or captured the server refuses inputs: say so instead of offering them. */
  applyInputsOpen(status) {
    const final = status === "stopped" || status === "captured";
    this.capture.setFinal(final);
    if (!final) return;
    this.cams.finish(status);
    const why = `The session is ${status}.`;
    this.questions.setEnabled(false, why);
    this.composer.setEnabled(false, why);
  }

  applySession(s) {
    this.session = s;
    this.status.setSession(s);
    this.applyInputsOpen(s.status);
    if (s.robots) this.robots = s.robots;
    const cop = (s.robots || []).find((r) => r.role === "cop" && r.pose);
    if (cop) this.map.setCop(cop.pose);
  }

  applyBelief(b) {
    this.map.setBelief(b);
    this.belief = b;
    this.beliefCount = (this.beliefCount || 0) + 1;
    const probs = Object.entries(b.room_probs || {}).sort((x, y) => y[1] - x[1]);
    $("#probs").innerHTML = probs
      .map(([room, p]) =>
        `<span>${esc(room)}</span><span class="bar"><span style="width:${(100 * p).toFixed(1)}%"></span></span>` +
        `<span data-room="${esc(room)}">${(100 * p).toFixed(0)} %</span>`)
      .join("");
  }

  applyDetections(list) {
    this.detectionsApplied = (this.detectionsApplied || 0) + 1;
    this.map.setDetections(list);
    this.capture.show(list);
  }

  addEvent(ev) {
    if (this.seenEvents.has(ev.seq)) return;
    this.seenEvents.add(ev.seq);
    this.lastEventSeq = Math.max(this.lastEventSeq ?? 0, ev.seq);
    const li = document.createElement("li");
    const t = new Date(ev.stamp_s * 1000).toLocaleTimeString();
    li.innerHTML = `<span class="muted">${esc(t)}</span> ${esc(eventText(ev))}`;
    li.dataset.kind = ev.kind;
    this.events.add(li);
  }

  onMessage(m) {
    switch (m.type) {
      case "belief": this.applyBelief(m); break;
      case "questions": this.questions.set(m.questions); break;
      case "robots": {
        this.robotsPushedAt = performance.now();
        this.status.setRobots(m.robots);
        const cop = m.robots.find((r) => r.role === "cop" && r.pose);
        if (cop) this.map.setCop(cop.pose);
        break;
      }
      case "status":
        this.status.setStatus(m.status, m.reason);
        this.applyInputsOpen(m.status);
        if (m.started_s !== undefined) this.refreshSession();
        break;
      case "detection": this.applyDetections(m.detections); break;
      case "event": this.addEvent(m); break;
      default: break; // newer server, older page: ignore what we do not know
    }
  }

  onSocketState(state) {
    this.status.setConnection(state);
    if (state === "refused") showError(`live feed refused: ${this.socket?.lastClose?.reason || "no reason given"}`);
    $("#reconnect").classList.toggle("hidden", state !== "reconnecting");
    document.body.dataset.connection = state;
  }

  async answer(q, a) {
    try {
      return await api(sessionPath(this.id, `/questions/${encodeURIComponent(q.id)}/answer`), {
        method: "POST", body: { answer: a }, idempotent: true,
      });
    } catch (err) {
      showError(err);
      throw err;
    }
  }

  async push(v) {
    return api(sessionPath(this.id, "/statements"), { method: "POST", body: v, idempotent: true });
  }

  async decide(d, confirm) {
    try {
      const out = await api(sessionPath(this.id, `/detections/${d.seq}/${confirm ? "confirm" : "reject"}`), {
        method: "POST", idempotent: true,
      });
      await this.refreshSession();
      return out;
    } catch (err) {
      showError(err);
      throw err;
    }
  }
}

const sessionId = new URL(location.href).searchParams.get("session");
try {
  requireToken();
  if (!sessionId) {
    location.replace("index.html");
  } else {
    new OperatorPage(sessionId).init().catch((err) => {
      if (err instanceof ApiError && err.status === 401) location.replace("index.html?bad=1");
      else showError(err);
    });
  }
} catch {
  // requireToken redirected
}
