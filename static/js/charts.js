// Evaluation pictures: Ward pies (Chart.js, vendored), the Annex 1 table and the confusion heat-map.
import { fmtPct, h } from "./ui.js";

export const POSITIVE = [
  ["tpr", "correct (TP)", "#16a34a"],
  ["uer", "underfill end", "#f59e0b"],
  ["usr", "underfill start", "#fcd34d"],
  ["fr", "fragmenting", "#8b5cf6"],
  ["dr", "deletion", "#dc2626"],
];
export const NEGATIVE = [
  ["tnr", "correct (TN)", "#64748b"],
  ["oer", "overfill end", "#f97316"],
  ["osr", "overfill start", "#fdba74"],
  ["mr", "merge", "#a855f7"],
  ["ir", "insertion", "#e11d48"],
];

const Chart = globalThis.Chart;
if (Chart) {
  Chart.defaults.animation = false;
  Chart.defaults.font.family = "system-ui, sans-serif";
}

export function legend(group) {
  return h("div", { class: "legend" }, group.map(([k, label, c]) => h("span", {}, h("i", { style: { background: c } }), `${k} ${label}`)));
}

// One pie per group; returns the Chart objects so that the caller can destroy them.
export function wardPies(container, label, rates, charts) {
  const card = h("div", { class: "pie-card", dataset: { label } }, h("div", { style: { fontWeight: 600, marginBottom: "4px" } }, label));
  const pair = h("div", { class: "pair" });
  card.append(pair);
  for (const [group, name] of [[POSITIVE, "positive time"], [NEGATIVE, "negative time"]]) {
    const canvas = h("canvas", { role: "img", "aria-label": `${label} ${name}` });
    const cell = h("div", {}, canvas, h("div", { class: "cap" }, name));
    pair.append(cell);
    const values = group.map(([k]) => Math.max(0, Number(rates?.[k]) || 0));
    const sum = values.reduce((a, b) => a + b, 0);
    if (!Chart) { cell.append(h("div", { class: "msg error" }, "chart library missing")); continue; }
    charts.push(new Chart(canvas, {
      type: "pie",
      data: {
        labels: group.map(([k, l]) => `${k} ${l}`),
        datasets: [{ data: sum > 0 ? values : [1, 0, 0, 0, 0].slice(0, values.length), backgroundColor: sum > 0 ? group.map((g) => g[2]) : ["#e5e7eb"], borderWidth: 1 }],
      },
      options: {
        responsive: true,
        maintainAspectRatio: false,
        plugins: {
          legend: { display: false },
          tooltip: { callbacks: { label: (ctx) => `${ctx.label}: ${(ctx.parsed * 100 / (sum || 1)).toFixed(1)} %` } },
        },
      },
    }));
    canvas.dataset.values = JSON.stringify(values);
  }
  container.append(card);
  return card;
}

// The paper's Annex 1 table: one row per class, positive group then negative group, in percent.
export function annexTable(perClass) {
  const labels = Object.keys(perClass || {});
  const groups = [POSITIVE, NEGATIVE];
  const head1 = h("tr", {}, h("th", {}, ""), h("th", { class: "grp", colspan: 5 }, "positive time (%)"), h("th", { class: "grp", colspan: 5 }, "negative time (%)"));
  const head2 = h("tr", {}, h("th", {}, "class"), groups.flat().map(([k, l]) => h("th", { title: l }, k)));
  const body = h("tbody");
  const mean = {};
  for (const lab of labels) {
    const r = perClass[lab] || {};
    body.append(h("tr", { dataset: { label: lab } }, h("td", {}, lab), groups.flat().map(([k]) => {
      const v = Number(r[k]);
      mean[k] = (mean[k] || 0) + (Number.isFinite(v) ? v : 0) / labels.length;
      return h("td", { class: (k === "tpr" || k === "tnr") ? "good" : "" }, fmtPct(Number.isFinite(v) ? v : null));
    })));
  }
  if (labels.length > 1) {
    body.append(h("tr", { style: { fontWeight: 600 } }, h("td", {}, "mean"), groups.flat().map(([k]) => h("td", {}, fmtPct(mean[k])))));
  }
  return h("div", { class: "table-wrap" }, h("table", { class: "annex" }, h("thead", {}, head1, head2), body));
}

