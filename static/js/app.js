// The dashboard shell: header (token, server status), the token prompt, hash routing between the pages.
import { get, getToken, getTokenState, setToken } from "./api.js";
import { h } from "./ui.js";

const PAGES = {
  start: () => import("./pages/start.js"),
  live: () => import("./pages/live.js"),
  clips: () => import("./pages/clips.js"),
  label: () => import("./pages/labelling.js"),
  training: () => import("./pages/training.js"),
  evaluation: () => import("./pages/evaluation.js"),
  models: () => import("./pages/models.js"),
};

const main = document.getElementById("page");
let cleanup = null;
let update = null;
let currentPage = null;
let routeSeq = 0;

function parseHash() {
  const parts = (location.hash.replace(/^#\/?/, "") || "start").split("/").filter(Boolean).map(decodeURIComponent);
  const [page, ...params] = parts;
  return { page: PAGES[page] ? page : "start", params };
}

async function route() {
  const seq = ++routeSeq;
  const { page, params } = parseHash();
  for (const a of document.querySelectorAll(".tabs a")) {
    a.classList.toggle("active", a.dataset.page === page);
    if (a.dataset.page === page) a.setAttribute("aria-current", "page"); else a.removeAttribute("aria-current");
  }
  // A page that can follow its own sub-routes (e.g. #/clips/ID) keeps its state (uploads in flight).
  if (page === currentPage && update) {
    try { update(params); return; } catch (e) { console.error(e); }
  }
  if (cleanup) {
    try { cleanup(); } catch (e) { console.error(e); }
    cleanup = null;
  }
  update = null;
  currentPage = page;
  main.replaceChildren(h("div", { class: "loading" }, "Loading…"));
  try {
    const mod = await PAGES[page]();
    if (seq !== routeSeq) return;
    const container = h("div", { class: `page page-${page}` });
    main.replaceChildren(container);
    document.title = `${mod.title || page} · gesturelets`;
    const handle = (await mod.mount(container, params)) || null;
    cleanup = typeof handle === "function" ? handle : handle?.cleanup || null;
    update = handle && typeof handle === "object" ? handle.update || null : null;
    if (seq !== routeSeq && cleanup) { cleanup(); cleanup = null; update = null; }
  } catch (e) {
    console.error(e);
    main.replaceChildren(h("div", { class: "page" }, h("div", { class: "msg error" }, `This page failed to load: ${e.message || e}`)));
  }
}

// Header: the token field and the server's health.
const tokenInput = document.getElementById("token");
tokenInput.value = getToken();
tokenInput.addEventListener("change", () => { setToken(tokenInput.value.trim()); checkServer(); });
document.getElementById("token-form").addEventListener("submit", (e) => { e.preventDefault(); tokenInput.blur(); });

// The token prompt: shown when the server has said the token is missing, wrong, or tried too often.
const prompt = document.getElementById("token-prompt");
const promptInput = document.getElementById("token-prompt-input");
const PROMPTS = {
  missing: ["This server needs its API token", "Enter its GESTURE_API_TOKEN; this tab keeps it until it is closed."],
  wrong: ["The API token is wrong", "The server refused it; enter its GESTURE_API_TOKEN."],
  throttled: ["Too many wrong tokens", ""],
};
function showTokenState({ state, message }) {
  const text = PROMPTS[state];
  prompt.hidden = !text;
  prompt.className = `token-prompt ${state}`;
  if (!text) return;
  document.getElementById("token-prompt-title").textContent = text[0];
  document.getElementById("token-prompt-msg").textContent = state === "throttled" ? message : text[1];
}
window.addEventListener("token-state", (e) => showTokenState(e.detail));
document.getElementById("token-prompt-form").addEventListener("submit", async (e) => {
  e.preventDefault();
  const value = promptInput.value.trim();
  if (!value) return;
  promptInput.value = "";
  setToken(value);
  tokenInput.value = value;
  if (await checkServer()) { currentPage = null; update = null; route(); }  // load the page with it
});

const statusBox = document.getElementById("server-status");
async function checkServer() {
  const text = statusBox.querySelector(".text");
  try {
    const info = await get("/api/info");
    const model = info.active_model?.name || info.active_model_name || info.active_model || info.model || "";
    const needToken = info.auth_required && !getToken();
    statusBox.className = `server ${needToken ? "warn" : "ok"}`;
    text.textContent = `${info.name || "server"} ${info.version || ""}`.trim() + (typeof model === "string" && model ? ` · model ${model}` : "")
      + (needToken ? " · enter the API token to make changes" : "");
    statusBox.title = JSON.stringify(info, null, 1).slice(0, 600);
    return true;
  } catch (e) {
    const tokenProblem = e.status === 401 || e.status === 429;
    statusBox.className = `server ${tokenProblem ? "warn" : "down"}`;
    text.textContent = e.status === 0 ? "server unreachable"
      : tokenProblem ? (getTokenState().state === "wrong" ? "wrong API token" : "API token needed") : `server: ${e.message}`;
    statusBox.title = e.message;
    return false;
  }
}
window.addEventListener("token-changed", () => { if (tokenInput.value !== getToken()) tokenInput.value = getToken(); });
window.addEventListener("model-changed", checkServer);
checkServer();
setInterval(checkServer, 15000);

window.addEventListener("hashchange", route);
route();
