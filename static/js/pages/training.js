// Training: pick or create a dataset (clips with a train/test split), the variant and the
// hyper-parameters (the server's defaults, GET /api/training/defaults: the measured ones, the same as
// `gesturelets train`; the paper's a button away); start, follow, cancel, see the result and what
// the training set lacks.
import { asList, get, post, put, watchJob } from "../api.js";
import { badge, clear, errorSlot, fmtDate, fmtNum, h, progressBar, selectOf, toast } from "../ui.js";

export const title = "Training";

const PARAMS = [
  ["alpha", "α — velocity weight", 0.05, 0],
  ["beta", "β — acceleration weight", 0.05, 0],
  ["gamma", "γ — joint-angle weight", 0.05, 0],
  ["codebook_size", "K — codebook words", 1, 2],
  ["neighbours", "m — soft-binning neighbours", 1, 1],
  ["weight_factor", "weight — positive weight in thresholds", 0.5, 0],
  ["arm_weight", "arm block weight — elbows and wrists from their shoulder (0: the paper's descriptor)", 0.5, 0],
  ["max_false_rate", "most false-alarm time a gesture may add for detected time", 0.01, 0],
  ["part_histograms", "stretches of each clip the detector also trains on (0: whole clips, the paper)", 1, 0],
  ["posture_words", "posture words — a small codebook of the body's shape (0: one codebook, the paper)", 1, 0],
  ["posture_weight", "posture weight — the share of a frame's vote for its posture words", 0.05, 0],
];
// the descriptor's form: a select and a checkbox beside the numbers
const CHOICES = { normalisation: [["rms", "rms — each block over its training RMS"], ["paper", "paper — one unit norm"]] };
const VARIANTS = [["neutral", "neutral (resets on a neutral class — paper's best)"], ["vanilla", "vanilla (threshold only)"], ["generated", "generated (waits for negatives)"]];
const FINISHED = new Set(["succeeded", "failed", "cancelled"]);

