// Talking to the gesturelets service: REST with the Bearer token, uploads with progress,
// WebSocket URLs, and readable error messages.
//
// The token lives in sessionStorage (this tab, until it is closed) and is only ever sent as a header
// or as a WebSocket's first message, never in a URL. What the server said about it is `tokenState`:
// "unknown" (not tried yet), "ok", "missing", "wrong" or "throttled"; every change fires
// "token-state" on window (the shell shows the token prompt). While the server has called the token
// wrong, requests are not sent again with it (each would count as another wrong try).

const TOKEN_KEY = "gesturelets.token";
let memoryToken = "";
let tokenState = { state: "unknown", message: "", until: 0 };

function moveOldToken() {  // an earlier dashboard kept the token in localStorage for ever
  try {
    const old = localStorage.getItem(TOKEN_KEY);
    if (old !== null) {
      localStorage.removeItem(TOKEN_KEY);
      if (!sessionStorage.getItem(TOKEN_KEY)) sessionStorage.setItem(TOKEN_KEY, old);
    }
  } catch { /* storage disabled */ }
}
moveOldToken();

export function getToken() {
  try { return sessionStorage.getItem(TOKEN_KEY) || memoryToken; } catch { return memoryToken; }
}

export function setToken(token) {
  memoryToken = token || "";
  try {
    if (token) sessionStorage.setItem(TOKEN_KEY, token);
    else sessionStorage.removeItem(TOKEN_KEY);
  } catch { /* storage disabled: keep it for this page only */ }
  setTokenState("unknown", "");
  window.dispatchEvent(new CustomEvent("token-changed"));
}

export function getTokenState() { return tokenState; }

function setTokenState(state, message, until = 0) {
  if (tokenState.state === state && tokenState.message === message) return;
  tokenState = { state, message, until };
  window.dispatchEvent(new CustomEvent("token-state", { detail: tokenState }));
}

// What a 401/429 (or a WebSocket closed with 4401/4429) says about the token.
export function reportTokenProblem(status, message, retryAfterS = 0) {
  if (status === 429) setTokenState("throttled", message, Date.now() + 1000 * Math.max(1, retryAfterS || 1));
  else if (status === 401) setTokenState(/wrong/i.test(message) && getToken() ? "wrong" : "missing", message);
}

function tokenAccepted() {
  if (tokenState.state !== "ok") setTokenState("ok", "");
}

// A request that the server would refuse for the token anyway, answered here.
function refusedLocally() {
  const { state, message, until } = tokenState;
  if (state === "wrong") return new ApiError(401, `${message || "wrong bearer token"} (HTTP 401)${statusHint(401)}`, message);
  if (state === "throttled" && Date.now() < until) {
    const wait = Math.ceil((until - Date.now()) / 1000);
    return new ApiError(429, `too many wrong tokens: wait ${wait} s (HTTP 429)${statusHint(429)}`, message);
  }
  return null;
}

export class ApiError extends Error {
  constructor(status, message, detail) {
    super(message);
    this.name = "ApiError";
    this.status = status;
    this.detail = detail;
  }
}

// Turns FastAPI's {"detail": ...} (a string, or pydantic's list of {loc, msg}) into one sentence.
export function describeDetail(detail) {
  if (detail == null) return "";
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    return detail.map((d) => {
      if (typeof d === "string") return d;
      const loc = Array.isArray(d.loc) ? d.loc.filter((p) => p !== "body").join(".") : "";
      return loc ? `${loc}: ${d.msg}` : (d.msg || JSON.stringify(d));
    }).join("; ");
  }
  if (typeof detail === "object") return detail.message || detail.msg || JSON.stringify(detail);
  return String(detail);
}

// A 401 or 429 is the token; a 403 is the token only when the server says so (an import path outside
// the server's folders is a 403 too, and the token is not what to fix there).
function statusHint(status, message = "") {
  if (status === 401 || status === 429 || (status === 403 && /token/i.test(message))) {
    return " — check the API token in the header";
  }
  return "";
}

function authHeaders(extra = {}) {
  const h = { ...extra };
  const t = getToken();
  if (t) h.Authorization = `Bearer ${t}`;
  return h;
}

async function errorFrom(resp) {
  let detail = null;
  let text = "";
  try {
    text = await resp.text();
    detail = JSON.parse(text).detail;
  } catch { /* not JSON */ }
  const msg = describeDetail(detail) || text.slice(0, 200) || resp.statusText || "request failed";
  return new ApiError(resp.status, `${msg} (HTTP ${resp.status})${statusHint(resp.status, msg)}`, detail);
}

