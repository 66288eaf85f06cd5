// Models: list (labels, joint set, what each was trained on, whether it can run on the camera),
// activate, export (zip), import, delete.
import { asList, del, download, get, post, uploadFile } from "../api.js";
import { badge, clear, errorSlot, fmtDate, fmtNum, h, progressBar, toast } from "../ui.js";

export const title = "Models";

export async function mount(root) {
  const body = h("tbody");
  const listErr = errorSlot();
  const importInput = h("input", { type: "file", accept: ".zip,application/zip", hidden: true });
  const importErr = errorSlot();
  const importBar = progressBar(0);
  importBar.hidden = true;
  const detail = h("div", { class: "panel model-detail" }, h("h2", {}, "Details"), h("p", { class: "muted" }, "Pick a model to see its parameters and training summary."));
  let models = [];
  let selected = null;

  // what a model was trained on, in a line: clips, examples, per label
  const trainedOn = (m) => {
    const t = m.summary || {};
    if (!t.examples) return m.origin === "default" ? "the shipped model: synthetic data only" : "";
    const per = t.per_label ? Object.entries(t.per_label).map(([l, n]) => `${l} ${n}`).join(", ") : "";
    const clips = t.sequences != null ? `${t.sequences} clips, ` : "";
    return `${clips}${t.examples} examples${per ? ` (${per})` : ""}`;
  };

  const summaryLine = (m) => {
    const parts = [];
    if (m.params?.variant) parts.push(m.params.variant);
    if (m.params?.codebook_size) parts.push(`K ${m.params.codebook_size}`);
    const acc = m.metrics?.accuracy ?? m.summary?.accuracy ?? m.summary?.train_accuracy;
    if (typeof acc === "number") parts.push(`accuracy ${fmtNum(acc * 100, 1)} %`);
    return parts.join(" · ");
  };

  const kv = (obj) => {
    const rows = Object.entries(obj || {}).filter(([, v]) => v === null || typeof v !== "object");
    if (!rows.length) return h("div", { class: "muted small" }, "—");
    return h("table", { class: "kv" }, h("tbody", {}, rows.map(([k, v]) => h("tr", {}, h("th", {}, k.replace(/_/g, " ")), h("td", { class: "mono" }, typeof v === "number" && !Number.isInteger(v) ? fmtNum(v, 4) : String(v))))));
  };

  const showDetail = (m) => {
    selected = m.id;
    for (const tr of body.querySelectorAll("tr[data-model]")) tr.classList.toggle("selected", tr.dataset.model === String(m.id));
    clear(detail);
    // append() writes a null as the text "null": leave out the parts a model does not have
    detail.append(...[h("div", { class: "row" }, h("h2", { style: { margin: 0 } }, m.name || m.id), m.active ? badge("active") : null, badge(m.origin || "model")),
      h("div", { class: "small muted", style: { margin: "4px 0 10px" } }, `${m.id} · ${m.joint_set || ""} · ${fmtDate(m.created_at)}`),
      m.live_problem ? h("div", { class: "msg warn", "data-testid": "live-problem" }, `Cannot run on the camera: ${m.live_problem}.`) : null,
      h("h3", {}, "Labels"), h("div", {}, (m.labels || []).join(", ") || "—"),
      h("h3", {}, "Trained on"), h("div", { class: "small" }, trainedOn(m) || "—", m.dataset_id ? ` · dataset ${m.dataset_id}` : ""),
      // a model learnt from third-party recordings carries their terms (the research model: research use only)
      m.summary?.terms ? h("div", { class: "msg warn small", "data-testid": "model-terms" }, `Terms: ${m.summary.terms}`) : null,
      (m.summary?.warnings || []).length ? h("div", { class: "msg warn small" }, h("b", {}, "Training warnings:"),
        h("ul", {}, m.summary.warnings.map((w) => h("li", {}, w)))) : null,
      h("h3", {}, "Parameters"), kv(m.params),
      h("h3", {}, "Training summary"), kv(m.summary),
      Object.keys(m.metrics || {}).length ? [h("h3", {}, "Metrics"), kv(m.metrics)] : null,
      h("div", { class: "row", style: { marginTop: "12px" } }, h("a", { class: "btn", href: `#/evaluation/${encodeURIComponent(m.id)}` }, "Evaluate →"))].flat().filter(Boolean));
  };

  const load = async () => {
    try {
      models = asList(await get("/api/models"), "models");
      listErr.clear();
    } catch (e) { listErr.show(e); return; }
    clear(body);
    if (!models.length) body.append(h("tr", {}, h("td", { colspan: 6, class: "muted" }, "No models.")));
    for (const m of models) {
      const rowErr = errorSlot();
      const activate = async (force) => {
        try {
          await post(`/api/models/${encodeURIComponent(m.id)}/activate${force ? "?force=true" : ""}`);
          toast(`${m.name} is now active`, "ok"); window.dispatchEvent(new CustomEvent("model-changed")); load();
        } catch (err) {
          rowErr.show(err);
          if (err.status === 409 && m.live_problem && !force) {
            rowErr.append(h("div", { class: "row", style: { marginTop: "6px" } }, h("button", { class: "btn sm danger", onclick: (ev) => { ev.stopPropagation(); activate(true); } },
              "Activate anyway"), h("span", { class: "small" }, "for a client that sends its own skeletons of these joints")));
          }
        }
      };
      const act = h("button", { class: "btn sm", disabled: m.active, title: m.live_problem ? `cannot run on the camera: ${m.live_problem}` : "Live streams switch to it at their next frame",
        onclick: (e) => { e.stopPropagation(); activate(false); } }, m.active ? "Active" : "Activate");
      const exp = h("button", { class: "btn sm", onclick: async (e) => {
        e.stopPropagation();
        try { await download(`/api/models/${encodeURIComponent(m.id)}/export`, `${(m.name || m.id).replace(/[^\w.-]+/g, "_")}.zip`); }
        catch (err) { rowErr.show(err); }
      } }, "Export");
      const rm = h("button", { class: "btn sm danger", disabled: m.active, title: m.active ? "the active model cannot be deleted" : "delete", onclick: async (e) => {
        e.stopPropagation();
        if (!confirm(`Delete model “${m.name}”?`)) return;
        try { await del(`/api/models/${encodeURIComponent(m.id)}`); toast(`Deleted ${m.name}`); if (selected === m.id) selected = null; load(); }
        catch (err) { rowErr.show(err); }
      } }, "Delete");
      body.append(h("tr", { class: `clickable${selected === m.id ? " selected" : ""}${m.active ? " is-active" : ""}`, dataset: { model: m.id }, onclick: () => showDetail(m) },
        h("td", {}, h("div", { class: "clip-name" }, m.name || m.id, m.active ? h("span", { class: "active-tag" }, "  ● active") : null), h("div", { class: "small muted" }, summaryLine(m)),
          h("div", { class: "small muted", "data-testid": "trained-on" }, trainedOn(m))),
        h("td", { class: "small" }, (m.labels || []).join(", ")),
        h("td", { class: "small" }, m.joint_set || "", m.live_problem ? h("div", { class: "badge state-failed", title: m.live_problem }, "not live") : null),
        h("td", {}, badge(m.origin || "")),
        h("td", { class: "small muted" }, fmtDate(m.created_at)),
        h("td", {}, h("div", { class: "row nowrap" }, act, exp, rm), rowErr)));
    }
    const sel = models.find((m) => m.id === selected) || models.find((m) => m.active);
    if (sel) showDetail(sel);
  };

  importInput.addEventListener("change", async () => {
    const f = importInput.files[0];
    importInput.value = "";
    if (!f) return;
    importErr.clear();
    importBar.hidden = false;
    try {
      const m = await uploadFile("/api/models/import", f, { onProgress: (p) => importBar.set(p) });
      toast(`Imported ${m?.name || f.name}`, "ok");
      if (m && m.id) selected = m.id;
      load();
    } catch (e) { importErr.show(e); }
    importBar.hidden = true;
  });

  root.append(h("div", { class: "grid side-right" },
    h("div", { class: "panel" },
      h("div", { class: "row" }, h("h2", { style: { margin: 0 } }, "Gesture models"), h("span", { class: "spacer" }),
        h("button", { class: "btn", onclick: () => importInput.click() }, "Import .zip…"), importInput, h("button", { class: "btn", onclick: load }, "Refresh")),
      importBar, importErr, listErr,
      h("div", { class: "table-wrap", style: { marginTop: "8px" } }, h("table", {},
        h("thead", {}, h("tr", {}, h("th", {}, "model"), h("th", {}, "labels"), h("th", {}, "joints"), h("th", {}, "origin"), h("th", {}, "created"), h("th", {}, ""))), body))),
    detail));
  await load();
  return null;
}
