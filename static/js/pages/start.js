// Start: where a new user begins, and where the work stands: upload clips -> label them -> build a
// dataset and train -> evaluate -> go live. Each step says what exists already and links to its page;
// the first step not done yet is marked as the next one.
import { asList, get } from "../api.js";
import { clear, errorSlot, h } from "../ui.js";
import { headline } from "./evaluation.js";

export const title = "Start";

export async function mount(root) {
  const err = errorSlot();
  const steps = h("ol", { class: "steps", "data-testid": "steps" });
  root.append(h("div", { class: "start" },
    h("h1", {}, "Gesture recognition for a robot, from your own clips"),
    h("p", { class: "muted lead" }, "Skeletons and track ids come from any video; gesture models are trained on clips you label, "
      + "measured on clips they never saw, and switched live without dropping a stream. Two shipped models "
      + "already detect bowing, clapping, drinking, jumping and waving: research, the default, learnt from real recordings "
      + "(for non-commercial research use only), and synthetic, from synthetic data only (no third-party terms)."),
    err, steps));
  let data;
  try {
    const [clips, datasets, models, evaluations, sources] = await Promise.all([
      get("/api/clips").then((d) => asList(d, "clips")), get("/api/datasets").then((d) => asList(d, "datasets")),
      get("/api/models").then((d) => asList(d, "models")), get("/api/evaluations").then((d) => asList(d, "evaluations")),
      get("/api/sources").then((d) => asList(d, "sources")).catch(() => [])]);
    data = { clips, datasets, models, evaluations, sources };
  } catch (e) { err.show(e); return null; }
  const { clips, datasets, models, evaluations, sources } = data;
  const ready = clips.filter((c) => c.state === "ready");
  const labelled = ready.filter((c) => c.segments > 0);
  const trained = models.filter((m) => m.origin !== "default");
  const done = evaluations.filter((e) => e.state === "succeeded")
    .sort((a, b) => String(b.created_at).localeCompare(String(a.created_at)));
  const active = models.find((m) => m.active);
  const firstUnlabelled = ready.find((c) => !c.segments);
  const items = [
    { key: "upload", title: "Upload a clip", href: "#/clips", action: "Upload clips",
      text: "A video (MP4, AVI, MKV, MOV, WebM) or a skeleton file; skeletons and track ids are extracted in the background.",
      status: clips.length ? `${clips.length} clip${clips.length === 1 ? "" : "s"}, ${ready.length} ready` : "no clips yet", ok: ready.length > 0 },
    { key: "label", title: "Label the gestures", href: firstUnlabelled ? `#/label/${encodeURIComponent(firstUnlabelled.id)}` : "#/label", action: "Label",
      text: "Play a clip with its skeletons over the video and mark, per person, where each gesture starts and ends.",
      status: `${labelled.length} of ${ready.length} ready clips labelled (${labelled.reduce((a, c) => a + c.segments, 0)} segments)`, ok: labelled.length > 0 },
    { key: "train", title: "Build a dataset and train", href: "#/training", action: "Train",
      text: "Pick labelled clips, split them into train and test, and train a model (the measured defaults are filled in).",
      status: `${datasets.length} dataset${datasets.length === 1 ? "" : "s"}, ${trained.length} trained model${trained.length === 1 ? "" : "s"}`, ok: trained.length > 0 },
    { key: "evaluate", title: "Evaluate on clips it never saw", href: done.length ? `#/evaluation/${encodeURIComponent(done[0].id)}` : "#/evaluation",
      action: done.length ? "Latest result" : "Evaluate",
      text: "The paper's protocol (test clips joined into streams) and your recordings as they are: per-gesture rates with their 95 % intervals.",
      status: done.length ? `${done.length} evaluation${done.length === 1 ? "" : "s"}; latest: ${headline(done[0]) || done[0].state}` : "no evaluations yet", ok: done.length > 0 },
    { key: "live", title: "Go live", href: "#/live", action: "Live",
      text: "Activate a model, then watch a camera or a video on the server, or stream this browser's webcam; events come with each person's track id.",
      status: `active model: ${active ? `${active.name} (${(active.labels || []).join(", ")})` : "none"} · ${sources.length} server source${sources.length === 1 ? "" : "s"}`,
      ok: sources.length > 0 },
  ];
  const next = items.find((it) => !it.ok);
  clear(steps);
  items.forEach((it, i) => {
    steps.append(h("li", { class: `step${it.ok ? " done" : ""}${it === next ? " next" : ""}`, dataset: { step: it.key } },
      h("div", { class: "num" }, it.ok ? "✓" : String(i + 1)),
      h("div", { class: "body" }, h("div", { class: "row" }, h("b", {}, it.title), it === next ? h("span", { class: "badge state-running" }, "next") : null),
        h("div", { class: "small" }, it.text), h("div", { class: "small muted status" }, it.status)),
      h("a", { class: `btn${it === next ? " primary" : ""}`, href: it.href }, `${it.action} →`)));
  });
  return null;
}
