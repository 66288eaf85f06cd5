// Labelling: the clip player with a timeline under it, one lane per track. Drag on a lane to create
// a segment, drag its edges to adjust, drag its body to move it; keyboard shortcuts; autosave.
import { asList, get, getToken, put } from "../api.js";
import { Player } from "../player.js";
import { clear, debounce, errorSlot, h, labelColour, toast, trackColour, VOCABULARY } from "../ui.js";
import { loadClipData, videoUrl } from "./clips.js";

export const title = "Labelling";

const DRAFT_KEY = (id) => `gesturelets.labels.draft.${id}`;
const LAST_CLIP_KEY = "gesturelets.labels.lastClip";
let uidCounter = 1;

function norm(segments) {
  return segments.map((s) => ({ track: Number(s.track), label: String(s.label), start: Math.round(s.start), end: Math.round(s.end) }))
    .sort((a, b) => a.track - b.track || a.start - b.start || a.end - b.end || a.label.localeCompare(b.label));
}
const same = (a, b) => JSON.stringify(norm(a)) === JSON.stringify(norm(b));

async function chooser(root) {
  const err = errorSlot();
  const list = h("div", { class: "stack" });
  root.append(h("div", { class: "panel" }, h("h2", {}, "Pick a clip to label"), err, list));
  try {
    const clips = asList(await get("/api/clips"), "clips");
    const ready = clips.filter((c) => c.state === "ready");
    if (!ready.length) {
      list.append(h("p", { class: "muted" }, "No clip is ready yet. ", h("a", { href: "#/clips" }, "Upload one on the Clips page"), "."));
    }
    const last = localStorage.getItem(LAST_CLIP_KEY);
    for (const c of ready) {
      list.append(h("a", { class: "btn", style: { display: "block", textAlign: "left" }, href: `#/label/${c.id}` },
        h("b", {}, c.name || `clip ${c.id}`), String(c.id) === last ? "  (last labelled)" : "",
        h("span", { class: "muted small" }, `  ${c.frames ?? "?"} frames · ${Array.isArray(c.tracks) ? c.tracks.length : "?"} tracks`)));
    }
  } catch (e) { err.show(e); }
}

