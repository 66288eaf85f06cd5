// Talking to the gesturelets service: REST with the Bearer token, uploads with progress,
// WebSocket URLs, and readable error messages.

const TOKEN_KEY = "gesturelets.token";

export function getToken() {
  try { return localStorage.getItem(TOKEN_KEY) || ""; } catch { return ""; }
}

export function setToken(token) {
  try {
    if (token) localStorage.setItem(TOKEN_KEY, token);
    else localStorage.removeItem(TOKEN_KEY);
  } catch { /* private mode: keep it for this page only */ }
  window.dispatchEvent(new CustomEvent("token-changed"));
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

// A 401 is the token; a 403 is the token only when the server says so (an import path outside the
// server's folders is a 403 too, and the token is not what to fix there).
function statusHint(status, message = "") {
  if (status === 401 || (status === 403 && /token/i.test(message))) return " — check the API token in the header";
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
  if (!resp.ok) throw await errorFrom(resp);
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
    const xhr = new XMLHttpRequest();
    xhr.open("POST", path);
    const t = getToken();
    if (t) xhr.setRequestHeader("Authorization", `Bearer ${t}`);
    xhr.upload.onprogress = (e) => { if (e.lengthComputable && onProgress) onProgress(e.loaded / e.total); };
    xhr.onload = () => {
      let data = null;
      try { data = JSON.parse(xhr.responseText); } catch { /* not JSON */ }
      if (xhr.status >= 200 && xhr.status < 300) resolve(data);
      else {
        const msg = describeDetail(data && data.detail) || xhr.statusText || "upload failed";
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

export function wsUrl(path) {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const t = getToken();
  const sep = path.includes("?") ? "&" : "?";
  return `${proto}//${location.host}${path}${t ? `${sep}token=${encodeURIComponent(t)}` : ""}`;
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
