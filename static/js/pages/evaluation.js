// Evaluation: run an evaluation (recognition, streams and/or continuous protocol), then the Ward metrics per class
// as the paper's Annex 1 table and pie charts, the confusion matrix, latency; compare two side by side.
import { asList, get, post, watchJob } from "../api.js";
import { annexTable, compareBars, confusionMatrix, legend, NEGATIVE, POSITIVE, wardPies } from "../charts.js";
import { badge, clear, errorSlot, fmtDate, fmtNum, fmtPct, h, progressBar, selectOf } from "../ui.js";

export const title = "Evaluation";
const FINISHED = new Set(["succeeded", "failed", "cancelled"]);
// per-class fields that are counts, not rates
const COUNT_KEYS = new Set(["support", "count", "n", "examples", "total", "frames", "segments", "events", "tp", "fp", "fn", "tn"]);

// an evaluation's result in a few words (the Start page shows the latest one's)
export function headline(ev) {
  const r = ev.result || {};
  if (typeof r.accuracy === "number") return `accuracy ${fmtPct(r.accuracy)} %`;
  const pc = r.per_class || {};
  const labs = Object.keys(pc);
  if (labs.length && pc[labs[0]] && "tpr" in pc[labs[0]]) {
    const m = labs.reduce((a, l) => a + (Number(pc[l].tpr) || 0), 0) / labs.length;
    return `mean tpr ${fmtPct(m)} %`;
  }
  return "";
}

function latencyView(lat) {
  if (lat === null || lat === undefined) return null;
  if (typeof lat === "number") return h("div", { class: "kpi" }, h("div", { class: "v" }, `${fmtNum(lat, 2)} s`), h("div", { class: "k" }, "observational latency (mean)"));
  if (typeof lat === "object") {
    const flat = Object.entries(lat).filter(([, v]) => typeof v === "number");
    const nested = Object.entries(lat).filter(([, v]) => v && typeof v === "object");
    const box = h("div", {});
    if (flat.length) box.append(h("div", { class: "kpis" }, flat.map(([k, v]) => h("div", { class: "kpi" }, h("div", { class: "v" }, `${fmtNum(v, 2)} s`), h("div", { class: "k" }, `latency ${k.replace(/_/g, " ")}`)))));
    if (nested.length) {
      const keys = [...new Set(nested.flatMap(([, v]) => Object.keys(v)))];
      box.append(h("table", { class: "annex", style: { marginTop: "8px" } },
        h("thead", {}, h("tr", {}, h("th", {}, "latency (s)"), keys.map((k) => h("th", {}, k)))),
        h("tbody", {}, nested.map(([lab, v]) => h("tr", {}, h("td", {}, lab), keys.map((k) => h("td", {}, typeof v[k] === "number" ? fmtNum(v[k], 2) : "–")))))));
    }
    return box;
  }
  return h("div", {}, String(lat));
}

// Per class, what a robot notices: gestures that got an event at all (Ward's tpr counts the frames
// events cover), false events and repeats. Not an .annex table: those are the Ward tables.
function eventsTable(events, labels) {
  const rows = labels.filter((l) => events && events[l]);
  if (!rows.length) return null;
  const cols = ["class", "gestures with an event", "recall (%)", "false events", "false / min", "repeated"];
  return h("div", { class: "table-wrap" }, h("table", { class: "events", "data-testid": "events" },
    h("thead", {}, h("tr", {}, cols.map((k) => h("th", {}, k)))),
    h("tbody", {}, rows.map((l) => {
      const e = events[l];
      return h("tr", { dataset: { eventLabel: l } }, h("td", {}, l), h("td", {}, `${e.correct} / ${e.correct + e.missed}`),
        h("td", {}, fmtPct(e.recall ?? null)), h("td", {}, String(e.false)), h("td", {}, fmtNum(e.false_per_min ?? null, 2)),
        h("td", {}, String(e.repeated)));
    }))));
}