export async function mount(root, params) {
  const clipId = params[0];
  if (!clipId) { await chooser(root); return null; }

  const loadErr = errorSlot();
  root.append(h("div", { class: "muted" }, "Loading clip…"), loadErr);
  let clip, seq, serverSegs;
  try {
    ({ clip, seq } = await loadClipData(clipId));
    const lab = await get(`/api/clips/${encodeURIComponent(clipId)}/labels`);
    serverSegs = asList(lab, "segments");
  } catch (e) {
    clear(root);
    root.append(h("div", { class: "panel" }, h("h2", {}, "Labelling"), loadErr, h("a", { href: "#/label" }, "← pick another clip")));
    loadErr.show(e);
    return null;
  }
  clear(root);
  localStorage.setItem(LAST_CLIP_KEY, String(clip.id));

  // ---- state
  let segments = serverSegs.map((s) => ({ ...s, uid: uidCounter++ }));
  let selected = null; // uid
  let currentLabel = VOCABULARY[0];
  let markStart = null;
  const trackIds = (clip.tracks && clip.tracks.length ? clip.tracks.map((t) => t.id) : (seq.tracks || []).map((t) => t.id));
  const trackRange = {};
  for (const t of seq.tracks || []) trackRange[t.id] = [t.start, t.start + t.keypoints.length];
  for (const t of clip.tracks || []) if (!trackRange[t.id] && t.end !== undefined) trackRange[t.id] = [t.start, t.end];
  let activeTrack = trackIds.length ? trackIds[0] : 0;

  const src = clip.has_video ? await videoUrl(clip.id).catch(() => null) : null;
  const player = new Player({ clip, seq, videoUrl: src, onFrame: () => updatePlayhead() });
  const N = player.frames;
  player.labelsAt = (f) => {
    const out = {};
    for (const s of segments) if (f >= s.start && f < s.end) out[s.track] = s.label;
    return out;
  };

  // ---- save state + autosave
  const saveState = h("span", { class: "save-state saved", role: "status", "aria-live": "polite", "data-testid": "save-state" }, "saved");
  const saveErr = errorSlot();
  const retryBtn = h("button", { class: "btn", hidden: true, onclick: () => save() }, "Retry");
  let saving = false;
  let dirty = false;
  let lastSaved = norm(serverSegs);
  const setSave = (kind, text) => { saveState.className = `save-state ${kind}`; saveState.textContent = text; };
  const body = () => ({ segments: norm(segments) });
  const save = async () => {
    if (saving) { dirty = true; return; }
    const payload = body();
    if (JSON.stringify(payload.segments) === JSON.stringify(lastSaved)) {
      localStorage.removeItem(DRAFT_KEY(clip.id));
      setSave("saved", "saved");
      return;
    }
    saving = true;
    dirty = false;
    setSave("saving", "saving…");
    retryBtn.hidden = true;
    try {
      await put(`/api/clips/${encodeURIComponent(clip.id)}/labels`, payload);
      lastSaved = payload.segments;
      if (saveErr.classList.contains("error")) saveErr.clear();
      if (!dirty && same(segments, payload.segments)) {
        localStorage.removeItem(DRAFT_KEY(clip.id));
        setSave("saved", "saved");
      }
    } catch (e) {
      setSave("error", "error — not saved");
      saveErr.show(e);
      retryBtn.hidden = false;
      dirty = false;
    } finally {
      saving = false;
    }
    if (dirty) save();
  };
  const autosave = debounce(save, 400);
  const changed = () => {
    try { localStorage.setItem(DRAFT_KEY(clip.id), JSON.stringify({ segments: norm(segments), at: Date.now() })); } catch { /* full */ }
    setSave("saving", "saving…");
    autosave();
    render();
  };
  const onUnload = () => {
    if (JSON.stringify(norm(segments)) === JSON.stringify(lastSaved)) return;
    const headers = { "Content-Type": "application/json" };
    if (getToken()) headers.Authorization = `Bearer ${getToken()}`;
    try { fetch(`/api/clips/${encodeURIComponent(clip.id)}/labels`, { method: "PUT", headers, body: JSON.stringify(body()), keepalive: true }); } catch { /* draft kept */ }
  };
  window.addEventListener("beforeunload", onUnload);

  // A draft left in this browser (a save that never reached the server) wins over the server copy.
  try {
    const draft = JSON.parse(localStorage.getItem(DRAFT_KEY(clip.id)) || "null");
    if (draft && Array.isArray(draft.segments) && !same(draft.segments, serverSegs)) {
      segments = draft.segments.map((s) => ({ ...s, uid: uidCounter++ }));
      saveErr.show(new Error("Restored label changes from this browser that had not reached the server; saving them now."), "info");
      setTimeout(() => { if (saveErr.classList.contains("info")) saveErr.clear(); }, 10000);
      setTimeout(save, 0);
    } else if (draft) localStorage.removeItem(DRAFT_KEY(clip.id));
  } catch { localStorage.removeItem(DRAFT_KEY(clip.id)); }

  // ---- segment helpers
  const segOf = (uid) => segments.find((s) => s.uid === uid);
  // The free frames around `at` on a track: inside the frames where the person is tracked, between
  // its other segments (the server rejects segments outside a track or overlapping on one track).
  const neighbours = (track, exceptUid, at) => {
    const cover = trackRange[track] || [0, N];
    let lo = cover[0];
    let hi = cover[1];
    at = Math.max(lo, Math.min(hi - 1, at));
    for (const s of segments) {
      if (s.track !== track || s.uid === exceptUid) continue;
      if (s.end <= at) lo = Math.max(lo, s.end);
      else if (s.start > at) hi = Math.min(hi, s.start);
      else return null; // at lies inside another segment
    }
    return [lo, hi];
  };
  const addSegment = (track, a, b, label = currentLabel) => {
    const lo = Math.min(a, b);
    const gap = neighbours(track, null, lo);
    const cover = trackRange[track];
    const refuse = () => {
      toast(cover ? `Track ${track} is tracked in frames ${cover[0]}–${cover[1] - 1} only, and segments of one track cannot overlap.` : "Segments of one track cannot overlap.", "error");
      return null;
    };
    if (!gap) return refuse();
    const start = Math.max(gap[0], lo);
    const end = Math.min(gap[1], Math.max(a, b) + 1);
    if (end <= start) return refuse();
    const s = { uid: uidCounter++, track, label, start, end };
    segments.push(s);
    selected = s.uid;
    activeTrack = track;
    changed();
    return s;
  };
  const setLabel = (label) => {
    label = String(label).trim();
    if (!label) return;
    currentLabel = label;
    const s = segOf(selected);
    if (s && s.label !== label) { s.label = label; changed(); } else render();
  };
  const removeSelected = () => {
    const i = segments.findIndex((s) => s.uid === selected);
    if (i < 0) return;
    segments.splice(i, 1);
    selected = null;
    changed();
  };
  const setEdge = (s, which, f) => {
    const gap = neighbours(s.track, s.uid, s.start) || [0, N];
    if (which === "start") s.start = Math.max(gap[0], Math.min(f, s.end - 1));
    else s.end = Math.min(gap[1], Math.max(f, s.start + 1));
  };

  // ---- layout
  const labelInput = h("input", { type: "text", list: "label-vocab", placeholder: "type a label…", "aria-label": "label", style: { width: "150px" } });
  const vocabList = h("datalist", { id: "label-vocab" });
  const labelButtons = h("div", { class: "labels-bar" });
  const selInfo = h("div", { class: "small" });
  const deleteBtn = h("button", { class: "btn danger", onclick: () => removeSelected() }, "Delete segment");
  // the keyboard's [ and ] as buttons, for touch screens (the Pepper tablet)
  const startBtn = h("button", { class: "btn", title: "start at the current frame ([)" }, "[ start here");
  const endBtn = h("button", { class: "btn", title: "end at the current frame (])" }, "end here ]");
  const segTbody = h("tbody");
  // fully labelled: the clip's time outside its segments holds no gesture, so training and
  // evaluation take it as negative (other motion, idling, other people)
  const fullBox = h("input", { type: "checkbox", checked: !!clip.fully_labelled, "aria-label": "fully labelled" });
  const fullErr = errorSlot();
  fullBox.addEventListener("change", async () => {
    const want = fullBox.checked;
    fullBox.disabled = true;
    try {
      const r = await put(`/api/clips/${encodeURIComponent(clip.id)}/fully-labelled`, { fully_labelled: want });
      fullBox.checked = !!r.fully_labelled;
      fullErr.clear();
    } catch (e) {
      fullBox.checked = !want;
      fullErr.show(e);
    } finally {
      fullBox.disabled = false;
    }
  });
  const timeline = h("div", { class: "timeline", "data-testid": "timeline" });

  labelInput.addEventListener("keydown", (e) => {
    if (e.key === "Enter") { e.preventDefault(); setLabel(labelInput.value); labelInput.value = ""; labelInput.blur(); }
    if (e.key === "Escape") { labelInput.value = ""; labelInput.blur(); }
  });
  labelInput.addEventListener("change", () => { if (labelInput.value.trim()) { setLabel(labelInput.value); labelInput.value = ""; } });

  const clipSelect = h("select", { "aria-label": "clip", onchange: () => { location.hash = `#/label/${clipSelect.value}`; } },
    h("option", { value: clip.id }, clip.name || `clip ${clip.id}`));
  get("/api/clips").then((d) => {
    for (const c of asList(d, "clips")) if (c.state === "ready" && String(c.id) !== String(clip.id)) clipSelect.append(h("option", { value: c.id }, c.name || `clip ${c.id}`));
  }).catch(() => {});

  root.append(
    h("div", { class: "row", style: { marginBottom: "10px" } }, h("h1", { style: { margin: 0 } }, "Labelling"), clipSelect,
      h("span", { class: "spacer" }), saveState, retryBtn),
    saveErr,
    h("div", { class: "grid side-right" },
      h("div", { class: "panel" }, player.root, h("div", { style: { marginTop: "10px" } }, timeline)),
      h("div", {},
        h("div", { class: "panel" },
          h("h2", {}, "Label"), labelButtons, h("div", { class: "row", style: { marginTop: "8px" } }, labelInput, vocabList),
          h("div", { style: { marginTop: "10px" } }, selInfo), h("div", { class: "row", style: { marginTop: "8px" } }, startBtn, endBtn, deleteBtn)),
        h("div", { class: "panel" }, h("h2", {}, "Segments"),
          h("label", { class: "small", title: "Every gesture in this clip has its segment: the rest of its time counts as negative in training and evaluation" },
            fullBox, " fully labelled (time without a segment is no gesture)"), fullErr,
          h("div", { class: "table-wrap", style: { maxHeight: "220px" } }, h("table", { class: "seg-list" },
            h("thead", {}, h("tr", {}, h("th", {}, "label"), h("th", {}, "track"), h("th", { class: "num" }, "start"), h("th", { class: "num" }, "end"))), segTbody))),
        h("div", { class: "panel keys" },
          h("div", {}, h("kbd", {}, "drag"), " on a lane: new segment · drag its edges: adjust · drag it: move"),
          h("div", {}, h("kbd", {}, "space"), " play/pause  ", h("kbd", {}, "←"), h("kbd", {}, "→"), " frame (", h("kbd", {}, "shift"), " ×10)"),
          h("div", {}, h("kbd", {}, "["), h("kbd", {}, "]"), " set start / end (no selection: mark, then create)"),
          h("div", {}, h("kbd", {}, "1"), "–", h("kbd", {}, "6"), " label  ", h("kbd", {}, "Delete"), " remove  ", h("kbd", {}, "Esc"), " deselect  ", h("kbd", {}, "↑"), h("kbd", {}, "↓"), " track  ", h("kbd", {}, "Home"), h("kbd", {}, "End"), " first / last frame")))));

  // ---- timeline
  const pct = (f) => `${(f / N) * 100}%`;
  const playheads = [];
  const frameAt = (bodyEl, clientX) => {
    const r = bodyEl.getBoundingClientRect();
    return Math.max(0, Math.min(N - 1, Math.floor(((clientX - r.left) / r.width) * N)));
  };
  const updatePlayhead = () => {
    for (const p of playheads) p.style.left = pct(player.frame + 0.5);
    renderSelInfo();
  };

  let laneScroll = 0;
  const render = () => {
    clear(timeline);
    playheads.length = 0;
    // ruler
    const rulerBody = h("div", { class: "tl-body" });
    const step = [1, 2, 5, 10, 25, 50, 100, 250, 500, 1000, 2500, 5000].find((s) => N / s <= 12) || 10000;
    for (let f = 0; f < N; f += step) rulerBody.append(h("div", { class: "tl-tick", style: { left: pct(f) } }, String(f)));
    const ph = h("div", { class: "tl-playhead" });
    playheads.push(ph);
    rulerBody.append(ph);
    rulerBody.addEventListener("pointerdown", (e) => {
      rulerBody.setPointerCapture(e.pointerId);
      player.seek(frameAt(rulerBody, e.clientX));
      const mv = (ev) => player.seek(frameAt(rulerBody, ev.clientX));
      rulerBody.addEventListener("pointermove", mv);
      rulerBody.addEventListener("pointerup", () => rulerBody.removeEventListener("pointermove", mv), { once: true });
    });
    timeline.append(h("div", { class: "tl-ruler" }, h("div", { class: "tl-head muted" }, "frame"), rulerBody));
    const lanesBox = h("div", { class: "tl-lanes" });
    timeline.append(lanesBox);
    root.style.setProperty("--tl-h", `${Math.min(Math.max(trackIds.length, 1), 5) * 40 + 26}px`);
    if (!trackIds.length) timeline.append(h("div", { class: "muted small", style: { padding: "10px" } }, "No tracks in this clip: nothing to label."));
    for (const tid of trackIds) {
      const lb = h("div", { class: "tl-body", dataset: { track: tid } });
      const range = trackRange[tid];
      if (range) lb.append(h("div", { class: "tl-cover", title: "frames where this person is tracked", style: { left: pct(range[0]), width: pct(range[1] - range[0]) } }));
      for (const s of segments.filter((x) => x.track === tid)) {
        const el = h("div", { class: `tl-seg${s.uid === selected ? " selected" : ""}`, dataset: { uid: s.uid, label: s.label },
          title: `${s.label}: frames ${s.start}–${s.end - 1}`, style: { left: pct(s.start), width: pct(s.end - s.start), background: labelColour(s.label) } },
        h("div", { class: "edge l", dataset: { edge: "start" } }), s.label, h("div", { class: "edge r", dataset: { edge: "end" } }));
        lb.append(el);
      }
      if (markStart !== null && tid === activeTrack) lb.append(h("div", { class: "tl-mark", style: { left: pct(markStart) } }));
      const p = h("div", { class: "tl-playhead" });
      playheads.push(p);
      lb.append(p);
      lb.addEventListener("pointerdown", (e) => onLanePointer(e, lb, tid));
      const lane = h("div", { class: `tl-lane${tid === activeTrack ? " active" : ""}` },
        h("div", { class: "tl-head", onclick: () => { activeTrack = tid; render(); } }, h("span", { class: "sw", style: { background: trackColour(tid) } }), `track ${tid}`),
        lb);
      lanesBox.append(lane);
    }
    lanesBox.scrollTop = laneScroll;
    const act = lanesBox.querySelector(".tl-lane.active");
    if (act && (act.offsetTop < lanesBox.scrollTop || act.offsetTop + act.offsetHeight > lanesBox.scrollTop + lanesBox.clientHeight)) act.scrollIntoView({ block: "nearest" });
    lanesBox.addEventListener("scroll", () => { laneScroll = lanesBox.scrollTop; });
    updatePlayhead();
    renderSide();
  };

  const renderSide = () => {
    clear(labelButtons);
    VOCABULARY.forEach((lab, i) => {
      const s = segOf(selected);
      const on = s ? s.label === lab : currentLabel === lab;
      labelButtons.append(h("button", { class: `btn label-btn${on ? " on" : ""}`, dataset: { label: lab }, onclick: () => setLabel(lab) },
        h("span", { class: "sw", style: { background: labelColour(lab) } }), lab, h("kbd", {}, String(i + 1))));
    });
    const used = new Set([...VOCABULARY, ...segments.map((s) => s.label)]);
    clear(vocabList);
    for (const l of used) vocabList.append(h("option", { value: l }));
    clear(segTbody);
    const sorted = [...segments].sort((a, b) => a.start - b.start || a.track - b.track);
    if (!sorted.length) segTbody.append(h("tr", {}, h("td", { colspan: 4, class: "muted" }, "none yet")));
    for (const s of sorted) {
      segTbody.append(h("tr", { class: `clickable${s.uid === selected ? " selected" : ""}`, onclick: () => { selected = s.uid; activeTrack = s.track; player.seek(s.start); render(); } },
        h("td", {}, h("span", { class: "badge", style: { background: labelColour(s.label), color: "#fff" } }, s.label)),
        h("td", {}, `#${s.track}`), h("td", { class: "num" }, s.start), h("td", { class: "num" }, s.end)));
    }
    deleteBtn.disabled = !segOf(selected);
    player.draw();
  };

  const renderSelInfo = () => {
    const s = segOf(selected);
    selInfo.textContent = s
      ? `Selected: “${s.label}” on track ${s.track}, frames ${s.start}–${s.end - 1} (${s.end - s.start} frames). Frame ${player.frame}.`
      : markStart !== null
        ? `Start marked at frame ${markStart} on track ${activeTrack}; press ] at the end frame.`
        : `New segments get “${currentLabel}”. Frame ${player.frame}, track ${activeTrack}.`;
  };

  const onLanePointer = (e, lb, tid) => {
    if (e.button !== 0) return;
    e.preventDefault();
    document.activeElement?.blur?.();
    const f0 = frameAt(lb, e.clientX);
    const segEl = e.target.closest(".tl-seg");
    const edge = e.target.dataset.edge;
    const x0 = e.clientX;
    lb.setPointerCapture(e.pointerId);
    let moved = false;
    let ghost = null;
    let before = null;
    const s = segEl ? segOf(Number(segEl.dataset.uid)) : null;
    if (s) {
      // no re-render here: the lane keeps the pointer capture for the drag
      selected = s.uid;
      activeTrack = tid;
      before = { start: s.start, end: s.end };
      for (const el of timeline.querySelectorAll(".tl-seg")) el.classList.toggle("selected", Number(el.dataset.uid) === s.uid);
      renderSide();
    }
    const move = (ev) => {
      if (!moved && Math.abs(ev.clientX - x0) < 3) return;
      moved = true;
      const f = frameAt(lb, ev.clientX);
      if (s && edge) {
        setEdge(s, edge, edge === "start" ? f : f + 1);
      } else if (s) {
        const len = before.end - before.start;
        const gap = neighbours(s.track, s.uid, before.start) || [0, N];
        const start = Math.max(gap[0], Math.min(gap[1] - len, before.start + (f - f0)));
        s.start = start;
        s.end = start + len;
      } else {
        if (!ghost) { ghost = h("div", { class: "tl-ghost" }); lb.append(ghost); }
        const a = Math.min(f0, f);
        const b = Math.max(f0, f) + 1;
        ghost.style.left = pct(a);
        ghost.style.width = pct(b - a);
        player.seek(f);
        return;
      }
      // live update of the dragged element without a full re-render
      const el = lb.querySelector(`.tl-seg[data-uid="${s.uid}"]`);
      if (el) { el.style.left = pct(s.start); el.style.width = pct(s.end - s.start); }
      player.seek(edge === "end" ? s.end - 1 : s.start);
    };
    const up = (ev) => {
      lb.removeEventListener("pointermove", move);
      lb.removeEventListener("pointerup", up);
      lb.removeEventListener("pointercancel", up);
      if (s) {
        if (moved && (s.start !== before.start || s.end !== before.end)) changed();
        else if (!moved) { player.seek(frameAt(lb, ev.clientX)); render(); }
        return;
      }
      if (ghost) ghost.remove();
      if (moved) {
        addSegment(tid, f0, frameAt(lb, ev.clientX));
        render();
      } else {
        selected = null;
        activeTrack = tid;
        player.seek(f0);
        render();
      }
    };
    lb.addEventListener("pointermove", move);
    lb.addEventListener("pointerup", up);
    lb.addEventListener("pointercancel", up);
  };

  // [ and ]: move the selected segment's start / end to the current frame; with no selection,
  // [ marks a start on the active track and ] creates the segment up to the current frame.
  const startHere = () => {
    const s = segOf(selected);
    if (s) { setEdge(s, "start", player.frame); changed(); } else { markStart = player.frame; render(); }
  };
  const endHere = () => {
    const s = segOf(selected);
    if (s) { setEdge(s, "end", player.frame + 1); changed(); } else if (markStart !== null) {
      const a = markStart;
      markStart = null;
      if (!addSegment(activeTrack, a, player.frame)) render();
    }
  };
  startBtn.addEventListener("click", startHere);
  endBtn.addEventListener("click", endHere);

  // ---- keyboard
  const onKey = (e) => {
    if (e.target.closest && e.target.closest("input, select, textarea") && e.target !== player.scrub) return;
    if (e.ctrlKey || e.metaKey || e.altKey) return;
    const s = segOf(selected);
    switch (e.key) {
      case " ": e.preventDefault(); player.toggle(); break;
      case "ArrowLeft": e.preventDefault(); player.step(e.shiftKey ? -10 : -1); break;
      case "ArrowRight": e.preventDefault(); player.step(e.shiftKey ? 10 : 1); break;
      case "Home": e.preventDefault(); player.seek(0); break;
      case "End": e.preventDefault(); player.seek(N - 1); break;
      case "ArrowUp":
      case "ArrowDown": {
        e.preventDefault();
        const i = trackIds.indexOf(activeTrack) + (e.key === "ArrowUp" ? -1 : 1);
        if (i >= 0 && i < trackIds.length) { activeTrack = trackIds[i]; selected = null; render(); }
        break;
      }
      case "[": e.preventDefault(); startHere(); break;
      case "]": e.preventDefault(); endHere(); break;
      case "Delete":
      case "Backspace": if (s) { e.preventDefault(); removeSelected(); } break;
      case "Escape": selected = null; markStart = null; render(); break;
      default:
        if (/^[1-9]$/.test(e.key) && Number(e.key) <= VOCABULARY.length) { e.preventDefault(); setLabel(VOCABULARY[Number(e.key) - 1]); }
    }
  };
  document.addEventListener("keydown", onKey);

  render();
  return () => {
    document.removeEventListener("keydown", onKey);
    window.removeEventListener("beforeunload", onUnload);
    if (JSON.stringify(norm(segments)) !== JSON.stringify(lastSaved)) { autosave.cancel(); save(); }
    player.destroy();
  };
}

