// The experimenter's page: create and start sessions, see them all, export logs, plots.
import { api, ApiError, esc, fmtDuration, requireToken, sessionPath, showError } from "./api.js";
import { MapsCard } from "./maps.js";
import { MapView } from "./mapview.js";
import { lineChart, PALETTE } from "./plots.js";
import { plannerText, robotChip } from "./status.js";

const $ = (sel) => document.querySelector(sel);
const FINISHED = new Set(["stopped", "captured"]);
const HUMAN = new Set(["answer", "statement"]);

async function download(id, format) {
  const resp = await api(sessionPath(id, `/export?format=${format}`), { raw: true });
  const blob = await resp.blob();
  const name = /filename="([^"]+)"/.exec(resp.headers.get("Content-Disposition") || "")?.[1]
    || `cnr-session-${id}-${format}.zip`;
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  a.download = name;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 10000);
}

async function allEvents(id) {
  const out = [];
  let since = 0;
  for (let page = 0; page < 200; page += 1) {
    const batch = await api(sessionPath(id, `/events?since=${since}&limit=5000`));
    out.push(...batch);
    if (batch.length < 5000) break;
    since = batch[batch.length - 1].seq;
  }
  return out;
}

class ExperimenterPage {
  constructor() {
    this.paths = null;
    const id = new URL(location.href).searchParams.get("session");
    this.current = id && /^[A-Za-z0-9_-]{1,64}$/.test(id) ? id : null;
    window.cnrExperimenter = this;
  }

