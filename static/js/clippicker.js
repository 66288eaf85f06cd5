// A searchable clip picker: a text field that lists the clips whose name holds what is typed (at most
// `limit` of them), for datasets of hundreds of clips where a <select> or a list of buttons grows into
// a page of its own. Up/Down move in the list, Enter picks, Esc closes.
import { h } from "./ui.js";

export function clipPicker(clips, { current = null, onPick, limit = 30, placeholder = "search clips by name…" } = {}) {
  const input = h("input", { type: "search", placeholder, "aria-label": "search clips", autocomplete: "off", class: "picker-input" });
  const list = h("div", { class: "picker-list", role: "listbox", hidden: true });
  const root = h("div", { class: "picker" }, input, list);
  const cur = clips.find((c) => String(c.id) === String(current));
  if (cur) input.value = cur.name || cur.id;
  let shown = [];
  let at = -1;
  const matches = () => {
    const q = input.value.trim().toLowerCase();
    const all = q && !(cur && q === String(cur.name || cur.id).toLowerCase()) ? clips.filter((c) => String(c.name || c.id).toLowerCase().includes(q)) : clips;
    return { all, top: all.slice(0, limit) };
  };
  const render = () => {
    const { all, top } = matches();
    shown = top;
    at = Math.min(at, shown.length - 1);
    list.replaceChildren(...top.map((c, i) => h("div", { class: `picker-item${i === at ? " on" : ""}${String(c.id) === String(current) ? " current" : ""}`,
      role: "option", dataset: { clipId: c.id }, onmousedown: (e) => { e.preventDefault(); pick(c); } },
    h("span", { class: "name" }, c.name || c.id), h("span", { class: "small muted" }, ` ${c.frames ?? "?"} frames${c.segments ? ` · ${c.segments} labelled` : ""}`))),
    all.length > top.length ? h("div", { class: "small muted picker-more" }, `${all.length - top.length} more: type to narrow`) : null,
    !all.length ? h("div", { class: "small muted picker-more" }, "no clip matches") : null);
    list.hidden = false;
  };
  const pick = (c) => { list.hidden = true; input.value = c.name || c.id; input.blur(); if (onPick) onPick(c); };
  input.addEventListener("focus", () => { input.select(); render(); });
  input.addEventListener("input", () => { at = 0; render(); });
  input.addEventListener("blur", () => { list.hidden = true; });
  input.addEventListener("keydown", (e) => {
    if (e.key === "ArrowDown" || e.key === "ArrowUp") { e.preventDefault(); at = Math.max(0, Math.min(shown.length - 1, at + (e.key === "ArrowDown" ? 1 : -1))); render(); }
    else if (e.key === "Enter") { e.preventDefault(); if (shown[Math.max(0, at)]) pick(shown[Math.max(0, at)]); }
    else if (e.key === "Escape") { list.hidden = true; input.blur(); }
  });
  return root;
}
