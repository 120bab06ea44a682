// REST client: bearer token from sessionStorage, JSON in and out, errors shown to the user.
const TOKEN_KEY = "cnr.token";

export class ApiError extends Error {
  /** body: the error response's parsed JSON, if any (a 422's list of problems). */
  constructor(status, message, body = null) {
    super(message);
    this.name = "ApiError";
    this.status = status;
    this.body = body;
  }
}

export function getToken() {
  return sessionStorage.getItem(TOKEN_KEY);
}

export function setToken(token) {
  sessionStorage.setItem(TOKEN_KEY, token);
}

export function clearToken() {
  sessionStorage.removeItem(TOKEN_KEY);
}

/**
 * Take `#token=` (what `cnr demo` prints: a fragment never reaches the server, so no log holds
 * it) or a legacy `?token=` from the URL, store it and drop it from the URL.
 */
export function tokenFromUrl() {
  const url = new URL(location.href);
  const hash = new URLSearchParams(url.hash.replace(/^#/, ""));
  const token = hash.get("token") || url.searchParams.get("token");
  if (token) {
    setToken(token);
    url.searchParams.delete("token");
    hash.delete("token");
    const rest = hash.toString();
    history.replaceState(null, "", url.pathname + url.search + (rest ? `#${rest}` : ""));
  }
  return getToken();
}

/** A fresh Idempotency-Key (crypto.randomUUID needs a secure context; this does not). */
export function newIdemKey() {
  const b = crypto.getRandomValues(new Uint8Array(16));
  return Array.from(b, (x) => x.toString(16).padStart(2, "0")).join("");
}

/** Delays before the retries of an idempotent POST that got no answer (or a 503). */
export const RETRY_DELAYS_MS = [500, 1500, 4000];

/** No token: back to the login page, remembering where we were. */
export function requireToken() {
  const token = tokenFromUrl();
  if (!token) {
    const next = encodeURIComponent(location.pathname + location.search);
    location.replace(`index.html?next=${next}`);
    throw new ApiError(401, "not logged in");
  }
  return token;
}

function detailText(body, status) {
  const d = body && body.detail;
  if (typeof d === "string") return d;
  if (Array.isArray(d)) {
    // FastAPI validation errors: [{loc, msg}]
    return d.map((e) => `${(e.loc || []).join(".")}: ${e.msg}`).join("; ");
  }
  return `HTTP ${status}`;
}

/**
 * `api("/sessions")` -> parsed JSON. Options: method, body (JSON), raw (the Response),
 * idempotent (a human input: sent with one Idempotency-Key, and retried with that same key
 * when no answer came back or the server was busy, so a retry never records it twice).
 * Throws ApiError(status, message); status 0 means the server could not be reached.
 */
export async function api(path, { method = "GET", body, raw = false, idempotent = false } = {}) {
  const headers = { Accept: "application/json" };
  const token = getToken();
  if (token) headers.Authorization = `Bearer ${token}`;
  if (idempotent) headers["Idempotency-Key"] = newIdemKey();
  const init = { method, headers, cache: "no-store" };
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  let resp;
  for (let attempt = 0; ; attempt += 1) {
    const last = !idempotent || attempt >= RETRY_DELAYS_MS.length;
    try {
      resp = await fetch(`/api${path}`, init);
    } catch {
      if (last) throw new ApiError(0, "the server cannot be reached");
      await new Promise((r) => setTimeout(r, RETRY_DELAYS_MS[attempt]));
      continue;
    }
    if (resp.status !== 503 || last) break;
    await new Promise((r) => setTimeout(r, RETRY_DELAYS_MS[attempt]));
  }
  if (!resp.ok) {
    let parsed = null;
    try {
      parsed = await resp.json();
    } catch {
      parsed = null;
    }
    throw new ApiError(resp.status, detailText(parsed, resp.status), parsed);
  }
  if (raw) return resp;
  if (resp.status === 204) return null;
  return resp.json();
}

export const sessionPath = (id, rest = "") => `/sessions/${encodeURIComponent(id)}${rest}`;

/** A red toast in #errors for a few seconds (never console.error: the tests watch it). */
export function showError(err, { timeoutMs = 8000 } = {}) {
  let box = document.getElementById("errors");
  if (!box) {
    box = document.createElement("div");
    box.id = "errors";
    document.body.append(box);
  }
  box.setAttribute("role", "alert");
  const msg = err instanceof Error ? err.message : String(err);
  // The same message twice in a row: keep one toast.
  if (box.lastElementChild && box.lastElementChild.textContent === msg) return;
  const toast = document.createElement("div");
  toast.className = "toast";
  toast.textContent = msg;
  box.append(toast);
  while (box.children.length > 4) box.firstElementChild.remove();
  setTimeout(() => toast.remove(), timeoutMs);
}

/** Escape text for the few places that build HTML strings. */
export function esc(text) {
  return String(text).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);
}

export function fmtDuration(seconds) {
  if (seconds == null || !Number.isFinite(seconds)) return "--:--";
  const s = Math.max(0, Math.floor(seconds));
  const h = Math.floor(s / 3600);
  const mm = String(Math.floor((s % 3600) / 60)).padStart(2, "0");
  const ss = String(s % 60).padStart(2, "0");
  return h > 0 ? `${h}:${mm}:${ss}` : `${mm}:${ss}`;
}
