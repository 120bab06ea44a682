// Live feed: one WebSocket per session page, reconnecting with exponential backoff.
import { api, ApiError, sessionPath } from "./api.js";

/**
 * new LiveSocket(sessionId, {onMessage, onState, onOpen}).start()
 * States: "connecting", "connected", "reconnecting" (waiting to retry), "closed" (by us),
 * "refused" (the server closed with 1008, or refused the ticket with 401/403/404; no retry).
 * Each connection first gets a one-time ticket (POST .../ws-ticket with the bearer token):
 * the token itself never goes into the WebSocket URL, which servers log.
 * Delay after the n-th failure: min(maxDelayMs, minDelayMs * 2^n), +-20 % jitter so that
 * several operators do not reconnect in lockstep after a server restart.
 */
export class LiveSocket {
  constructor(sessionId, { onMessage, onState, onOpen, minDelayMs = 400, maxDelayMs = 8000 } = {}) {
    this.sessionId = sessionId;
    this.onMessage = onMessage || (() => {});
    this.onState = onState || (() => {});
    this.onOpen = onOpen || (() => {});
    this.minDelayMs = minDelayMs;
    this.maxDelayMs = maxDelayMs;
    this.failures = 0;
    this.ws = null;
    this.timer = null;
    this.closed = false;
    this.state = "closed";
    this.retryAt = null;
  }

  url(ticket) {
    const proto = location.protocol === "https:" ? "wss" : "ws";
    const id = encodeURIComponent(this.sessionId);
    return `${proto}://${location.host}/api/sessions/${id}/ws?ticket=${encodeURIComponent(ticket)}`;
  }

  setState(state) {
    this.state = state;
    this.onState(state, this);
  }

  start() {
    this.closed = false;
    this.connect();
    return this;
  }

  async connect() {
    clearTimeout(this.timer);
    this.timer = null;
    this.setState("connecting");
    let ticket;
    try {
      ticket = (await api(sessionPath(this.sessionId, "/ws-ticket"), { method: "POST" })).ticket;
    } catch (err) {
      if (this.closed) return;
      if (err instanceof ApiError && [401, 403, 404].includes(err.status)) {
        this.closed = true;
        this.lastClose = { code: 1008, reason: err.message };
        this.setState("refused");
        return;
      }
      this.scheduleRetry();
      return;
    }
    if (this.closed) return;
    let ws;
    try {
      ws = new WebSocket(this.url(ticket));
    } catch {
      this.scheduleRetry();
      return;
    }
    this.ws = ws;
    ws.onopen = () => {
      this.failures = 0;
      this.setState("connected");
      this.onOpen(this);
    };
    ws.onmessage = (ev) => {
      let msg;
      try {
        msg = JSON.parse(ev.data);
      } catch {
        return; // not ours: ignore rather than break the feed
      }
      this.onMessage(msg);
    };
    ws.onclose = (ev) => {
      if (this.ws !== ws) return;
      this.ws = null;
      this.lastClose = { code: ev.code, reason: ev.reason };
      if (ev.code === 1008) {
        // Policy violation: a wrong token or an unknown session. Retrying cannot help.
        this.closed = true;
        this.setState("refused");
        return;
      }
      if (!this.closed) this.scheduleRetry();
    };
    ws.onerror = () => {
      // onclose follows and schedules the retry.
    };
  }

  delayMs() {
    const base = Math.min(this.maxDelayMs, this.minDelayMs * 2 ** this.failures);
    return base * (0.8 + 0.4 * Math.random());
  }

  scheduleRetry() {
    const delay = this.delayMs();
    this.failures += 1;
    this.retryAt = Date.now() + delay;
    this.setState("reconnecting");
    this.timer = setTimeout(() => this.connect(), delay);
  }

  /** Retry now (the "reconnect" button, or the tab coming back into view). */
  retryNow() {
    if (this.state === "reconnecting") this.connect();
  }

  close() {
    this.closed = true;
    clearTimeout(this.timer);
    if (this.ws) this.ws.close();
    this.ws = null;
    this.setState("closed");
  }
}
