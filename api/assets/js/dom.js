// Small DOM and formatting helpers shared by the views.

/** Create an element: h("td", {class: "num", dataset: {row: "x"}}, "text", child, …). */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs || {})) {
    if (value === undefined || value === null || value === false) continue;
    if (key === "dataset") Object.assign(el.dataset, value);
    else if (key === "class") el.className = value;
    else if (key.startsWith("on") && typeof value === "function") el.addEventListener(key.slice(2), value);
    else if (key in el && typeof value !== "string") el[key] = value;
    else el.setAttribute(key, value === true ? "" : value);
  }
  for (const child of children.flat(Infinity)) {
    if (child === undefined || child === null || child === false) continue;
    el.append(child instanceof Node ? child : String(child));
  }
  return el;
}

/**
 * A labelled <select> of `[value, text]` options with `selected` chosen; `all`, when given,
 * is the text of a leading option with the empty value (no choice).
 */
export function selectField(name, options, selected, { all } = {}) {
  return h(
    "label",
    {},
    name.replace("_", " "),
    h(
      "select",
      { name },
      all === undefined ? null : h("option", { value: "" }, all),
      options.map(([value, text]) => h("option", { value, selected: String(value) === String(selected) }, text)),
    ),
  );
}

/**
 * A form of choices that navigates to `route?choices` as soon as one changes, so that every
 * view state has its own (bookmarkable) address; empty choices are left out.
 */
export function choiceForm(route, attrs, ...fields) {
  const form = h(
    "form",
    {
      class: "card inline",
      ...attrs,
      onchange: () => {
        const next = new URLSearchParams();
        for (const [key, value] of new FormData(form)) if (value) next.set(key, value);
        location.hash = next.size ? `${route}?${next}` : route;
      },
      onsubmit: (e) => e.preventDefault(),
    },
    ...fields,
  );
  return form;
}

export function clear(el) {
  while (el.firstChild) el.firstChild.remove();
  return el;
}

/** A number for a table: fixed decimals, or an en dash for a missing value. */
export function fmt(value, digits = 2) {
  return value === null || value === undefined || Number.isNaN(value) ? "–" : Number(value).toFixed(digits);
}

/** A parameter value: variances span many decades, so significant digits. */
export function fmtParam(value) {
  if (value === null || value === undefined) return "–";
  const a = Math.abs(value);
  return a !== 0 && (a < 1e-3 || a >= 1e4) ? value.toExponential(3) : Number(value.toPrecision(4)).toString();
}

export function fmtP(p) {
  if (p === null || p === undefined || Number.isNaN(p)) return "–";
  return p < 0.001 ? "< .001" : p.toFixed(3).replace(/^0/, "");
}

export function fmtTime(ms) {
  return ms ? new Date(ms).toLocaleString() : "–";
}

export function errorBox(error) {
  const lines = [error.message || String(error)];
  for (const p of error.problems || []) {
    const where = [p.file, p.field, p.column, p.rows ? `${p.rows.length === 1 ? "row" : "rows"} ${p.rows.join(", ")}` : null].filter(Boolean).join(" · ");
    lines.push(`• ${where ? where + ": " : ""}${p.message}`);
  }
  return h("div", { class: "error", dataset: { testid: "error" } }, lines.join("\n"));
}

export function stateBadge(state) {
  return h("span", { class: `state ${state}`, dataset: { testid: "state" } }, state);
}

/** The filters in display order, with their labels. */
export const FILTER_LABELS = {
  local: "Local",
  matricial: "Matricial",
  markovian: "Markovian",
  complementary: "Complementary",
  "complementary-pi": "Complementary PI",
  soft: "Soft",
  "lp-local": "LP Local",
  "local-rts": "Local RTS",
  "matricial-rts": "Matricial RTS",
  "soft-rts": "Soft RTS",
  "lp-local-rts": "LP Local RTS",
  "gyro-only": "Gyro-only",
  "accel-only": "Accel-only",
  vqf: "VQF",
};

export function label(method) {
  return FILTER_LABELS[method] || method;
}
