// Training: pick or create a dataset (clips with a train/test split), the variant and the six
// hyper-parameters (the paper's best values by default); start, follow, cancel, see the result.
import { asList, get, post, put, watchJob } from "../api.js";
import { badge, clear, errorSlot, fmtDate, fmtNum, h, progressBar, selectOf, toast } from "../ui.js";

export const title = "Training";

export const PAPER_DEFAULTS = { alpha: 0.8, beta: 0.4, gamma: 1, codebook_size: 2000, neighbours: 2, weight_factor: 3, arm_weight: 0, max_false_rate: 0.02, part_histograms: 0, posture_words: 0 };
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
];
const VARIANTS = [["neutral", "neutral (resets on a neutral class — paper's best)"], ["vanilla", "vanilla (threshold only)"], ["generated", "generated (waits for negatives)"]];
const FINISHED = new Set(["succeeded", "failed", "cancelled"]);

export async function mount(root) {
  let stopJob = null;
  let stopped = false;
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

  // ---- dataset builder
  const newName = h("input", { type: "text", placeholder: "dataset name", value: `dataset ${new Date().toISOString().slice(0, 16).replace("T", " ")}` });
  const testFrac = h("input", { type: "number", min: 0, max: 0.9, step: 0.05, value: 0.25, style: { width: "70px" }, title: "fraction of clips for the test split" });
  const builderBody = h("tbody");
  const builderErr = errorSlot();
  let clipRows = [];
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
      if (!clips.length) builderBody.append(h("tr", {}, h("td", { colspan: 4, class: "muted" }, "No ready clips. Upload and label some on the Clips and Labelling pages.")));
      for (const c of clips) {
        const include = h("input", { type: "checkbox", checked: true, "aria-label": `include ${c.name}`, onchange: () => autoSplit() });
        const split = selectOf(["train", "test"], "train", { "aria-label": `split of ${c.name}` });
        clipRows.push({ clip: c, include, split });
        builderBody.append(h("tr", {}, h("td", {}, include), h("td", {}, h("div", { class: "clip-name" }, c.name || `clip ${c.id}`)),
          h("td", { class: "num small", title: "labelled segments" }, c.segments ?? ""), h("td", {}, split)));
      }
      autoSplit();
    } catch (e) { builderErr.show(e); }
  };
  const createDataset = async () => {
    builderErr.clear();
    const clips = clipRows.filter((r) => r.include.checked).map((r) => ({ clip_id: r.clip.id, split: r.split.value }));
    if (!clips.length) { builderErr.show(new Error("Tick at least one clip.")); return; }
    try {
      const d = await post("/api/datasets", { name: newName.value.trim() || "dataset", clips });
      toast(`Created dataset ${d.name || d.id}`, "ok");
      await loadDatasets(d.id);
    } catch (e) { builderErr.show(e); }
  };
  const updateDataset = async () => {
    builderErr.clear();
    const d = datasets.find((x) => String(x.id) === dsSelect.value);
    if (!d) { builderErr.show(new Error("Pick a dataset above to replace its clips.")); return; }
    const clips = clipRows.filter((r) => r.include.checked).map((r) => ({ clip_id: r.clip.id, split: r.split.value }));
    try {
      await put(`/api/datasets/${encodeURIComponent(d.id)}`, { name: d.name, clips });
      toast(`Updated ${d.name}`, "ok");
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
    inputs[k] = h("input", { type: "number", name: k, step, min, value: PAPER_DEFAULTS[k] });
    return h("label", { class: "field" }, label, inputs[k]);
  });
  const formErr = errorSlot();
  const startBtn = h("button", { class: "btn primary", type: "button" }, "Start training");
  const jobBox = h("div", { class: "job-box" });
  const jobsBody = h("tbody");

  const showJob = (job, err) => {
    clear(jobBox);
    if (err) { jobBox.append(h("div", { class: "msg error" }, err.message)); return; }
    const bar = progressBar(job.progress || 0);
    if (job.state === "queued") bar.set(0, true);
    const cancelBtn = h("button", { class: "btn danger", onclick: async () => {
      try { await post(`/api/jobs/${encodeURIComponent(job.id)}/cancel`); } catch (e) { formErr.show(e); }
    } }, "Cancel");
    jobBox.append(h("div", { class: "row" }, h("b", {}, `Job ${job.id}`), badge(job.state), h("span", { class: "spacer" }),
      FINISHED.has(job.state) ? null : cancelBtn),
    h("div", { style: { margin: "8px 0" } }, bar),
    h("div", { class: "small muted" }, `${Math.round((job.progress || 0) * 100)} %${job.message ? ` — ${job.message}` : ""}`));
    if (job.state === "failed") jobBox.append(h("div", { class: "msg error" }, job.error || "training failed"));
    if (job.state === "cancelled") jobBox.append(h("div", { class: "msg warn" }, "Training was cancelled; no model was kept."));
    if (job.state === "succeeded") showResult(job);
    startBtn.disabled = !FINISHED.has(job.state);
  };
  const showResult = async (job) => {
    const res = job.result || {};
    const head = h("b", {}, `Model ${res.model_id ?? ""} trained.`);
    const box = h("div", { class: "msg ok training-result" }, head);
    jobBox.append(box);
    if (res.model_id === undefined) return;
    try {
      const m = await get(`/api/models/${encodeURIComponent(res.model_id)}`);
      head.textContent = `Model “${m.name}” trained${m.active ? " (active)" : ""}.`;
      const summary = m.training || m.training_summary || m.summary || {};
      const lines = [];
      if (m.labels) lines.push(`labels: ${m.labels.join(", ")}`);
      for (const [k, v] of Object.entries(summary)) if (typeof v !== "object") lines.push(`${k.replace(/_/g, " ")}: ${typeof v === "number" ? fmtNum(v, Number.isInteger(v) ? 0 : 3) : v}`);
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
    const body = { dataset_id: ds ? ds.id : dsSelect.value, name: modelName.value.trim() || "model", variant: variant.value };
    for (const [k] of PARAMS) {
      const v = Number(inputs[k].value);
      if (!Number.isFinite(v)) { formErr.show(new Error(`${k} must be a number`)); inputs[k].focus(); return; }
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

  const loadJobs = async () => {
    try {
      const [all, models] = await Promise.all([get("/api/jobs"), get("/api/models").catch(() => [])]);
      const jobs = asList(all, "jobs").filter((j) => j.kind === "train")
        .sort((a, b) => String(b.created_at).localeCompare(String(a.created_at))).slice(0, 8);
      const modelName = (j) => { const id = j.result && j.result.model_id; const m = asList(models, "models").find((x) => x.id === id); return m ? m.name : (id || ""); };
      clear(jobsBody);
      if (!jobs.length) jobsBody.append(h("tr", {}, h("td", { colspan: 4, class: "muted" }, "none yet")));
      for (const j of jobs) {
        jobsBody.append(h("tr", { class: "clickable", onclick: () => { showJob(j); if (!FINISHED.has(j.state)) follow(j.id); } },
          h("td", {}, h("div", {}, modelName(j) || j.message || ""), h("div", { class: "small muted mono" }, j.id)), h("td", {}, badge(j.state)), h("td", { class: "num" }, `${Math.round((j.progress || 0) * 100)} %`), h("td", { class: "small muted" }, fmtDate(j.created_at))));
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
        h("div", { class: "table-wrap", style: { maxHeight: "260px" } }, h("table", { class: "builder" }, h("thead", {}, h("tr", {}, h("th", {}, ""), h("th", {}, "clip"), h("th", { class: "num", title: "labelled segments" }, "segs"), h("th", {}, "split"))), builderBody)),
        h("div", { class: "row", style: { marginTop: "8px" } }, h("button", { class: "btn primary", onclick: createDataset }, "Create dataset"),
          h("button", { class: "btn", onclick: updateDataset, title: "replace the selected dataset's clips with these" }, "Update selected")),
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
          h("button", { class: "btn", onclick: () => { for (const [k] of PARAMS) inputs[k].value = PAPER_DEFAULTS[k]; variant.value = "neutral"; } }, "Paper defaults"),
          h("span", { class: "hint" }, "Defaults: the paper's best values (α 0.8, β 0.4, γ 1, K 2000, m 2, weight 3).")),
        formErr, h("div", { style: { marginTop: "10px" } }, jobBox)),
      h("div", { class: "panel" }, h("h2", {}, "Recent training jobs"), h("table", {}, h("thead", {}, h("tr", {}, h("th", {}, "model / job"), h("th", {}, "state"), h("th", { class: "num" }, "progress"), h("th", {}, "created"))), jobsBody)))));

  await Promise.all([loadDatasets(), loadClips()]);
  const jobs = await loadJobs();
  const running = jobs.find((j) => !FINISHED.has(j.state));
  if (running) { showJob(running); follow(running.id); }
  return () => { stopped = true; if (stopJob) stopJob(); };
}