export async function mount(root) {
  let stopJob = null;
  let stopped = false;
  let defaults = null;   // {measured, paper} from the server
  let liveJointSet = null;  // the joint set of the live pose model's clips (the Models list says which models run live)
  const dsSelect = h("select", { "aria-label": "dataset", name: "dataset" });
  const dsErr = errorSlot();
  const dsInfo = h("div", { class: "small muted" });
  let datasets = [];

  const loadDatasets = async (selectId) => {
    try {
      datasets = asList(await get("/api/datasets"), "datasets");
      const keep = selectId ?? dsSelect.value;
      clear(dsSelect);
      if (!datasets.length) dsSelect.append(h("option", { value: "" }, "no datasets yet — create one below"));
      for (const d of datasets) dsSelect.append(h("option", { value: d.id, selected: String(d.id) === String(keep) }, d.name || `dataset ${d.id}`));
      showDsInfo();
    } catch (e) { dsErr.show(e); }
  };
  const showDsInfo = () => {
    const d = datasets.find((x) => String(x.id) === dsSelect.value);
    if (!d) { dsInfo.textContent = ""; return; }
    const clips = d.clips || [];
    const tr = clips.filter((c) => c.split === "train").length;
    dsInfo.textContent = `${clips.length} clips: ${tr} train, ${clips.length - tr} test · created ${fmtDate(d.created_at)}`;
  };
  dsSelect.addEventListener("change", showDsInfo);

  // ---- dataset builder: filter, tick in bulk, split; create a dataset or add to the selected one
  const newName = h("input", { type: "text", placeholder: "dataset name", value: `dataset ${new Date().toISOString().slice(0, 16).replace("T", " ")}` });
  const testFrac = h("input", { type: "number", min: 0, max: 0.9, step: 0.05, value: 0.25, style: { width: "70px" }, title: "fraction of clips for the test split" });
  const builderBody = h("tbody");
  const builderErr = errorSlot();
  const builderFilter = h("input", { type: "search", placeholder: "filter clips", "aria-label": "filter clips", style: { flex: 1, minWidth: "100px" } });
  const onlyLabelled = h("input", { type: "checkbox", checked: true, "aria-label": "labelled clips only" });
  const onlyLive = h("input", { type: "checkbox", checked: true, "aria-label": "clips of the live pose model only" });
  const liveLabel = h("span", {}, "live joints only");
  const builderCount = h("span", { class: "small muted", "data-testid": "builder-count" });
  let clipRows = [];
  const shownRows = () => {
    const q = builderFilter.value.trim().toLowerCase();
    return clipRows.filter((r) => (!q || String(r.clip.name || "").toLowerCase().includes(q))
      && (!onlyLabelled.checked || r.clip.segments > 0)
      && (!onlyLive.checked || !liveJointSet || r.clip.joint_set === liveJointSet));
  };
  const renderBuilder = () => {
    const shown = new Set(shownRows());
    for (const r of clipRows) r.tr.hidden = !shown.has(r);
    const ticked = clipRows.filter((r) => r.include.checked).length;
    builderCount.textContent = `${shown.size} shown of ${clipRows.length} · ${ticked} ticked`;
  };
  const tickShown = (on) => { for (const r of shownRows()) r.include.checked = on; autoSplit(); renderBuilder(); };
  for (const el of [builderFilter, onlyLabelled, onlyLive]) el.addEventListener("input", renderBuilder);
  const autoSplit = () => {
    const f = Number(testFrac.value) || 0;
    const chosen = clipRows.filter((r) => r.include.checked);
    const nTest = Math.round(chosen.length * f);
    // spread the test clips evenly over the list (deterministic, no clip left unassigned)
    chosen.forEach((r, i) => { r.split.value = nTest && Math.floor(((i + 1) * nTest) / chosen.length) > Math.floor((i * nTest) / chosen.length) ? "test" : "train"; });
  };
  const loadClips = async () => {
    try {
      const clips = asList(await get("/api/clips"), "clips").filter((c) => c.state === "ready");
      clear(builderBody);
      clipRows = [];
      if (!clips.length) builderBody.append(h("tr", {}, h("td", { colspan: 5, class: "muted" }, "No ready clips. Upload and label some on the Clips and Labelling pages.")));
      for (const c of clips) {
        // by default: labelled clips of the live pose model's joints (a model of other joints cannot run on the camera)
        const fits = c.segments > 0 && (!liveJointSet || c.joint_set === liveJointSet);
        const include = h("input", { type: "checkbox", checked: fits, "aria-label": `include ${c.name}`, onchange: () => { autoSplit(); renderBuilder(); } });
        const split = selectOf(["train", "test"], "train", { "aria-label": `split of ${c.name}` });
        const tr = h("tr", { dataset: { clipId: c.id } }, h("td", {}, include), h("td", {}, h("div", { class: "clip-name", title: c.name }, c.name || `clip ${c.id}`)),
          h("td", { class: "small muted" }, c.joint_set || ""), h("td", { class: "num small", title: "labelled segments" }, c.segments ?? ""), h("td", {}, split));
        clipRows.push({ clip: c, include, split, tr });
        builderBody.append(tr);
      }
      autoSplit();
      renderBuilder();
    } catch (e) { builderErr.show(e); }
  };
  const ticked = () => clipRows.filter((r) => r.include.checked).map((r) => ({ clip_id: r.clip.id, split: r.split.value }));
  const createDataset = async () => {
    builderErr.clear();
    const clips = ticked();
    if (!clips.length) { builderErr.show(new Error("Tick at least one clip.")); return; }
    try {
      const d = await post("/api/datasets", { name: newName.value.trim() || "dataset", clips });
      toast(`Created dataset ${d.name || d.id}`, "ok");
      await loadDatasets(d.id);
    } catch (e) { builderErr.show(e); }
  };
  // the ticked clips join the selected dataset; its clips keep their split, the new ones get the builder's
  const addToDataset = async () => {
    builderErr.clear();
    const d = datasets.find((x) => String(x.id) === dsSelect.value);
    if (!d) { builderErr.show(new Error("Pick a dataset above to add clips to.")); return; }
    const have = new Set((d.clips || []).map((c) => c.clip_id));
    const added = ticked().filter((c) => !have.has(c.clip_id));
    if (!added.length) { builderErr.show(new Error(`Every ticked clip is in ${d.name} already.`), "info"); return; }
    try {
      await put(`/api/datasets/${encodeURIComponent(d.id)}`, { clips: [...(d.clips || []), ...added] });
      toast(`Added ${added.length} clip${added.length === 1 ? "" : "s"} to ${d.name}`, "ok");
      await loadDatasets(d.id);
    } catch (e) { builderErr.show(e); }
  };

  // ---- import a server folder (skeleton files, MSR Action3D, NTU, OpenPose JSON) as clips + a dataset
  const impPath = h("input", { type: "text", name: "import_path", placeholder: "folder or .tar.gz on the server", style: { flex: 1, minWidth: "160px" } });
  const impFormat = selectOf([["auto", "auto-detect"], ["skeleton-sequence", "skeleton-sequence"], ["msr-action3d", "MSR Action3D"], ["ntu", "NTU RGB+D"], ["pku-mmd", "PKU-MMD"], ["openpose-json", "OpenPose JSON"]], "auto", { "aria-label": "import format" });
  const impSplit = selectOf([["cross-subject", "cross-subject split"], ["random", "random split"]], "cross-subject", { "aria-label": "import split" });
  const impErr = errorSlot();
  const impJob = h("div", {});
  const importFolder = async () => {
    impErr.clear();
    clear(impJob);
    if (!impPath.value.trim()) { impErr.show(new Error("Give a folder path on the server (under its import folder).")); return; }
    try {
      const resp = await post("/api/datasets/import", { path: impPath.value.trim(), format: impFormat.value, split: impSplit.value, test_fraction: Number(testFrac.value) || 0.3 });
      const job = resp.job || resp;
      const bar = progressBar(0);
      const line = h("div", { class: "small muted" }, "importing…");
      impJob.append(bar, line);
      watchJob(job.id, (j, e) => {
        if (e) { impErr.show(e); return; }
        bar.set(j.progress || 0, j.state === "queued");
        line.textContent = `${j.state}${j.message ? ` — ${j.message}` : ""}`;
        if (j.state === "failed") impErr.show(new Error(j.error || "import failed"));
        if (j.state === "succeeded") {
          const r = j.result || {};
          line.textContent = `imported ${r.clips ?? "?"} clips (${r.test ?? "?"} test)`;
          loadDatasets(r.dataset_id);
          loadClips();
        }
      });
    } catch (e) { impErr.show(e); }
  };

  // ---- training form
  const modelName = h("input", { type: "text", name: "model_name", value: `model ${new Date().toISOString().slice(0, 16).replace("T", " ")}` });
  const variant = selectOf(VARIANTS, "neutral", { name: "variant" });
  const inputs = {};
  const paramFields = PARAMS.map(([k, label, step, min]) => {
    inputs[k] = h("input", { type: "number", name: k, step, min });
    return h("label", { class: "field" }, label, inputs[k]);
  });
  inputs.normalisation = selectOf(CHOICES.normalisation, "rms", { name: "normalisation" });
  inputs.use_angles = h("input", { type: "checkbox", name: "use_angles" });
  paramFields.push(h("label", { class: "field" }, "normalisation", inputs.normalisation),
    h("label", { class: "field" }, "joint-angle block (the paper's)", h("span", {}, inputs.use_angles)));
  const FIELDS = [...PARAMS.map(([k]) => k), "normalisation", "use_angles"];
  const fill = (values) => {
    for (const k of FIELDS) {
      if (!(k in values)) continue;
      if (k === "use_angles") inputs[k].checked = Boolean(values[k]); else inputs[k].value = values[k];
    }
    if (values.variant) variant.value = values.variant;
  };
  const hint = h("span", { class: "hint", "data-testid": "defaults-hint" }, "loading the server's defaults…");
  const formErr = errorSlot();
  const startBtn = h("button", { class: "btn primary", type: "button" }, "Start training");
  const jobBox = h("div", { class: "job-box" });
  const jobsBody = h("tbody");

  // one record per job: the panel and the table show the same updates
  const jobsSeen = new Map();
  const startedAt = new Map();
  const showJob = (job, err) => {
    if (job) { jobsSeen.set(job.id, job); renderJobRow(job); }
    clear(jobBox);
    if (err) { jobBox.append(h("div", { class: "msg error" }, err.message)); return; }
    const bar = progressBar(job.progress || 0);
    if (job.state === "queued") bar.set(0, true);
    const cancelBtn = h("button", { class: "btn danger", onclick: async () => {
      try { await post(`/api/jobs/${encodeURIComponent(job.id)}/cancel`); } catch (e) { formErr.show(e); }
    } }, "Cancel");
    if (!startedAt.has(job.id)) startedAt.set(job.id, Date.parse(job.created_at) || Date.now());
    const secs = Math.max(0, Math.round((Date.now() - startedAt.get(job.id)) / 1000));
    jobBox.append(h("div", { class: "row" }, h("b", {}, `Job ${job.id}`), badge(job.state), h("span", { class: "spacer" }),
      FINISHED.has(job.state) ? null : cancelBtn),
    h("div", { style: { margin: "8px 0" } }, bar),
    h("div", { class: "small muted", "data-testid": "job-progress" }, `${Math.round((job.progress || 0) * 100)} %${job.message ? ` — ${job.message}` : ""}`
      + (FINISHED.has(job.state) ? "" : ` · ${secs} s`)));
    if (job.state === "failed") jobBox.append(h("div", { class: "msg error" }, job.error || "training failed"));
    if (job.state === "cancelled") jobBox.append(h("div", { class: "msg warn" }, "Training was cancelled; no model was kept."));
    if (job.state === "succeeded") showResult(job);
    startBtn.disabled = !FINISHED.has(job.state);
  };
  // the elapsed time moves while a stage reports nothing (k-means, the detector's tuning)
  const ticker = setInterval(() => { const j = [...jobsSeen.values()].find((x) => !FINISHED.has(x.state) && jobBox.textContent.includes(x.id)); if (j && !stopped) showJob(j); }, 1000);
  const showResult = async (job) => {
    const res = job.result || {};
    const head = h("b", {}, `Model ${res.model_id ?? ""} trained.`);
    const box = h("div", { class: "msg ok training-result" }, head);
    jobBox.append(box);
    const warnings = res.warnings || [];
    if (warnings.length) {
      jobBox.append(h("div", { class: "msg warn training-warnings", "data-testid": "training-warnings" },
        h("b", {}, "What this training set lacks:"), h("ul", {}, warnings.map((w) => h("li", {}, w)))));
    }
    if (res.model_id === undefined) return;
    try {
      const m = await get(`/api/models/${encodeURIComponent(res.model_id)}`);
      head.textContent = `Model “${m.name}” trained${m.active ? " (active)" : ""}.`;
      const summary = m.training || m.training_summary || m.summary || {};
      const lines = [];
      if (m.labels) lines.push(`labels: ${m.labels.join(", ")}`);
      for (const [k, v] of Object.entries(summary)) if (v !== null && typeof v !== "object") lines.push(`${k.replace(/_/g, " ")}: ${typeof v === "number" ? fmtNum(v, Number.isInteger(v) ? 0 : 3) : v}`);
      const metrics = m.metrics || {};
      for (const [k, v] of Object.entries(metrics)) if (typeof v === "number") lines.push(`${k.replace(/_/g, " ")}: ${fmtNum(v, 3)}`);
      box.append(h("div", { class: "small", style: { marginTop: "6px" } }, lines.join(" · ")),
        h("div", { class: "row", style: { marginTop: "8px" } },
          h("a", { class: "btn", href: `#/evaluation/${encodeURIComponent(res.model_id)}` }, "Evaluate this model →"),
          h("a", { class: "btn", href: "#/models" }, "Models")));
    } catch (e) { box.append(h("div", { class: "small" }, e.message)); }
  };
  const follow = (jobId) => {
    if (stopJob) stopJob();
    stopJob = watchJob(jobId, (job, err) => { if (!stopped) { showJob(job, err); if (job && FINISHED.has(job.state)) loadJobs(); } });
  };
  startBtn.addEventListener("click", async () => {
    formErr.clear();
    if (!dsSelect.value) { formErr.show(new Error("Choose a dataset first (or create one from clips).")); return; }
    const ds = datasets.find((x) => String(x.id) === dsSelect.value);
    const body = { dataset_id: ds ? ds.id : dsSelect.value, name: modelName.value.trim() || "model", variant: variant.value,
      normalisation: inputs.normalisation.value, use_angles: inputs.use_angles.checked };
    for (const [k] of PARAMS) {
      const v = Number(inputs[k].value);
      if (inputs[k].value === "" || !Number.isFinite(v)) { formErr.show(new Error(`${k} must be a number`)); inputs[k].focus(); return; }
      body[k] = v;
    }
    try {
      const resp = await post("/api/training", body);
      const job = resp.job || resp;
      showJob(job);
      follow(job.id);
      loadJobs();
    } catch (e) { formErr.show(e); }
  });

  const jobRows = new Map();
  let modelsById = new Map();
  const jobCells = (j) => {
    const id = j.result && j.result.model_id;
    const name = (id && modelsById.get(id)) || id || j.message || "";
    return [h("td", {}, h("div", {}, name), h("div", { class: "small muted mono" }, j.id)), h("td", {}, badge(j.state)),
      h("td", { class: "num" }, `${Math.round((j.progress || 0) * 100)} %`), h("td", { class: "small muted" }, fmtDate(j.created_at))];
  };
  const renderJobRow = (j) => {
    const tr = jobRows.get(j.id);
    if (tr) tr.replaceChildren(...jobCells(j));
  };
  const loadJobs = async () => {
    try {
      const [all, models] = await Promise.all([get("/api/jobs"), get("/api/models").catch(() => [])]);
      modelsById = new Map(asList(models, "models").map((m) => [m.id, m.name]));
      const jobs = asList(all, "jobs").filter((j) => j.kind === "train")
        .sort((a, b) => String(b.created_at).localeCompare(String(a.created_at))).slice(0, 8)
        // a job followed here is shown as the panel last saw it (the two never disagree)
        .map((j) => { const seen = jobsSeen.get(j.id); return seen && Date.parse(seen.updated_at) > Date.parse(j.updated_at) ? seen : j; });
      clear(jobsBody);
      jobRows.clear();
      if (!jobs.length) jobsBody.append(h("tr", {}, h("td", { colspan: 4, class: "muted" }, "none yet")));
      for (const j of jobs) {
        const tr = h("tr", { class: "clickable", dataset: { job: j.id }, onclick: () => { showJob(jobsSeen.get(j.id) || j); if (!FINISHED.has(j.state)) follow(j.id); } }, jobCells(j));
        jobRows.set(j.id, tr);
        jobsBody.append(tr);
      }
      return jobs;
    } catch { return []; }
  };

  root.append(h("div", { class: "grid side-left" },
    h("div", {},
      h("div", { class: "panel" }, h("h2", {}, "Dataset"), dsSelect, dsInfo, dsErr),
      h("div", { class: "panel" }, h("h2", {}, "Create a dataset from clips"),
        h("div", { class: "row" }, newName),
        h("div", { class: "row", style: { margin: "8px 0" } }, h("span", { class: "small" }, "test fraction"), testFrac,
          h("button", { class: "btn", onclick: autoSplit }, "Split"), h("span", { class: "spacer" })),
        h("div", { class: "row", style: { marginBottom: "6px" } }, builderFilter,
          h("label", { class: "row small", title: "only clips with labelled segments" }, onlyLabelled, "labelled"),
          h("label", { class: "row small", title: "only clips whose skeletons come from the live pose model: a model trained on others cannot run on the camera" }, onlyLive, liveLabel)),
        h("div", { class: "row", style: { marginBottom: "6px" } },
          h("button", { class: "btn sm", onclick: () => tickShown(true) }, "Tick shown"), h("button", { class: "btn sm", onclick: () => tickShown(false) }, "Untick shown"),
          h("span", { class: "spacer" }), builderCount),
        h("div", { class: "table-wrap", style: { maxHeight: "260px" } }, h("table", { class: "builder" }, h("thead", {}, h("tr", {}, h("th", {}, ""), h("th", {}, "clip"), h("th", {}, "joints"), h("th", { class: "num", title: "labelled segments" }, "segs"), h("th", {}, "split"))), builderBody)),
        h("div", { class: "row", style: { marginTop: "8px" } }, h("button", { class: "btn primary", onclick: createDataset }, "Create dataset"),
          h("button", { class: "btn", onclick: addToDataset, title: "add the ticked clips to the selected dataset; its clips keep their split" }, "Add to selected dataset")),
        builderErr),
      h("div", { class: "panel" }, h("h2", {}, "Import a folder on the server"),
        h("div", { class: "row" }, impPath), h("div", { class: "row", style: { marginTop: "8px" } }, impFormat, impSplit,
          h("button", { class: "btn", onclick: importFolder }, "Import")), impErr, impJob)),
    h("div", {},
      h("div", { class: "panel" }, h("h2", {}, "Train a gesture model"),
        h("div", { class: "form-grid two" }, h("label", { class: "field" }, "model name", modelName), h("label", { class: "field" }, "variant", variant)),
        h("h3", {}, "Hyper-parameters"),
        h("div", { class: "form-grid" }, paramFields),
        h("div", { class: "row", style: { marginTop: "12px" } }, startBtn,
          h("button", { class: "btn", onclick: () => { if (defaults) fill(defaults.measured); } }, "Measured defaults"),
          h("button", { class: "btn", onclick: () => { if (defaults) fill(defaults.paper); } }, "Paper defaults"),
          hint),
        formErr, h("div", { style: { marginTop: "10px" } }, jobBox)),
      h("div", { class: "panel" }, h("h2", {}, "Recent training jobs"), h("table", {}, h("thead", {}, h("tr", {}, h("th", {}, "model / job"), h("th", {}, "state"), h("th", { class: "num" }, "progress"), h("th", {}, "created"))), jobsBody)))));

  const loadDefaults = async () => {
    try {
      defaults = await get("/api/training/defaults");
      fill(defaults.measured);
      const m = defaults.measured;
      const p = defaults.paper;
      hint.textContent = `Defaults: the measured ones, as gesturelets train uses (α ${m.alpha}, β ${m.beta}, K ${m.codebook_size}, arm block ${m.arm_weight}, `
        + `posture words ${m.posture_words}); the paper: α ${p.alpha}, β ${p.beta}, K ${p.codebook_size}, no arm block, no posture words.`;
    } catch (e) { hint.textContent = ""; formErr.show(e); }
  };
  const loadLiveJointSet = async () => {
    try {
      const info = await get("/api/info");
      liveJointSet = info.live_joint_set || null;
      liveLabel.textContent = liveJointSet ? `${liveJointSet} only (the live camera's)` : "live joints only";
    } catch { /* the filter then shows every joint set */ }
  };
  await Promise.all([loadDatasets(), loadDefaults(), loadLiveJointSet()]);
  await loadClips();
  const jobs = await loadJobs();
  const running = jobs.find((j) => !FINISHED.has(j.state));
  if (running) { showJob(running); follow(running.id); }
  return () => { stopped = true; clearInterval(ticker); if (stopJob) stopJob(); };
}