  async init() {
    const who = await api("/whoami");
    if (who.role !== "experimenter") {
      $("main").innerHTML = `<section class="card"><p>This page is for experimenters; you are logged
        in as ${esc(who.role)}. <a href="index.html">Back to the sessions</a>.</p></section>`;
      return;
    }
    // Operators act only on sessions granted to them: offer every configured one, ticked.
    const ops = await api("/operators");
    $("#operator-grants").innerHTML = ops.map((o) => `<label><input type="checkbox" name="operator" value="${esc(o.id)}" checked> ${esc(o.id)}</label>`).join(" ");
    // The map list: new maps (uploaded here) become choices for new sessions at once.
    this.maps = new MapsCard($("#maps-card"), {
      onMaps: (names) => {
        const sel = $("#map-select");
        const was = sel.value;
        sel.innerHTML = names.map((n) => `<option value="${esc(n)}">${esc(n)}</option>`).join("");
        if (names.includes(was)) sel.value = was;
      },
    });
    // Not awaited: drawing the maps takes a second or more, and the form must work at once.
    const refreshMaps = () => this.maps.refresh().catch((err) => showError(err));
    refreshMaps();
    setInterval(refreshMaps, 3000);
    $("#create").addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.create(new FormData(ev.target));
    });
    $("#sessions").addEventListener("click", (ev) => {
      const b = ev.target.closest("button[data-act]");
      if (b) this.act(b.closest("tr").dataset.session, b.dataset.act, b);
    });
    await this.refresh();
    setInterval(() => this.refresh(), 3000);
    // A link naming a session (the demo prints one): that session's row marked, its plots shown.
    if (this.current) await this.plots(this.current, { scroll: false });
  }

  async create(form) {
    try {
      const s = await api("/sessions", {
        method: "POST", body: { map: form.get("map"), condition: form.get("condition"), operators: form.getAll("operator") },
      });
      if (form.get("start")) await api(sessionPath(s.id, "/start"), { method: "POST" });
      $("#create-msg").textContent = `Created session ${s.id} (${s.map}, ${s.condition}).`;
      await this.refresh();
    } catch (err) {
      showError(err);
    }
  }

  async act(id, what, button) {
    button.disabled = true;
    try {
      if (what === "start" || what === "stop") await api(sessionPath(id, `/${what}`), { method: "POST" });
      else if (what.startsWith("export-")) await download(id, what.slice("export-".length));
      else if (what === "plots") await this.plots(id);
      await this.refresh();
    } catch (err) {
      showError(err);
    } finally {
      button.disabled = false;
    }
  }

  async refresh() {
    let sessions;
    try {
      sessions = await api("/sessions");
    } catch (err) {
      if (!(err instanceof ApiError && err.status === 0)) showError(err);
      return;
    }
    sessions.sort((a, b) => b.created_s - a.created_s);
    $("#sessions").innerHTML = sessions.map((s) => {
      const done = FINISHED.has(s.status);
      const robots = (s.robots || []).map((r) => robotChip(r, { withRole: false })).join(" ");
      const acts = [
        s.status === "created" || s.status === "failed" ? `<button type="button" data-act="start">Start</button>` : "",
        !done && s.status !== "created" ? `<button type="button" data-act="stop">Stop</button>` : "",
        `<a href="operator.html?session=${encodeURIComponent(s.id)}">panel</a>`,
        ...["jsonl", "csv", "parquet"].map((f) => `<button type="button" data-act="export-${f}">${f}</button>`),
        `<button type="button" data-act="plots">Plots</button>`,
      ].join(" ");
      const [ptext, pcls, ptitle] = plannerText(s);
      const planner = `<span class="chip ${pcls}" data-planner="${esc(s.planner ?? "")}" title="${esc(ptitle)}">${esc(ptext)}</span>`;
      const cur = s.id === this.current ? ' class="current"' : "";
      return `<tr data-session="${esc(s.id)}" data-status="${esc(s.status)}"${cur}><td title="${esc(s.id)}">${esc(s.id.slice(0, 8))}</td>` +
        `<td>${esc(s.map)}</td><td>${esc(s.condition)}</td><td>${esc(s.status)}</td>` +
        `<td>${esc(new Date(s.created_s * 1000).toLocaleString())}</td><td>${fmtDuration(s.elapsed_s)}</td>` +
        `<td>${planner}</td><td>${robots}</td><td><span class="buttons">${acts}</span></td></tr>`;
    }).join("");
  }

  /** Belief summary (room probabilities; mean with 2-sigma) and paths, from the event log. */
  async plots(id, { scroll = true } = {}) {
    const [session, events] = await Promise.all([api(sessionPath(id)), allEvents(id)]);
    $("#plots-card").classList.remove("hidden");
    $("#plots-id").textContent = `${id.slice(0, 8)} (${session.map}, ${session.condition}, ${session.status})`;
    const t0 = events.length ? events[0].stamp_s : 0;
    const summaries = events.filter((e) => e.kind === "belief_summary");
    const rooms = summaries.length ? Object.keys(summaries[0].payload.room_probs) : [];
    // Their colours are the samples' in the legend under the charts (.legend .dash, panel.css).
    const marks = events.filter((e) => HUMAN.has(e.kind)).map((e) => ({ t: e.stamp_s - t0, color: e.kind === "answer" ? "#9467bd" : "#2ca02c" }));
    lineChart($("#plot-rooms"), {
      title: "Room probabilities", xLabel: "time [s]", yLabel: "P(room)", yMin: 0, yMax: 1, marks,
      series: rooms.map((r, i) => ({ name: r, color: PALETTE[i % PALETTE.length],
        points: summaries.map((e) => [e.stamp_s - t0, e.payload.room_probs[r] ?? 0]) })),
    });
    const axis = (k) => summaries.map((e) => {
      const m = e.payload.mean_xy[k];
      const sd = Math.sqrt(Math.max(0, e.payload.cov[k][k]));
      return [e.stamp_s - t0, m - 2 * sd, m + 2 * sd];
    });
    lineChart($("#plot-mean"), {
      title: "Belief mean ± 2σ", xLabel: "time [s]", yLabel: "position [m]", marks,
      series: [0, 1].map((k) => ({ name: k ? "y" : "x", color: PALETTE[k],
        points: summaries.map((e) => [e.stamp_s - t0, e.payload.mean_xy[k]]), band: axis(k) })),
    });
    if (!this.paths) this.paths = new MapView($("#plot-paths"));
    this.paths.cop = null;
    this.paths.mean = null;
    this.paths.setMap(await api(`/maps/${encodeURIComponent(session.map)}`));
    const cop = events.filter((e) => e.kind === "odometry").map((e) => [e.payload.x_m, e.payload.y_m]);
    const mean = summaries.map((e) => e.payload.mean_xy);
    const dets = events.filter((e) => e.kind === "detection").map((e) => ({ x: e.payload.x_m, y: e.payload.y_m, color: "#d00000" }));
    const caps = events.filter((e) => e.kind === "capture").map((e) => ({ x: e.payload.x_m, y: e.payload.y_m, color: "#1d7a3a", label: "capture" }));
    this.paths.setTrails([{ points: cop, color: "#ff9f1c" }, { points: mean, color: "#555" }], [...dets, ...caps]);
    if (scroll) $("#plots-card").scrollIntoView({ behavior: "smooth", block: "start" });
  }
}

try {
  requireToken();
  new ExperimenterPage().init().catch((err) => {
    if (err instanceof ApiError && err.status === 401) location.replace("index.html?bad=1");
    else showError(err);
  });
} catch {
  // requireToken redirected
}
