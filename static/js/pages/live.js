// Live: watch a server-side source, or stream this browser's webcam through /ws/stream; skeletons and
// track ids over the picture, a feed of gesture events, fps / latency / dropped counters.
import { asList, del, get, post, wsUrl } from "../api.js";
import { LiveSocket } from "../livesocket.js";
import { containRect, drawPeople, fitCanvas } from "../skeleton.js";
import { badge, clear, errorSlot, h, labelColour, progressBar, selectOf } from "../ui.js";

export const title = "Live";
const MODE_KEY = "gesturelets.live.mode";
const SOURCE_KEY = "gesturelets.live.source";

export async function mount(root) {
  let mode = localStorage.getItem(MODE_KEY) || "source";
  let sock = null;
  let camStream = null;
  let sendTimer = null;
  let raf = 0;
  let stopped = false;
  let bannerTimer = null;

  // latest picture + result
  let image = null; // ImageBitmap or HTMLImageElement (server source frames)
  let result = null;
  const sentAt = new Map();
  const latencies = [];
  const resultTimes = [];
  let dropped = 0;
  let clientSkipped = 0;
  let serverMs = null;
  let frameId = 0;
  let inflight = 0;
  let pendingFrame = null;

  const video = h("video", { playsInline: true, muted: true, autoplay: true, hidden: true });
  const canvas = h("canvas", { "data-testid": "live-canvas" });
  const banner = h("div", { class: "live-banner", hidden: true, role: "status", "aria-live": "polite" });
  const stage = h("div", { class: "live-stage" }, video, canvas, banner);
  const idle = h("div", { class: "player-note" }, "Not connected. Pick a source and press Watch, or start the webcam.");
  stage.append(idle);
  const modeTabs = h("div", { class: "seg-tabs", role: "tablist" });
  const controls = h("div", { class: "row" });
  const ctrlErr = errorSlot();
  const statusLine = h("div", { class: "small muted" });

  const counters = {};
  const counterBox = (k, label) => {
    const v = h("div", { class: "v", "data-counter": k }, "–");
    counters[k] = v;
    return h("div", { class: "counter-box" }, v, h("div", { class: "k" }, label));
  };
  const feed = h("ul", { class: "feed", "data-testid": "event-feed" });
  const feedEmpty = h("div", { class: "muted small" }, "Gesture events appear here as they are detected.");
  const minProb = h("input", { type: "number", min: 0, max: 1, step: 0.05, placeholder: "server", style: { width: "76px" }, title: "minimum probability of the events sent back (empty: the server's default)" });
  const refractory = h("input", { type: "number", min: 0, max: 3600, step: 0.5, placeholder: "off", style: { width: "70px" }, "aria-label": "refractory seconds",
    title: "no second event of one gesture for one person within this many seconds (empty: off)" });
  const peopleNow = h("span", { class: "small muted" });

  root.append(h("div", { class: "grid side-right" },
    h("div", { class: "panel" }, h("div", { class: "row", style: { marginBottom: "10px" } }, modeTabs, controls), ctrlErr, stage, h("div", { class: "row", style: { marginTop: "6px" } }, statusLine, h("span", { class: "spacer" }), peopleNow)),
    h("div", {},
      h("div", { class: "panel" }, h("div", { class: "counters" },
        counterBox("fps", "results / s"), counterBox("latency", "latency ms (p50)"), counterBox("server", "server ms"), counterBox("dropped", "dropped frames"))),
      h("div", { class: "panel" }, h("div", { class: "row" }, h("h2", { style: { margin: 0 } }, "Events"), h("span", { class: "spacer" }),
        h("button", { class: "btn", onclick: () => { clear(feed); feedEmpty.hidden = false; } }, "Clear")), feedEmpty, feed))));

  // ---- banner + counters
  const showBanner = (text, kind = "", ms = 0) => {
    clearTimeout(bannerTimer);
    banner.textContent = text;
    banner.className = `live-banner ${kind}`;
    banner.hidden = !text;
    if (ms) bannerTimer = setTimeout(() => { banner.hidden = true; }, ms);
  };
  const onStatus = (state, info) => {
    if (state === "connecting") showBanner("Connecting…", "info");
    else if (state === "open") showBanner("Connected", "ok", 1500);
    else if (state === "reconnected") showBanner("Reconnected", "ok", 2500);
    else if (state === "reconnecting") showBanner(`Reconnecting (attempt ${info.attempt})…`, "");
    else if (state === "lost") {
      const why = info.reason && info.reason !== "connection lost" ? ` (${info.reason})` : "";
      showBanner(`Connection lost${why}. Reconnecting in ${(info.delay / 1000).toFixed(1)} s (attempt ${info.attempt})…`);
    }
    else if (state === "refused") showBanner(`Refused: ${info.reason}`);
    else if (state === "gone") showBanner(`Stream ended: ${info.reason}`);
    if (state === "lost" || state === "refused") inflight = 0;
    if ((state === "open" || state === "reconnected" || state === "gone") && mode === "source") loadSources();
  };
  const median = (a) => { if (!a.length) return null; const s = [...a].sort((x, y) => x - y); return s[Math.floor(s.length / 2)]; };
  const updateCounters = () => {
    const now = performance.now();
    while (resultTimes.length && now - resultTimes[0] > 2000) resultTimes.shift();
    const fps = resultTimes.length > 1 ? (resultTimes.length - 1) / ((resultTimes[resultTimes.length - 1] - resultTimes[0]) / 1000) : 0;
    counters.fps.textContent = resultTimes.length > 1 ? fps.toFixed(1) : "–";
    const lat = median(latencies);
    counters.latency.textContent = lat === null ? "–" : lat.toFixed(0);
    counters.server.textContent = serverMs === null ? "–" : Number(serverMs).toFixed(1);
    counters.dropped.textContent = String(dropped + clientSkipped);
  };
  const counterTimer = setInterval(updateCounters, 500);

  // ---- drawing
  const draw = () => {
    raf = 0;
    const { ctx, w, h: hh } = fitCanvas(canvas);
    ctx.clearRect(0, 0, w, hh);
    const srcW = result?.width || image?.width || video.videoWidth || 640;
    const srcH = result?.height || image?.height || video.videoHeight || 480;
    const rect = containRect(srcW, srcH, w, hh);
    if (mode === "source") {
      ctx.fillStyle = "#1d2330";
      ctx.fillRect(rect.x, rect.y, rect.w, rect.h);
      if (image) ctx.drawImage(image, rect.x, rect.y, rect.w, rect.h);
    }
    if (result && Array.isArray(result.people)) {
      const labels = {};
      for (const ev of recentEvents) if (performance.now() - ev.at < 2500) labels[ev.track] = ev.label;
      drawPeople(ctx, result.people, result.joint_set, rect, srcW, srcH, { labels });
      canvas.dataset.tracks = result.people.map((p) => p.track).join(",");
      canvas.dataset.picture = image ? "1" : "0";
      peopleNow.textContent = `${result.people.length} ${result.people.length === 1 ? "person" : "people"} · frame ${result.frame_index ?? result.frame_id ?? ""}`;
    }
  };
  const schedule = () => { if (!raf) raf = requestAnimationFrame(draw); };
  const ro = new ResizeObserver(schedule);
  ro.observe(stage);

  // ---- events
  const recentEvents = [];
  const addEvent = (ev, history = false) => {
    feedEmpty.hidden = true;
    if (!history) {
      recentEvents.push({ ...ev, at: performance.now() });
      if (recentEvents.length > 20) recentEvents.shift();
    }
    const when = history && ev.time ? new Date(ev.time).toLocaleTimeString() : new Date().toLocaleTimeString();
    const srcName = (id) => { const m = /^source:(.+)$/.exec(id); const x = m && sources.find((q) => String(q.id) === m[1]); return x ? x.name : id; };
    const from = history && ev.source ? ` · ${srcName(ev.source)}` : "";
    const p = Number(ev.probability ?? 0);
    const bar = progressBar(p);
    const li = h("li", { class: history ? "history" : "fresh", dataset: { label: ev.label } },
      h("span", { class: "sw", style: { background: labelColour(ev.label) } }),
      h("div", {}, h("div", { class: "lab" }, ev.label, h("span", { class: "muted small" }, `  track #${ev.track}`)),
        h("div", { class: "meta" }, `frames ${ev.start}–${ev.end}, fired at ${ev.emitted ?? "?"} · ${when}${from}`)),
      h("div", { class: "prob" }, h("b", {}, `${(p * 100).toFixed(0)} %`), bar));
    if (history) feed.append(li); else feed.prepend(li);
    while (feed.children.length > 60) feed.lastChild.remove();
  };

  const onResult = (msg) => {
    const now = performance.now();
    resultTimes.push(now);
    if (msg.frame_id !== undefined && sentAt.has(msg.frame_id)) {
      latencies.push(now - sentAt.get(msg.frame_id));
      if (latencies.length > 60) latencies.shift();
      for (const k of sentAt.keys()) if (k <= msg.frame_id) sentAt.delete(k);
      inflight = Math.max(0, inflight - 1);
    } else if (mode === "source" && msg.server_ms !== undefined) {
      // A server source: the latency the server adds (waiting for the worker + processing).
      latencies.push(Number(msg.server_ms) + Number(msg.queue_ms || 0));
      if (latencies.length > 60) latencies.shift();
    }
    if (msg.server_ms !== undefined) serverMs = msg.server_ms;
    if (msg.dropped !== undefined) dropped = Number(msg.dropped) || 0;
    result = msg;
    for (const ev of msg.events || []) addEvent(ev);
    schedule();
  };

  const onMessage = async (msg, binary) => {
    if (binary) {
      try {
        const bmp = await createImageBitmap(binary instanceof Blob ? binary : new Blob([binary], { type: "image/jpeg" }));
        if (image && image.close) image.close();
        image = bmp;
        idle.hidden = true;
        schedule();
      } catch { /* not an image */ }
      return;
    }
    if (!msg) return;
    if (msg.type === "result") {
      idle.hidden = true;
      // A preview frame sent just before its result: show both together.
      const pf = pendingFrame;
      if (pf && pf.frameId === msg.frame_id) {
        pendingFrame = null;
        const img = await pf.decoded;
        if (img) { image = img; }
      }
      onResult(msg);
    }
    else if (msg.type === "ready") statusLine.textContent = `ready${msg.model ? ` · model ${typeof msg.model === "string" ? msg.model : msg.model.name || msg.model.id}` : ""}${msg.joint_set ? ` · ${msg.joint_set}` : ""}`;
    else if (msg.type === "error") ctrlErr.show(new Error(`server: ${msg.message}`));
    else if (msg.type === "frame" && msg.image) {
      // A preview frame carried inline as base64 (server sources with ?preview=1).
      const img = new Image();
      img.src = msg.image.startsWith("data:") ? msg.image : `data:image/jpeg;base64,${msg.image}`;
      pendingFrame = { frameId: msg.frame_id, decoded: img.decode().then(() => img, () => null) };
    } else if (msg.type === "status" || msg.type === "state") {
      statusLine.textContent = `source ${msg.state || ""}${msg.error ? `: ${msg.error}` : ""}${msg.message ? `: ${msg.message}` : ""}`;
      if (msg.state === "stopped") showBanner("The source is stopped: nothing is read or processed. Start it to go on.", "info");
      else showBanner("");
      loadSources();
    }
  };

  const resetStats = () => {
    result = null; image = null; latencies.length = 0; resultTimes.length = 0; sentAt.clear();
    dropped = 0; clientSkipped = 0; serverMs = null; inflight = 0;
    updateCounters(); schedule();
  };

  const disconnect = () => {
    if (sock) { sock.close(); sock = null; }
    clearInterval(sendTimer);
    sendTimer = null;
    if (camStream) { for (const t of camStream.getTracks()) t.stop(); camStream = null; }
    video.srcObject = null;
    video.hidden = true;
    showBanner("");
    idle.hidden = false;
    statusLine.textContent = "";
    peopleNow.textContent = "";
    resetStats();
  };

  // ---- server-side sources
  const sourceSelect = h("select", { "aria-label": "source", style: { minWidth: "140px", maxWidth: "220px" } });
  const sourceState = h("span");
  const previewBox = h("input", { type: "checkbox", checked: true, title: "also receive the source's frames (JPEG previews)" });
  let sources = [];
  const loadSources = async () => {
    try {
      sources = asList(await get("/api/sources"), "sources");
      const keep = sourceSelect.value || localStorage.getItem(SOURCE_KEY);
      clear(sourceSelect);
      if (!sources.length) sourceSelect.append(h("option", { value: "" }, "no sources yet — add one"));
      for (const s of sources) sourceSelect.append(h("option", { value: s.id, selected: String(s.id) === String(keep) }, `${s.name || s.uri || s.id} (${s.kind || "?"})`));
      showSourceState();
    } catch (e) { ctrlErr.show(e); }
  };
  // the source itself runs until it is stopped (Stop watching only closes this page's view of it)
  const runBtn = h("button", { class: "btn", "data-testid": "source-run", onclick: async () => {
    const s = sources.find((x) => String(x.id) === sourceSelect.value);
    if (!s) return;
    const stop = s.state !== "stopped" && s.state !== "failed";
    try {
      await post(`/api/sources/${encodeURIComponent(s.id)}/${stop ? "stop" : "start"}`);
      await loadSources();
    } catch (e) { ctrlErr.show(e); }
  } }, "Stop source");
  const showSourceState = () => {
    clear(sourceState);
    const s = sources.find((x) => String(x.id) === sourceSelect.value);
    if (s && s.state) sourceState.append(badge(s.state));
    if (s && s.error) sourceState.append(h("span", { class: "small", style: { color: "var(--bad)" } }, ` ${s.error}`));
    if (s) {
      const settings = [s.gestures ? `gestures ${s.gestures.join(", ")}` : null, s.min_probability ? `p ≥ ${s.min_probability}` : null,
        s.refractory_s ? `refractory ${s.refractory_s} s` : null].filter(Boolean).join(" · ");
      if (settings) sourceState.append(h("span", { class: "small muted" }, ` ${settings}`));
    }
    runBtn.hidden = !s;
    const stopped = s && (s.state === "stopped" || s.state === "failed");
    runBtn.textContent = stopped ? "▶ Start source" : "■ Stop source";
    runBtn.title = stopped ? "start reading and processing this source again (a file from its start)"
      : `stop reading and processing this source on the server (${s ? s.viewers : 0} viewer${s && s.viewers === 1 ? "" : "s"}); start it again later`;
  };
  sourceSelect.addEventListener("change", showSourceState);
  const watch = () => {
    const id = sourceSelect.value;
    if (!id) { ctrlErr.show(new Error("Add a source first (file path, camera index or stream URL).")); return; }
    ctrlErr.clear();
    disconnect();
    localStorage.setItem(SOURCE_KEY, id);
    idle.hidden = true;
    sock = new LiveSocket(() => wsUrl(`/ws/sources/${encodeURIComponent(id)}${previewBox.checked ? "?preview=1" : ""}`), { onMessage, onStatus });
  };

  const addForm = () => {
    const kind = selectOf([["file", "video file (server path)"], ["webcam", "camera index"], ["url", "RTSP / HTTP URL"]], "file");
    const uri = h("input", { type: "text", placeholder: "/path/to/video.mp4", style: { width: "260px" } });
    const name = h("input", { type: "text", placeholder: "name (optional)", style: { width: "140px" } });
    const loop = h("input", { type: "checkbox", checked: true });
    // the source's gesture settings: which gestures, how sure, how often per person
    const gestureBox = h("div", { class: "row small", "data-testid": "source-gestures" }, h("span", { class: "muted" }, "gestures:"));
    const srcMinP = h("input", { type: "number", min: 0, max: 1, step: 0.05, value: 0, style: { width: "70px" }, "aria-label": "source minimum probability" });
    const srcRefractory = h("input", { type: "number", min: 0, max: 3600, step: 0.5, value: 0, style: { width: "70px" }, "aria-label": "source refractory seconds",
      title: "no second event of one gesture for one person within this many seconds (0: off)" });
    const gestureTicks = [];
    get("/api/models").then((d) => {
      const active = asList(d, "models").find((m) => m.active);
      for (const l of (active ? active.labels : []).filter((x) => x !== "neutral")) {
        const cb = h("input", { type: "checkbox", checked: true, value: l, "aria-label": `gesture ${l}` });
        gestureTicks.push(cb);
        gestureBox.append(h("label", { class: "row small" }, cb, l));
      }
      if (!active) gestureBox.append(h("span", { class: "muted" }, "no active model"));
    }).catch(() => {});
    const err = errorSlot();
    kind.addEventListener("change", () => { uri.placeholder = { file: "/path/to/video.mp4", webcam: "0", url: "rtsp://camera/stream" }[kind.value]; });
    const box = h("div", { class: "panel", style: { marginTop: "10px" } }, h("h2", {}, "Add a server-side source"),
      h("div", { class: "row" }, kind, uri, name, h("label", { class: "row small" }, loop, "loop"),
        h("button", { class: "btn primary", onclick: async () => {
          err.clear();
          try {
            const body = { kind: kind.value, uri: uri.value.trim(), loop: loop.checked,
              min_probability: Number(srcMinP.value) || 0, refractory_s: Number(srcRefractory.value) || 0 };
            if (name.value.trim()) body.name = name.value.trim();
            const picked = gestureTicks.filter((c) => c.checked).map((c) => c.value);
            if (gestureTicks.length && picked.length < gestureTicks.length) body.gestures = picked;
            const s = await post("/api/sources", body);
            await loadSources();
            if (s && s.id !== undefined) sourceSelect.value = String(s.id);
            showSourceState();
            box.remove();
            watch();
          } catch (e) { err.show(e); }
        } }, "Add and watch"),
        h("button", { class: "btn", onclick: () => box.remove() }, "Cancel")),
      h("div", { class: "row", style: { marginTop: "8px" } }, gestureBox),
      h("div", { class: "row small", style: { marginTop: "6px" } }, h("label", { class: "row small" }, "min probability", srcMinP),
        h("label", { class: "row small" }, "refractory (s)", srcRefractory)), err);
    return box;
  };

  // ---- webcam through /ws/stream
  const fpsSel = selectOf([[5, "5 fps"], [10, "10 fps"], [15, "15 fps"], [30, "30 fps"]], 15, { "aria-label": "frames per second sent" });
  const sizeSel = selectOf([[320, "320 px"], [480, "480 px"], [640, "640 px"]], 640, { "aria-label": "width of frames sent" });
  const grab = h("canvas", { hidden: true });
  const startWebcam = async () => {
    ctrlErr.clear();
    disconnect();
    if (!navigator.mediaDevices || !navigator.mediaDevices.getUserMedia) {
      ctrlErr.show(new Error("This browser gives no camera access here (it needs https:// or localhost)."));
      return;
    }
    try {
      camStream = await navigator.mediaDevices.getUserMedia({ video: { width: { ideal: 640 }, height: { ideal: 480 } }, audio: false });
    } catch (e) {
      ctrlErr.show(new Error(`Camera unavailable: ${e.message || e.name}`));
      return;
    }
    video.srcObject = camStream;
    video.hidden = false;
    idle.hidden = true;
    await video.play().catch(() => {});
    sock = new LiveSocket(() => wsUrl("/ws/stream"), {
      binaryType: "arraybuffer",
      onStatus,
      onMessage,
      onOpen: () => {
        inflight = 0;
        const hello = { type: "hello" };
        const mp = minProb.value.trim() === "" ? NaN : Number(minProb.value);
        if (Number.isFinite(mp)) hello.min_probability = Math.max(0, Math.min(1, mp));
        const rs = refractory.value.trim() === "" ? NaN : Number(refractory.value);
        if (Number.isFinite(rs) && rs > 0) hello.refractory_s = rs;
        sock.send(JSON.stringify(hello));
      },
    });
    const period = 1000 / Number(fpsSel.value);
    sendTimer = setInterval(sendFrame, period);
  };
  let encoding = false;
  const sendFrame = () => {
    if (!sock || !sock.open || !video.videoWidth) return;
    // Latest frame wins on the server too; here never queue more than two frames in flight.
    if (encoding || inflight >= 2 || sock.buffered > 512 * 1024) { clientSkipped += 1; return; }
    const wmax = Number(sizeSel.value);
    const scale = Math.min(1, wmax / video.videoWidth);
    grab.width = Math.round(video.videoWidth * scale);
    grab.height = Math.round(video.videoHeight * scale);
    grab.getContext("2d").drawImage(video, 0, 0, grab.width, grab.height);
    encoding = true;
    grab.toBlob((blob) => {
      encoding = false;
      if (!blob || !sock || !sock.open) return;
      const id = ++frameId;
      const ts = Date.now() / 1000;
      sentAt.set(id, performance.now());
      if (sentAt.size > 100) sentAt.delete(sentAt.keys().next().value);
      inflight += 1;
      sock.send(JSON.stringify({ type: "frame", frame_id: id, timestamp: ts }));
      sock.send(blob);
    }, "image/jpeg", 0.75);
  };
  // webcam video frames need redrawing of the overlay when the video size changes
  video.addEventListener("loadedmetadata", schedule);

  // ---- mode switching
  const renderControls = () => {
    clear(modeTabs);
    for (const [m, label] of [["source", "Server source"], ["webcam", "Webcam"]]) {
      modeTabs.append(h("button", { class: mode === m ? "on" : "", role: "tab", "aria-selected": String(mode === m), onclick: () => {
        if (mode === m) return;
        mode = m;
        localStorage.setItem(MODE_KEY, m);
        disconnect();
        renderControls();
      } }, label));
    }
    clear(controls);
    if (mode === "source") {
      controls.append(sourceSelect, sourceState,
        h("label", { class: "row small", title: "show the source's picture under the skeletons" }, previewBox, "video"),
        h("button", { class: "btn primary", onclick: watch }, "Watch"),
        h("button", { class: "btn", onclick: disconnect, title: "close this page's view; the source goes on" }, "Stop watching"),
        runBtn,
        h("button", { class: "btn", title: "Add a server-side source", onclick: () => {
          if (!root.querySelector(".add-source")) { const f = addForm(); f.classList.add("add-source"); stage.parentElement.after(f); }
        } }, "+ Source"),
        h("button", { class: "btn danger icon", title: "Delete the selected source", onclick: async () => {
          const id = sourceSelect.value;
          if (!id || !confirm("Delete this server-side source?")) return;
          try { disconnect(); await del(`/api/sources/${encodeURIComponent(id)}`); await loadSources(); } catch (e) { ctrlErr.show(e); }
        } }, "✕"));
      loadSources();
    } else {
      controls.append(fpsSel, sizeSel, h("label", { class: "row small" }, "min p", minProb), h("label", { class: "row small" }, "refractory s", refractory),
        h("button", { class: "btn primary", onclick: startWebcam }, "Start webcam"),
        h("button", { class: "btn", onclick: disconnect }, "Stop"));
    }
  };
  renderControls();
  // The event log's latest entries (every stream and source) under the live ones.
  get("/api/events?limit=15").then((evs) => {
    if (stopped) return;
    const list = asList(evs, "events");
    if (!list.length) return;
    feed.append(h("li", { class: "feed-sep small muted" }, "earlier, from the event log"));
    for (const ev of list) addEvent(ev, true);   // newest first, below anything live
  }).catch(() => {});
  const srcPoll = setInterval(() => { if (mode === "source" && !stopped && document.activeElement !== sourceSelect) loadSources(); }, 2500);

  return () => {
    stopped = true;
    clearInterval(counterTimer);
    clearInterval(srcPoll);
    ro.disconnect();
    disconnect();
    if (raf) cancelAnimationFrame(raf);
  };
}