// The 95 % intervals of tpr, tnr and false alarms a minute (bootstrap over the test clips or tracks):
// how far a figure can be trusted, e.g. before calling one model better than another.
function intervalsTable(iv, protocol) {
  if (!iv || !iv.per_class) return null;
  const span = (v, d, pct) => (Array.isArray(v) ? v.map((x) => (pct ? fmtPct(x) : fmtNum(x, d))).join(" – ") : "–");
  const items = protocol === "continuous" ? "tracks" : "clips";
  const labels = Object.keys(iv.per_class);
  return h("div", { class: "table-wrap" },
    h("div", { class: "small muted" }, `${Math.round(iv.confidence * 100)} % intervals, bootstrap over ${iv.items} ${items} `
      + `(${iv.resamples} resamples); false alarms / min ${span(iv.false_alarms_per_min, 2, false)}`),
    h("table", { class: "intervals", "data-testid": "intervals" },
      h("thead", {}, h("tr", {}, ["class", "tpr (%)", "tnr (%)"].map((k) => h("th", {}, k)))),
      h("tbody", {}, labels.map((l) => h("tr", { dataset: { intervalLabel: l } }, h("td", {}, l),
        h("td", {}, span(iv.per_class[l].tpr, 1, true)), h("td", {}, span(iv.per_class[l].tnr, 1, true)))))));
}

// Everything an evaluation result holds, as pictures and tables.
export function renderResult(ev, charts, { compact = false } = {}) {
  const r = ev.result || {};
  const box = h("div", { class: "stack eval-result", dataset: { evaluation: ev.id } });
  // what makes the numbers mean less than they seem: labels the model does not know, another skeleton source
  if ((r.warnings || []).length) {
    box.append(h("div", { class: "msg warn eval-warnings", "data-testid": "eval-warnings" },
      h("b", {}, r.shared_labels ? `Scored on ${r.shared_labels.join(", ")} only. ` : "Read this first. "),
      h("ul", {}, r.warnings.map((w) => h("li", {}, w)))));
  }
  const kpis = h("div", { class: "kpis" });
  if (typeof r.accuracy === "number") kpis.append(h("div", { class: "kpi" }, h("div", { class: "v" }, `${fmtPct(r.accuracy)} %`), h("div", { class: "k" }, "accuracy")));
  for (const k of ["balanced_accuracy", "macro_f1", "streams", "repeats", "n_test", "examples"]) {
    if (typeof r[k] === "number") kpis.append(h("div", { class: "kpi" }, h("div", { class: "v" }, Number.isInteger(r[k]) ? r[k] : fmtNum(r[k], 3)), h("div", { class: "k" }, k.replace(/_/g, " "))));
  }
  if (kpis.children.length) box.append(kpis);
  const pc = r.per_class || {};
  const labels = Object.keys(pc);
  const ward = labels.length && pc[labels[0]] && typeof pc[labels[0]] === "object" && "tpr" in pc[labels[0]];
  if (ward) {
    box.append(h("h3", {}, "Ward metrics per class (Annex 1)"), annexTable(pc));
    const evTable = eventsTable(r.events, labels);
    if (evTable) box.append(h("h3", {}, "Gesture events per class"), evTable);
    const ivTable = intervalsTable(r.intervals, r.protocol);
    if (ivTable) box.append(h("h3", {}, "How sure: 95 % intervals"), ivTable);
    box.append(h("h3", {}, "Where the time goes"), legend(POSITIVE), legend(NEGATIVE));
    const pies = h("div", { class: "pies", "data-testid": "pies" });
    for (const lab of labels) wardPies(pies, lab, pc[lab], charts);
    box.append(pies);
  } else if (labels.length) {
    const keys = [...new Set(labels.flatMap((l) => (pc[l] && typeof pc[l] === "object" ? Object.keys(pc[l]) : ["value"])))];
    box.append(h("h3", {}, "Per class"), h("div", { class: "table-wrap" }, h("table", { class: "annex" },
      h("thead", {}, h("tr", {}, h("th", {}, "class"), keys.map((k) => h("th", {}, COUNT_KEYS.has(k) ? k : `${k} (%)`)))),
      h("tbody", {}, labels.map((l) => h("tr", {}, h("td", {}, l), keys.map((k) => {
        const v = typeof pc[l] === "object" ? pc[l][k] : pc[l];
        if (typeof v !== "number") return h("td", {}, "–");
        return h("td", {}, COUNT_KEYS.has(k) || v > 1 || v < 0 ? String(Number.isInteger(v) ? v : fmtNum(v, 2)) : fmtPct(v));
      })))))));
  }
  if (r.confusion && Array.isArray(r.confusion.labels)) box.append(h("h3", {}, "Confusion matrix"), h("div", { class: "table-wrap" }, confusionMatrix(r.confusion)));
  const lat = r.latency_s ?? r.latency;
  if (lat !== undefined) box.append(h("h3", {}, "Observational latency (emitted − end of gesture)"), latencyView(lat));
  if (r.table && !compact) box.append(h("details", {}, h("summary", { class: "small muted" }, "Annex 1 as text"), h("pre", { class: "mono small" }, r.table)));
  if (!box.children.length) box.append(h("div", { class: "muted" }, "This evaluation has no result yet."));
  return box;
}

