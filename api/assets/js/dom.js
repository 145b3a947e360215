// Small DOM and formatting helpers shared by the views.

import { download, token } from "./api.js";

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

/**
 * A p value, a statistic in [0, 1] such as Mauchly's W, or any number whose small values
 * matter: `digits` decimals, but scientific notation (1.04e-8) once fixed decimals would
 * round a non-zero value to zero or to one significant digit.
 */
export function fmtSmall(value, digits = 3) {
  if (value === null || value === undefined || Number.isNaN(value)) return "–";
  const a = Math.abs(value);
  if (a !== 0 && a < 10 ** (1 - digits)) return value.toExponential(2).replace(/\.?0+e/, "e");
  return value.toFixed(digits);
}

export function fmtP(p) {
  return fmtSmall(p, 3);
}

/** Text with `code` spans (the service's messages quote names in backticks) as <code> elements. */
export function richText(text) {
  return String(text ?? "")
    .split(/`([^`]*)`/)
    .map((part, i) => (i % 2 ? h("code", {}, part) : part.replace(/`/g, "")));
}

/** RFC 4180 CSV of rows of cells. */
export function toCsv(rows) {
  const cell = (v) => {
    const s = v === null || v === undefined ? "" : String(v);
    return /[",\n\r]/.test(s) ? `"${s.replace(/"/g, '""')}"` : s;
  };
  return rows.map((r) => r.map(cell).join(",")).join("\r\n") + "\r\n";
}

/**
 * A rendered table as rows of cells, spans expanded (a cell spanning k columns or rows
 * repeats in each). A cell's `data-value` (the API's exact number) is preferred to its text.
 */
export function tableRows(table) {
  const grid = [];
  [...table.rows].forEach((tr, r) => {
    grid[r] = grid[r] || [];
    let c = 0;
    for (const cell of tr.cells) {
      while (grid[r][c] !== undefined) c++;
      const value = cell.dataset.value ?? cell.dataset.csv ?? cell.textContent.replace(/\s+/g, " ").trim();
      for (let dr = 0; dr < (cell.rowSpan || 1); dr++) {
        grid[r + dr] = grid[r + dr] || [];
        for (let dc = 0; dc < (cell.colSpan || 1); dc++) grid[r + dr][c + dc] = value;
      }
      c += cell.colSpan || 1;
    }
  });
  return grid.map((row) => [...row].map((v) => v ?? ""));
}

/** Save `blob` as `filename` through a temporary link. */
export function saveBlob(blob, filename) {
  const url = URL.createObjectURL(blob);
  const a = h("a", { href: url, download: filename });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}

/** A "CSV" button that downloads `table` (a <table>) as it is shown. */
export function tableCsvButton(table, filename) {
  return h("button", {
    type: "button",
    class: "secondary small",
    dataset: { testid: "table-csv", table: table.dataset.testid || "" },
    title: "Download this table as CSV",
    onclick: () => saveBlob(new Blob([toCsv(tableRows(table))], { type: "text/csv" }), filename),
  }, "CSV");
}

/**
 * A table in its scroll box with a toolbar: `title` (optional), a CSV download of the table
 * as shown, and, when the API serves the same data as CSV, a link to that (`apiCsv`).
 */
export function tableBlock(table, { filename, apiCsv, apiCsvText = "CSV from the API", title } = {}) {
  const bar = h("div", { class: "toolbar" }, title ? h("h3", {}, title) : null, h("span", { class: "spacer" }), tableCsvButton(table, filename));
  if (apiCsv) bar.append(apiCsvLink(apiCsv, filename.replace(/\.csv$/, "-api.csv"), apiCsvText));
  return h("div", { class: "table-block" }, bar, h("div", { class: "table-wrap", tabindex: 0 }, table));
}

/** A link to a CSV the API serves; with a token it downloads through fetch (a link cannot send it). */
export function apiCsvLink(href, filename, text) {
  return h("a", {
    href,
    download: filename,
    class: "small",
    dataset: { testid: "csv" },
    onclick: (e) => {
      if (!token()) return; // a plain link works without a token
      e.preventDefault();
      download(href, filename);
    },
  }, text);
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
  "markovian-rts": "Markovian RTS",
  "soft-rts": "Soft RTS",
  "lp-local-rts": "LP Local RTS",
  "gyro-only": "Gyro-only",
  "accel-only": "Accel-only",
  vqf: "VQF",
};

/** The untuned baselines, reported beside the filters. */
export const BASELINES = ["gyro-only", "accel-only", "vqf"];

/** Whether a method is a baseline rather than a tuned filter. */
export const isBaseline = (method) => BASELINES.includes(method);

/** The tuned filters in display order (every filter has a label above). */
export const TUNED_FILTERS = Object.keys(FILTER_LABELS).filter((m) => !isBaseline(m));

export function label(method) {
  return FILTER_LABELS[method] || method;
}
