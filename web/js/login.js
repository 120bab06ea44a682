// Login (token -> sessionStorage -> GET /api/whoami) and the session picker.
import { api, ApiError, clearToken, esc, getToken, setToken, showError, tokenFromUrl } from "./api.js";

const $ = (sel) => document.querySelector(sel);
const FINISHED = new Set(["stopped", "captured"]);

async function showSessions(role) {
  $("#login-card").classList.add("hidden");
  $("#sessions-card").classList.remove("hidden");
  $("#who").textContent = role;
  $("#who").classList.remove("hidden");
  $("#logout").classList.remove("hidden");
  $("#exp-link").classList.toggle("hidden", role !== "experimenter");
  const sessions = await api("/sessions");
  sessions.sort((a, b) => b.created_s - a.created_s);
  $("#sessions").innerHTML = sessions
    .map((s) => {
      const href = `operator.html?session=${encodeURIComponent(s.id)}`;
      const open = FINISHED.has(s.status) ? `<a href="${href}">view</a>` : `<a href="${href}" class="open">Open panel</a>`;
      return `<tr data-session="${esc(s.id)}"><td>${esc(s.id.slice(0, 8))}</td><td>${esc(s.map)}</td>` +
        `<td>${esc(s.condition)}</td><td>${esc(s.status)}</td><td>${open}</td></tr>`;
    })
    .join("");
  $("#no-sessions").textContent = sessions.length
    ? ""
    : role === "experimenter" ? "No sessions yet: create one on the experimenter's page." : "No sessions yet: ask the experimenter to start one.";
}

async function login() {
  let who;
  try {
    who = await api("/whoami");
  } catch (err) {
    clearToken();
    $("#login-msg").textContent = err instanceof ApiError && err.status === 401 ? "That token is not valid." : err.message;
    return;
  }
  const next = new URL(location.href).searchParams.get("next");
  // Only same-site relative pages: never follow a link elsewhere.
  if (next && /^\/[A-Za-z0-9_\-/.]*\.html(\?[^#]*)?$/.test(next) && !next.startsWith("//")) {
    location.replace(next);
    return;
  }
  // The demo's printed links name a session and a page (server/panel_links.py): open it.
  const params = new URL(location.href).searchParams;
  const session = params.get("session");
  if (session && /^[A-Za-z0-9_-]{1,64}$/.test(session)) {
    const page = params.get("page") === "experimenter" ? "experimenter" : "operator";
    location.replace(`${page}.html?session=${encodeURIComponent(session)}`);
    return;
  }
  try {
    await showSessions(who.role);
  } catch (err) {
    showError(err);
  }
}

$("#login").addEventListener("submit", (ev) => {
  ev.preventDefault();
  setToken($("#token").value.trim());
  login();
});
$("#logout").addEventListener("click", () => {
  clearToken();
  location.replace("index.html");
});
if (new URL(location.href).searchParams.get("bad")) $("#login-msg").textContent = "Please log in again.";
tokenFromUrl();
if (getToken()) login();