export async function mount(root, params) {
  // #/evaluation/ID: ID an evaluation (its result is shown) or a model (preselected for a new run)
  const wanted = params[0] || null;
  let preModel = null;
  let charts = [];
  let stopJobs = [];
  let stopped = false;
  let models = [];
  let datasets = [];
  let evaluations = [];
  let current = null;
  // evaluations the user opened: a job that finishes later shows its result only if none was opened
  // since it started (it must not replace what the user is reading)
  let picks = 0;
  let compareIds = [];

  const modelSel = h("select", { "aria-label": "model", name: "model" });
  const dsSel = h("select", { "aria-label": "dataset", name: "dataset" });
  const protoRec = h("input", { type: "checkbox", name: "recognition", checked: true });
  const protoStr = h("input", { type: "checkbox", name: "streams", checked: true });
  const protoCont = h("input", { type: "checkbox", name: "continuous" });
  const repeats = h("input", { type: "number", min: 1, max: 1000, value: 10, style: { width: "80px" }, name: "repeats" });
  const seed = h("input", { type: "number", value: 0, style: { width: "70px" }, name: "seed" });
  const runErr = errorSlot();
  const runBtn = h("button", { class: "btn primary" }, "Run evaluation");
  const jobsBox = h("div", {});
  const listBody = h("tbody");
  const listErr = errorSlot();
  const view = h("div", { class: "panel eval-view" });
  const compareBtn = h("button", { class: "btn", disabled: true, onclick: () => { picks += 1; showCompare(); } }, "Compare the two ticked");

  const nameOf = (list, id) => { const x = list.find((m) => String(m.id) === String(id)); return x ? (x.name || x.id) : id; };

  const destroyCharts = () => { for (const c of charts) c.destroy(); charts = []; };

  const loadAll = async () => {
    try {
      [models, datasets] = await Promise.all([get("/api/models").then((d) => asList(d, "models")), get("/api/datasets").then((d) => asList(d, "datasets"))]);
      const keepM = modelSel.value || preModel;
      clear(modelSel);
      for (const m of models) modelSel.append(h("option", { value: m.id, selected: String(m.id) === String(keepM) || (!keepM && m.active) }, `${m.name || m.id}${m.active ? " (active)" : ""}`));
      if (!models.length) modelSel.append(h("option", { value: "" }, "no models"));
      const keepD = dsSel.value;
      clear(dsSel);
      for (const d of datasets) dsSel.append(h("option", { value: d.id, selected: String(d.id) === String(keepD) }, d.name || d.id));
      if (!datasets.length) dsSel.append(h("option", { value: "" }, "no datasets — create one on Training"));
      if (!keepD && preModel) {
        const m = models.find((x) => String(x.id) === String(preModel));
        if (m && m.dataset_id) dsSel.value = String(m.dataset_id);
      }
    } catch (e) { runErr.show(e); }
  };

  const loadEvaluations = async () => {
    try {
      evaluations = asList(await get("/api/evaluations"), "evaluations").sort((a, b) => String(b.created_at).localeCompare(String(a.created_at)));
      listErr.clear();
    } catch (e) { listErr.show(e); return; }
    clear(listBody);
    if (!evaluations.length) listBody.append(h("tr", {}, h("td", { colspan: 6, class: "muted" }, "No evaluations yet.")));
    for (const ev of evaluations) {
      const tick = h("input", { type: "checkbox", checked: compareIds.includes(ev.id), "aria-label": `compare ${ev.id}`, disabled: ev.state !== "succeeded",
        onclick: (e) => {
          e.stopPropagation();
          compareIds = compareIds.filter((x) => x !== ev.id);
          if (tick.checked) compareIds.push(ev.id);
          while (compareIds.length > 2) compareIds.shift();
          loadEvaluationsQuick();
        } });
      listBody.append(h("tr", { class: `clickable${current === ev.id ? " selected" : ""}`, dataset: { evaluation: ev.id }, onclick: () => { picks += 1; showOne(ev.id); } },
        h("td", { style: { width: "28px" } }, tick),
        h("td", {},
          h("div", { class: "line1" }, h("b", {}, nameOf(models, ev.model_id)), h("span", { class: "badge" }, ev.protocol), badge(ev.state),
            ev.state === "running" ? h("span", { class: "small muted" }, `${Math.round((ev.progress || 0) * 100)} %`) : null),
          h("div", { class: "small muted" }, `${nameOf(datasets, ev.dataset_id)} · ${fmtDate(ev.created_at)}`,
            ev.state === "failed" ? h("span", { style: { color: "var(--bad)" } }, ` · ${ev.error || "failed"}`) : headline(ev) ? ` · ${headline(ev)}` : "",
            (ev.result?.warnings || []).length ? h("span", { class: "warn-tag", title: ev.result.warnings.join("\n") }, " · ⚠ see warnings") : null))));
    }
    compareBtn.disabled = compareIds.length !== 2;
  };
  const loadEvaluationsQuick = () => { compareBtn.disabled = compareIds.length !== 2; for (const tr of listBody.querySelectorAll("tr[data-evaluation]")) { const cb = tr.querySelector("input"); if (cb) cb.checked = compareIds.includes(tr.dataset.evaluation); } };

  const showOne = async (id) => {
    current = id;
    // the address names the result shown: a link to it opens it
    if (location.hash !== `#/evaluation/${encodeURIComponent(id)}`) history.replaceState(null, "", `#/evaluation/${encodeURIComponent(id)}`);
    for (const tr of listBody.querySelectorAll("tr[data-evaluation]")) tr.classList.toggle("selected", tr.dataset.evaluation === id);
    destroyCharts();
    clear(view);
    const err = errorSlot();
    view.append(err);
    try {
      const ev = await get(`/api/evaluations/${encodeURIComponent(id)}`);
      if (stopped || current !== id) return;
      clear(view);
      view.append(h("div", { class: "row" }, h("h2", { style: { margin: 0 } }, `${nameOf(models, ev.model_id)} on ${nameOf(datasets, ev.dataset_id)}`), badge(ev.protocol), badge(ev.state),
        h("span", { class: "spacer" }), h("a", { class: "small", href: `#/evaluation/${encodeURIComponent(ev.id)}`, title: "a link to this result" },
          `${ev.id}${ev.protocol === "streams" && ev.params && ev.params.repeats ? ` · ${ev.params.repeats} repeats` : ""}`)));
      if (ev.state === "failed") view.append(h("div", { class: "msg error" }, ev.error || "evaluation failed"));
      else if (!FINISHED.has(ev.state)) view.append(h("div", { class: "muted" }, "Still running…"));
      else view.append(renderResult(ev, charts));
    } catch (e) { err.show(e); }
  };

  const showCompare = async () => {
    if (compareIds.length !== 2) return;
    current = null;
    destroyCharts();
    clear(view);
    const err = errorSlot();
    view.append(h("h2", {}, "Side by side"), err);
    try {
      const evs = await Promise.all(compareIds.map((id) => get(`/api/evaluations/${encodeURIComponent(id)}`)));
      compareBars(view, evs, evs.map((ev) => `${nameOf(models, ev.model_id)} (${ev.protocol})`), charts);
      const grid = h("div", { class: "grid cols-2 compare", style: { marginTop: "14px" } });
      for (const ev of evs) {
        grid.append(h("div", { class: "compare-col" },
          h("div", { class: "row" }, h("b", {}, nameOf(models, ev.model_id)), badge(ev.protocol)),
          h("div", { class: "small muted" }, `${nameOf(datasets, ev.dataset_id)} · ${fmtDate(ev.created_at)}`),
          renderResult(ev, charts, { compact: true })));
      }
      view.append(grid);
    } catch (e) { err.show(e); }
  };

  const followJob = (job, evId, label) => {
    const bar = progressBar(0);
    const line = h("div", { class: "small muted" });
    const cancel = h("button", { class: "btn danger", onclick: () => post(`/api/jobs/${encodeURIComponent(job.id)}/cancel`).catch((e) => runErr.show(e)) }, "Cancel");
    const row = h("div", { class: "row", style: { marginTop: "8px" } }, h("b", {}, label), h("div", { style: { flex: 1 } }, bar, line), cancel);
    jobsBox.append(row);
    const picksAtStart = picks;
    const stop = watchJob(job.id, (j, e) => {
      if (stopped) return;
      if (e) { line.textContent = e.message; return; }
      bar.set(j.progress || 0, j.state === "queued");
      line.textContent = `${j.state} · ${Math.round((j.progress || 0) * 100)} %${j.message ? ` — ${j.message}` : ""}`;
      if (FINISHED.has(j.state)) {
        cancel.remove();
        if (j.state === "failed") row.append(h("div", { class: "msg error", style: { width: "100%" } }, j.error || "failed"));
        loadEvaluations().then(() => { if (j.state === "succeeded" && evId && picks === picksAtStart) showOne(evId); });
        setTimeout(() => row.remove(), j.state === "succeeded" ? 4000 : 30000);
      }
    });
    stopJobs.push(stop);
  };

  runBtn.addEventListener("click", async () => {
    runErr.clear();
    if (!modelSel.value) { runErr.show(new Error("Train or import a model first.")); return; }
    if (!dsSel.value) { runErr.show(new Error("Choose a dataset (create one on the Training page).")); return; }
    const protocols = [protoRec.checked && "recognition", protoStr.checked && "streams", protoCont.checked && "continuous"].filter(Boolean);
    if (!protocols.length) { runErr.show(new Error("Tick at least one protocol.")); return; }
    const m = models.find((x) => String(x.id) === modelSel.value);
    const d = datasets.find((x) => String(x.id) === dsSel.value);
    for (const protocol of protocols) {
      try {
        const resp = await post("/api/evaluations", { model_id: m ? m.id : modelSel.value, dataset_id: d ? d.id : dsSel.value, protocol, repeats: Number(repeats.value) || 1, seed: Number(seed.value) || 0 });
        const job = resp.job || resp;
        const evId = resp.evaluation?.id ?? resp.evaluation_id ?? job.target_id ?? job.result?.evaluation_id;
        followJob(job, evId, protocol);
      } catch (e) { runErr.show(e); }
    }
    loadEvaluations();
  });

  root.append(h("div", { class: "grid side-left" },
    h("div", {},
      h("div", { class: "panel" }, h("h2", {}, "Run an evaluation"),
        h("div", { class: "form-grid two" }, h("label", { class: "field" }, "model", modelSel), h("label", { class: "field" }, "dataset (its test split)", dsSel)),
        h("div", { class: "row", style: { margin: "10px 0" } },
          h("label", { class: "row small", title: "trimmed test clips: accuracy and confusion matrix" }, protoRec, "recognition"),
          h("label", { class: "row small", title: "test clips concatenated into random streams: Ward metrics and latency" }, protoStr, "streams"),
          h("label", { class: "row small", title: "each test recording run as it was made (no concatenation), time outside its segments negative: Ward metrics and latency" }, protoCont, "continuous"),
          h("label", { class: "row small" }, "repeats", repeats), h("label", { class: "row small" }, "seed", seed)),
        h("div", { class: "row" }, runBtn), runErr, jobsBox),
      h("div", { class: "panel" }, h("div", { class: "row" }, h("h2", { style: { margin: 0 } }, "Evaluations"), h("span", { class: "spacer" }), compareBtn),
        listErr, h("div", { class: "table-wrap", style: { maxHeight: "420px" } }, h("table", { class: "eval-list" }, listBody)))),
    view));
  view.append(h("h2", {}, "Results"), h("p", { class: "muted" }, "Run an evaluation or pick one from the list. Tick two to compare them side by side."));

  const isEvaluation = wanted && (await get("/api/evaluations").then((d) => asList(d, "evaluations").some((e) => String(e.id) === wanted)).catch(() => false));
  if (wanted && !isEvaluation) preModel = wanted;
  await loadAll();
  await loadEvaluations();
  const firstDone = isEvaluation ? evaluations.find((e) => String(e.id) === wanted) : evaluations.find((e) => e.state === "succeeded");
  if (firstDone) showOne(firstDone.id);
  for (const ev of evaluations) if (!FINISHED.has(ev.state) && ev.job_id) followJob({ id: ev.job_id }, ev.id, ev.protocol);
  return () => { stopped = true; destroyCharts(); for (const s of stopJobs) s(); };
}
