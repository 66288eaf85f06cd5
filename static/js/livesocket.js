// A WebSocket that reconnects by itself with backoff and reports what it is doing. Its first message
// is the token ({"type": "auth"}), so the token never goes into a URL.
import { authMessage, reportTokenProblem } from "./api.js";

export class LiveSocket {
  constructor(urlFn, { onOpen, onMessage, onStatus, binaryType = "blob" } = {}) {
    this.urlFn = urlFn;
    this.onOpen = onOpen || (() => {});
    this.onMessage = onMessage || (() => {});
    this.onStatus = onStatus || (() => {});
    this.binaryType = binaryType;
    this.ws = null;
    this.closed = false;
    this.attempt = 0;
    this.everOpened = false;
    this.timer = null;
    this.#connect();
  }

  #connect() {
    if (this.closed) return;
    this.onStatus(this.everOpened ? "reconnecting" : "connecting", { attempt: this.attempt });
    let ws;
    try {
      ws = new WebSocket(this.urlFn());
    } catch (e) {
      this.#retry(e.message);
      return;
    }
    ws.binaryType = this.binaryType;
    this.ws = ws;
    let reason = "";
    ws.onopen = () => {
      const auth = authMessage();
      if (auth) ws.send(auth);
      const again = this.everOpened;
      this.everOpened = true;
      this.attempt = 0;
      this.onStatus(again ? "reconnected" : "open", {});
      this.onOpen(ws);
    };
    ws.onmessage = (ev) => {
      if (typeof ev.data === "string") {
        let msg;
        try { msg = JSON.parse(ev.data); } catch { return; }
        if (msg && msg.type === "error" && msg.message) reason = msg.message;
        this.onMessage(msg, null);
      } else {
        this.onMessage(null, ev.data);
      }
    };
    ws.onclose = (ev) => {
      if (this.ws !== ws) return;
      this.ws = null;
      if (this.closed) return;
      const why = reason || ev.reason || (ev.code === 1006 ? "connection lost" : `closed (code ${ev.code})`);
      // Policy/auth refusals do not get better by retrying quickly.
      if (ev.code === 1008 || ev.code === 4001 || ev.code === 4003 || ev.code === 4401 || ev.code === 4403 || ev.code === 4429) {
        if (ev.code === 4401 || ev.code === 4429) reportTokenProblem(ev.code === 4429 ? 429 : 401, why);
        this.onStatus("refused", { reason: `${why} — check the API token in the header`, code: ev.code });
        this.#retry(why, 10000);
        return;
      }
      if (ev.code === 4404 || ev.code === 4004) {
        this.onStatus("gone", { reason: why, code: ev.code });
        return;
      }
      this.#retry(why);
    };
  }

  #retry(reason, minDelay = 0) {
    if (this.closed) return;
    this.attempt += 1;
    const delay = Math.max(minDelay, Math.min(8000, 500 * 2 ** (this.attempt - 1)));
    this.onStatus("lost", { reason, delay, attempt: this.attempt });
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.#connect(), delay);
  }

  get open() { return !!this.ws && this.ws.readyState === WebSocket.OPEN; }

  send(data) {
    if (!this.open) return false;
    this.ws.send(data);
    return true;
  }

  get buffered() { return this.ws ? this.ws.bufferedAmount : 0; }

  close() {
    this.closed = true;
    clearTimeout(this.timer);
    if (this.ws) { try { this.ws.close(1000, "bye"); } catch { /* already closed */ } }
    this.ws = null;
  }
}