// A confusion matrix as a heat-map table (rows: truth, columns: prediction; colour = row share).
export function confusionMatrix(conf) {
  const labels = conf?.labels || [];
  const m = conf?.matrix || [];
  const table = h("table", { class: "confusion", "data-testid": "confusion" });
  // cells shrink for many classes so that the matrix fits a tablet-wide panel
  const cell = Math.max(22, Math.min(44, Math.floor(560 / Math.max(1, labels.length))));
  table.style.setProperty("--cm-cell", `${cell}px`);
  table.style.setProperty("--cm-font", `${cell < 32 ? 10 : 12}px`);
  table.append(h("tr", {}, h("th", { class: "rowh small muted" }, "truth ↓ / predicted →"), labels.map((l) => h("th", { class: "rot" }, h("div", {}, l)))));
  labels.forEach((lab, i) => {
    const row = m[i] || [];
    const total = row.reduce((a, b) => a + (Number(b) || 0), 0) || 1;
    table.append(h("tr", {}, h("th", { class: "rowh" }, lab), labels.map((_, j) => {
      const v = Number(row[j]) || 0;
      const share = v / total;
      const diag = i === j;
      const bg = v === 0 ? "#f3f5f9" : diag ? `rgba(22, 163, 74, ${0.15 + 0.85 * share})` : `rgba(220, 38, 38, ${0.15 + 0.85 * share})`;
      return h("td", { title: `${lab} → ${labels[j]}: ${v} (${(share * 100).toFixed(0)} %)`, style: { background: bg, color: share > 0.55 ? "#fff" : "#1c2430" } }, v ? String(v) : "");
    })));
  });
  return table;
}

// Two evaluations side by side: one grouped bar chart per metric, one bar per class and model.
export function compareBars(container, evs, names, charts) {
  const pcs = evs.map((e) => (e.result && e.result.per_class) || {});
  const labels = [...new Set(pcs.flatMap((p) => Object.keys(p)))];
  const first = pcs.map((p) => Object.values(p)[0]).find(Boolean) || {};
  const metrics = "tpr" in first ? [["tpr", "correct positive time (tpr)"], ["ir", "insertions (ir)"]]
    : "accuracy" in first ? [["accuracy", "per-class accuracy"]] : [];
  const colours = ["#2f6fed", "#f59e0b"];
  const row = h("div", { class: "grid cols-2" });
  for (const [k, title] of metrics) {
    const canvas = h("canvas", { role: "img", "aria-label": `compare ${k}`, dataset: { classes: JSON.stringify(labels) } });
    row.append(h("div", {}, h("div", { class: "small", style: { fontWeight: 600 } }, title), h("div", { class: "chart-box" }, canvas)));
    if (!Chart) continue;
    charts.push(new Chart(canvas, {
      type: "bar",
      data: {
        labels,
        datasets: pcs.map((p, i) => ({ label: names[i], backgroundColor: colours[i], data: labels.map((l) => (p[l] && Number.isFinite(Number(p[l][k])) ? Number(p[l][k]) * 100 : null)) })),
      },
      // every class name under its bars (Chart.js skips every other one when they do not fit flat)
      options: { responsive: true, maintainAspectRatio: false, scales: { x: { ticks: { autoSkip: false, maxRotation: 60, minRotation: 0 } },
        y: { min: 0, max: 100, ticks: { callback: (v) => `${v} %` } } },
        plugins: { legend: { position: "bottom", labels: { boxWidth: 12 } } } },
    }));
  }
  if (metrics.length) container.append(row);
}
