// The experimenter's maps: each drawn, which planner drives it and its background solve;
// a map file uploaded here is checked by the server (problems listed by field), kept, solved.
import { api, ApiError, esc, showError } from "./api.js";
import { plannerText } from "./status.js";

async function picture(name) {
  const resp = await api(`/maps/${encodeURIComponent(name)}/picture.png`, { raw: true });
  return URL.createObjectURL(await resp.blob());
}

export class MapsCard {
  /** root: the card; onMaps(names): called when the list of maps changes. */
  constructor(root, { onMaps = () => {} } = {}) {
    this.root = root;
    this.onMaps = onMaps;
    this.urls = new Map();
    this.names = [];
    root.querySelector("#map-upload").addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.upload(ev.target);
    });
  }

  async refresh() {
    const maps = await api("/maps");
    const names = maps.map((m) => m.name);
    if (names.join() !== this.names.join()) {
      this.names = names;
      this.onMaps(names);
    }
    const rows = await Promise.all(maps.map(async (m) => {
      const s = await api(`/maps/${encodeURIComponent(m.name)}/solve`);
      if (!this.urls.has(m.digest)) this.urls.set(m.digest, await picture(m.name));
      const [text, cls, title] = plannerText(s); // GET /maps/{name}/solve: a session's shape
      const job = s.solve && s.solve.state === "solving" ? s.solve : null;
      const bar = job ? `<progress max="1" value="${job.fraction}" aria-label="solve of ${esc(m.name)}"></progress>` : "";
      return `<figure class="map-tile" data-map="${esc(m.name)}">
        <a href="${this.urls.get(m.digest)}" target="_blank" title="open the drawing"><img src="${this.urls.get(m.digest)}" alt="map ${esc(m.name)}"></a>
        <figcaption><strong>${esc(m.name)}</strong>
          <span class="chip ${cls}" title="${esc(title)}" data-state="${esc(job ? "solving" : s.planner)}">${esc(text)}</span>${bar}</figcaption>
      </figure>`;
    }));
    this.root.querySelector("#map-list").innerHTML = rows.join("");
  }

  async upload(form) {
    const file = form.querySelector("input[type=file]").files[0];
    const out = this.root.querySelector("#map-problems");
    out.innerHTML = "";
    if (!file) return;
    const text = await file.text();
    let body;
    try {
      body = await api("/maps", { method: "POST",
        body: { filename: file.name, text, solve: form.querySelector("[name=solve]").checked } });
    } catch (err) {
      const problems = err instanceof ApiError && err.status === 422 ? err.body?.detail : null;
      if (Array.isArray(problems) && problems[0]?.field) { // a refused map: its problems by field
        out.innerHTML = problems.map((p) => `<li><code>${esc(p.field)}</code>: ${esc(p.reason)}</li>`).join("");
        this.root.querySelector("#map-msg").textContent = `${file.name} was not accepted:`;
      } else {
        showError(err);
      }
      return;
    }
    this.root.querySelector("#map-msg").textContent =
      `Map ${body.name} (${body.rooms} rooms) added` + (body.solve ? "; its policies are solving." : ".");
    form.reset();
    await this.refresh();
  }
}