export async function api(method, path, body, { signal, raw = false } = {}) {
  const early = refusedLocally();
  if (early) throw early;
  const opts = { method, headers: authHeaders(), signal };
  if (body instanceof FormData || body instanceof Blob) {
    opts.body = body;
  } else if (body !== undefined) {
    opts.headers["Content-Type"] = "application/json";
    opts.body = JSON.stringify(body);
  }
  let resp;
  try {
    resp = await fetch(path, opts);
  } catch (e) {
    if (e.name === "AbortError") throw e;
    throw new ApiError(0, `cannot reach the server (${e.message || "network error"})`);
  }
  if (!resp.ok) {
    const err = await errorFrom(resp);
    if (resp.status === 401 || resp.status === 429) {
      reportTokenProblem(resp.status, describeDetail(err.detail), Number(resp.headers.get("retry-after")) || 0);
    }
    throw err;
  }
  if (path.startsWith("/api/")) tokenAccepted();
  if (raw) return resp;
  if (resp.status === 204) return null;
  const type = resp.headers.get("content-type") || "";
  return type.includes("json") ? resp.json() : resp.text();
}

export const get = (path, opts) => api("GET", path, undefined, opts);
export const post = (path, body, opts) => api("POST", path, body === undefined ? {} : body, opts);
export const put = (path, body, opts) => api("PUT", path, body, opts);
export const del = (path, opts) => api("DELETE", path, undefined, opts);

// Lists may come as a bare array or wrapped ({"items": [...]}, {"clips": [...]}).
export function asList(data, key) {
  if (Array.isArray(data)) return data;
  if (data && Array.isArray(data[key])) return data[key];
  if (data && Array.isArray(data.items)) return data.items;
  return [];
}

// Multipart upload through XHR so that the upload progress can be shown.
export function uploadFile(path, file, { field = "file", onProgress, signal } = {}) {
  return new Promise((resolve, reject) => {
    const early = refusedLocally();
    if (early) { reject(early); return; }
    const xhr = new XMLHttpRequest();
    xhr.open("POST", path);
    const t = getToken();
    if (t) xhr.setRequestHeader("Authorization", `Bearer ${t}`);
    xhr.upload.onprogress = (e) => { if (e.lengthComputable && onProgress) onProgress(e.loaded / e.total); };
    xhr.onload = () => {
      let data = null;
      try { data = JSON.parse(xhr.responseText); } catch { /* not JSON */ }
      if (xhr.status >= 200 && xhr.status < 300) { tokenAccepted(); resolve(data); }
      else {
        const msg = describeDetail(data && data.detail) || xhr.statusText || "upload failed";
        if (xhr.status === 401 || xhr.status === 429) {
          reportTokenProblem(xhr.status, msg, Number(xhr.getResponseHeader("retry-after")) || 0);
        }
        reject(new ApiError(xhr.status, `${msg} (HTTP ${xhr.status})${statusHint(xhr.status, msg)}`, data && data.detail));
      }
    };
    xhr.onerror = () => reject(new ApiError(0, "upload failed: cannot reach the server"));
    xhr.onabort = () => reject(new ApiError(0, "upload cancelled"));
    if (signal) signal.addEventListener("abort", () => xhr.abort());
    const form = new FormData();
    form.append(field, file, file.name);
    xhr.send(form);
  });
}

// A WebSocket URL of this server; the token goes in the socket's first message (LiveSocket sends
// `authMessage()`), never in the URL (URLs end up in logs).
export function wsUrl(path) {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  return `${proto}//${location.host}${path}`;
}

export function authMessage() {
  const t = getToken();
  return t ? JSON.stringify({ type: "auth", token: t }) : null;
}

// A link a <video> element can play: signed by the server, expiring, and without the token in it.
export async function mediaUrl(linkPath) {
  const { url } = await get(linkPath);
  return url;
}

// Downloads a protected file (Bearer header) and hands it to the browser as a download.
export async function download(path, fallbackName) {
  const resp = await api("GET", path, undefined, { raw: true });
  const blob = await resp.blob();
  let name = fallbackName;
  const cd = resp.headers.get("content-disposition") || "";
  const m = /filename\*?=(?:UTF-8'')?"?([^";]+)"?/i.exec(cd);
  if (m) name = decodeURIComponent(m[1]);
  const url = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = url;
  a.download = name;
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

// Follows a job until it ends: /ws/jobs pushes where it can, polling GET /api/jobs/{id} covers the rest.
export function watchJob(jobId, onUpdate, { interval = 700 } = {}) {
  let stopped = false;
  let timer = null;
  const finished = (j) => ["succeeded", "failed", "cancelled"].includes(j.state);
  const tick = async () => {
    if (stopped) return;
    try {
      const job = await get(`/api/jobs/${encodeURIComponent(jobId)}`);
      onUpdate(job, null);
      if (finished(job)) { stopped = true; return; }
    } catch (e) {
      onUpdate(null, e);
      if (e.status === 404) { stopped = true; return; }
    }
    timer = setTimeout(tick, interval);
  };
  tick();
  return () => { stopped = true; clearTimeout(timer); };
}
