// Clips: drag-and-drop upload with progress, the list with extraction state, a player with skeletons.
import { asList, del, get, mediaUrl, uploadFile } from "../api.js";
import { Player } from "../player.js";
import { badge, clear, errorSlot, fileSize, fmtDate, h, progressBar, toast } from "../ui.js";

export const title = "Clips";

// A <video> element cannot send the token: it plays a signed, expiring link the server hands out.
export function videoUrl(id) {
  return mediaUrl(`/api/clips/${encodeURIComponent(id)}/video-link`);
}

export async function loadClipData(id) {
  const [clip, seq] = await Promise.all([
    get(`/api/clips/${encodeURIComponent(id)}`),
    get(`/api/clips/${encodeURIComponent(id)}/skeletons`),
  ]);
  return { clip, seq };
}

const BUSY = new Set(["pending", "extracting", "queued", "running"]);

export async function mount(root, params) {
  let selectedId = params[0] || null;
  let stopped = false;
  let pollTimer = null;
  let player = null;

  const fileInput = h("input", { type: "file", multiple: true, hidden: true,
    accept: "video/*,.json,.skeleton,.txt,.zip,application/json" });
  const drop = h("div", { class: "dropzone", tabindex: "0", role: "button",
    "aria-label": "Upload clips: drop files here or click to choose" },
  h("div", { style: { fontSize: "15px", fontWeight: 600 } }, "Drop videos or skeleton files here"),
  h("div", { class: "small" }, "or click to choose — several at once; MP4/AVI/WebM, skeleton-sequence JSON, NTU .skeleton, MSR .txt"));
  const uploads = h("ul", { class: "uploads" });
  const listErr = errorSlot();
  const tbody = h("tbody");
  const table = h("table", { class: "clips-table" },
    h("thead", {}, h("tr", {}, h("th", {}, "Clip"), h("th", { style: { width: "92px" } }, "State"), h("th", { class: "num", style: { width: "58px" } }, "Frames"), h("th", { style: { width: "44px" } }, ""))),
    tbody);
  const detail = h("div", { class: "panel clip-detail" });
  const filter = h("input", { type: "search", placeholder: "filter by name", "aria-label": "filter clips", style: { width: "140px" } });
  filter.addEventListener("input", () => renderList());

  root.append(h("div", { class: "grid side-left" },
    h("div", {},
      h("div", { class: "panel" }, h("h2", {}, "Upload"), drop, fileInput, uploads),
      h("div", { class: "panel" }, h("div", { class: "row" }, h("h2", { style: { margin: 0 } }, "Clips"), h("span", { class: "spacer" }), filter,
        h("button", { class: "btn", onclick: () => refresh() }, "Refresh")), listErr, h("div", { class: "table-wrap" }, table))),
    detail));

  // ---- upload
  const startUploads = (files) => {
    for (const file of files) {
      const bar = progressBar(0);
      const state = h("span", { class: "small muted" }, "uploading…");
      const err = errorSlot();
      err.classList.add("err");
      const li = h("li", {}, h("span", { class: "clip-name", title: file.name }, `${file.name} `, h("span", { class: "muted small" }, fileSize(file.size))), bar, state, err);
      uploads.prepend(li);
      uploadFile("/api/clips", file, { onProgress: (p) => { bar.set(p); state.textContent = `${Math.round(p * 100)} %`; } })
        .then((resp) => {
          bar.set(1);
          state.textContent = "uploaded";
          state.className = "small";
          const clip = resp && (resp.clip || resp);
          toast(`Uploaded ${file.name}; extracting skeletons`, "ok");
          refresh();
          if (!selectedId && clip && clip.id !== undefined && location.hash.startsWith("#/clips")) location.hash = `#/clips/${clip.id}`;
        })
        .catch((e) => { state.textContent = "failed"; bar.set(0); err.show(e); });
    }
  };
  drop.addEventListener("click", () => fileInput.click());
  drop.addEventListener("keydown", (e) => { if (e.key === "Enter" || e.key === " ") { e.preventDefault(); fileInput.click(); } });
  fileInput.addEventListener("change", () => { startUploads([...fileInput.files]); fileInput.value = ""; });
  for (const ev of ["dragenter", "dragover"]) drop.addEventListener(ev, (e) => { e.preventDefault(); drop.classList.add("over"); });
  for (const ev of ["dragleave", "drop"]) drop.addEventListener(ev, (e) => { e.preventDefault(); drop.classList.remove("over"); });
  drop.addEventListener("drop", (e) => { if (e.dataTransfer?.files?.length) startUploads([...e.dataTransfer.files]); });

  // ---- list
  let clips = [];
  const renderList = () => {
    clear(tbody);
    const q = filter.value.trim().toLowerCase();
    const shown = q ? clips.filter((c) => String(c.name || "").toLowerCase().includes(q)) : clips;
    if (q && !shown.length) tbody.append(h("tr", {}, h("td", { colspan: 4, class: "muted" }, "No clip matches.")));
    if (!clips.length) tbody.append(h("tr", {}, h("td", { colspan: 4, class: "muted" }, "No clips yet — upload one above.")));
    for (const c of shown) {
      const busy = BUSY.has(c.state);
      const stateCell = h("td", {}, badge(c.state));
      if (busy) {
        const bar = progressBar(c.progress || 0);
        if (!c.progress) bar.set(0, c.state === "pending");
        stateCell.append(h("div", { style: { marginTop: "4px" } }, bar), h("div", { class: "small muted" }, `${Math.round((c.progress || 0) * 100)} %`));
      }
      if (c.state === "failed" && c.error) stateCell.append(h("div", { class: "msg error small" }, c.error));
      const rowErr = errorSlot();
      const tr = h("tr", { class: `clickable${String(c.id) === String(selectedId) ? " selected" : ""}`, dataset: { clipId: c.id },
        onclick: (e) => { if (!e.target.closest("button")) location.hash = `#/clips/${c.id}`; } },
      h("td", {}, h("div", { class: "clip-name", title: c.name }, c.name || `clip ${c.id}`),
        h("div", { class: "small muted" }, [c.kind, Array.isArray(c.tracks) && c.state === "ready" ? `${c.tracks.length} track${c.tracks.length === 1 ? "" : "s"}` : null,
          c.segments ? `${c.segments} labelled` : null, fmtDate(c.created_at)].filter(Boolean).join(" · "))),
      stateCell,
      h("td", { class: "num" }, c.frames ?? "–"),
      h("td", {}, h("button", { class: "btn danger icon", title: `Delete ${c.name}`, onclick: async () => {
        if (!confirm(`Delete clip “${c.name}” and its labels?`)) return;
        try { await del(`/api/clips/${encodeURIComponent(c.id)}`); toast(`Deleted ${c.name}`); if (String(c.id) === String(selectedId)) location.hash = "#/clips"; refresh(); }
        catch (e2) { rowErr.show(e2); }
      } }, "✕"), rowErr));
      tbody.append(tr);
    }
  };

  let lastSelectedState = null;
  const refresh = async () => {
    clearTimeout(pollTimer);
    try {
      clips = asList(await get("/api/clips"), "clips");
      listErr.clear();
      renderList();
      const sel = clips.find((c) => String(c.id) === String(selectedId));
      if (sel && detailBar && BUSY.has(sel.state)) detailBar.set(sel.progress || 0, sel.state === "pending");
      if (sel && lastSelectedState !== null && lastSelectedState !== sel.state) showDetail();
      if (sel) lastSelectedState = sel.state;
    } catch (e) {
      listErr.show(e);
    }
    if (!stopped) pollTimer = setTimeout(refresh, clips.some((c) => BUSY.has(c.state)) ? 1000 : 5000);
  };

  // ---- detail / player
  let detailGen = 0;
  let detailBar = null;
  const showDetail = async () => {
    const gen = ++detailGen;
    const stale = () => stopped || gen !== detailGen;
    if (player) { player.destroy(); player = null; }
    detailBar = null;
    clear(detail);
    if (!selectedId) {
      detail.append(h("h2", {}, "Player"), h("p", { class: "muted" }, "Pick a clip from the list to play it with its skeletons drawn over the video."));
      return;
    }
    const err = errorSlot();
    detail.append(h("div", { class: "muted" }, "Loading clip…"), err);
    let clip;
    try { clip = await get(`/api/clips/${encodeURIComponent(selectedId)}`); }
    catch (e) { if (stale()) return; clear(detail); detail.append(h("h2", {}, "Player"), err); err.show(e); return; }
    if (stale()) return;
    lastSelectedState = clip.state;
    const header = h("div", { class: "row" }, h("h2", { style: { margin: 0 } }, clip.name || `clip ${clip.id}`), badge(clip.state),
      h("span", { class: "spacer" }),
      clip.state === "ready" ? h("a", { class: "btn primary", href: `#/label/${clip.id}` }, "Label this clip →") : null);
    const info = h("div", { class: "small muted", style: { margin: "6px 0 10px" } },
      [clip.width && `${clip.width}×${clip.height}`, clip.fps && `${Number(clip.fps).toFixed(1)} fps`, clip.frames && `${clip.frames} frames`,
        clip.joint_set, clip.state === "ready" && Array.isArray(clip.tracks) && `${clip.tracks.length} track${clip.tracks.length === 1 ? "" : "s"}`].filter(Boolean).join(" · "));
    clear(detail);
    detail.append(header, info);
    if (clip.state !== "ready") {
      const bar = progressBar(clip.progress || 0);
      if (clip.state === "pending") bar.set(0, true);
      detailBar = bar;
      detail.append(clip.state === "failed"
        ? h("div", { class: "msg error" }, `Extraction failed: ${clip.error || "unknown error"}`)
        : h("div", {}, h("p", { class: "muted" }, "Skeletons are being extracted; the player opens when they are ready."), bar));
      return;
    }
    try {
      const seq = await get(`/api/clips/${encodeURIComponent(selectedId)}/skeletons`);
      if (stale()) return;
      const src = clip.has_video ? await videoUrl(clip.id).catch(() => null) : null;
      if (stale()) return;
      player = new Player({ clip, seq, videoUrl: src });
      // the clip's labels next to the track ids
      player.labelsAt = (f) => {
        const out = {};
        for (const sg of seq.segments || []) if (f >= sg.start && f < sg.end) out[sg.track] = sg.label;
        return out;
      };
      detail.append(player.root);
      const tracks = (seq.tracks || []).map((t) => `#${t.id}: frames ${t.start}–${t.start + t.keypoints.length - 1}`);
      detail.append(h("div", { class: "small muted", style: { marginTop: "8px" } }, tracks.length ? `Tracks — ${tracks.join(" · ")}` : "No people were found in this clip."));
    } catch (e) {
      if (stale()) return;
      detail.append(err);
      err.show(e);
    }
  };

  const onKey = (e) => {
    if (!player || e.target.closest("input, select, textarea")) return;
    if (e.key === " ") { e.preventDefault(); player.toggle(); }
    else if (e.key === "ArrowLeft") { e.preventDefault(); player.step(e.shiftKey ? -10 : -1); }
    else if (e.key === "ArrowRight") { e.preventDefault(); player.step(e.shiftKey ? 10 : 1); }
  };
  document.addEventListener("keydown", onKey);

  refresh();
  showDetail();
  return {
    update: (p) => {
      selectedId = p[0] || null;
      lastSelectedState = null;
      renderList();
      showDetail();
    },
    cleanup: () => {
      stopped = true;
      clearTimeout(pollTimer);
      document.removeEventListener("keydown", onKey);
      if (player) player.destroy();
    },
  };
}
