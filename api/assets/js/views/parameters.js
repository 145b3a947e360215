// Tuned parameters. First a summary per filter × calibration × segment — the median and the
// spread (min–max) over the optimisation starts of each parameter, as a table and as plots
// on a log axis for the variances and τg (they span decades) — then the raw rows, one per
// parameter set × segment: σ²g, σ²bg, τg, σ²a, ζ (κ for the complementary filter), the
// Markovian filter's joint variances σ²e, a tuned p_θ, and the training RMSE, with starts
// numbered from 0 as the API numbers them. Values the GA left on a bound of the search space
// are flagged. The same view serves one study (its tab) and every study (`GET
// /api/parameters`, filterable).

import { get, getList } from "../api.js";
import { choiceForm, h, fmt, fmtParam, label, selectField, tableBlock, TUNED_FILTERS } from "../dom.js";
import { COLORS, plot } from "../charts.js";

const COLUMNS = [
  ["sigma2_g", "σ²g (deg²/s)"],
  ["sigma2_bg", "σ²bg (deg²/s³)"],
  ["tau_g", "τg (s)"],
  ["sigma2_a", "σ²a (deg²)"],
  ["zeta", "ζ (m/s²)"],
  ["kappa", "κ"],
  ["ki", "kᵢ (1/s²)"],
  ["rho0", "ρ₀ (m/s²)"],
  ["omega0", "ω₀ (deg/s)"],
];
/** Parameters drawn on a log axis. */
const LOG = new Set(["sigma2_g", "sigma2_bg", "tau_g", "sigma2_a"]);

/** The tab of one study. */
export async function renderStudy(root, { id }, ctx) {
  const [sets, trials] = await Promise.all([getList(`/api/parameters?study=${id}`, ctx), getList("/api/trials", ctx)]);
  root.append(
    h("p", { class: "lead" }, "The parameter sets the GA tuned on each optimisation start, per segment: summarised first, then every row. ⚑ marks a value on a bound of the search space."),
  );
  table(root, sets, segmentsByTrial(trials), { showStudy: false, ctx, file: `study-${id}` });
}

/** Tuned parameters across studies, filtered by the service (filter, calibration, trial, study) and by segment here. */
export async function renderAll(root, _match, ctx) {
  const q = ctx.query;
  const trials = await getList("/api/trials", ctx);
  const query = new URLSearchParams();
  for (const key of ["filter", "calibration", "trial", "study"]) if (q.get(key)) query.set(key, q.get(key));
  const sets = await getList(`/api/parameters${query.size ? `?${query}` : ""}`, ctx);
  const segments = segmentsByTrial(trials);
  const segment = q.get("segment") || "";
  const calibrations = [...new Set(trials.flatMap((t) => (t.summary.calibrations || []).map((c) => c.name)))];
  const segmentNames = [...new Set(trials.flatMap((t) => t.summary.segments || []))];

  const all = { all: "all" };
  const form = choiceForm(
    "#/parameters",
    { dataset: { testid: "parameter-filter" } },
    selectField("filter", TUNED_FILTERS.map((f) => [f, label(f)]), q.get("filter") || "", all),
    selectField("calibration", calibrations.map((c) => [c, c]), q.get("calibration") || "", all),
    selectField("segment", segmentNames.map((s) => [s, s]), segment, all),
    selectField("trial", trials.map((t) => [t.id, `${t.id}: ${t.name}`]), q.get("trial") || "", all),
    h("label", {}, "study", h("input", { type: "number", name: "study", min: 1, value: q.get("study") || "", placeholder: "any" })),
  );
  root.append(
    h("h1", {}, "Tuned parameters"),
    h("p", { class: "lead" }, "Every parameter set tuned by a completed study, as served by GET /api/parameters. ⚑ marks a value on a bound of the search space."),
    form,
  );
  table(root, sets, segments, { showStudy: true, segment, ctx, file: "parameters" });
}

function segmentsByTrial(trials) {
  return new Map(trials.map((t) => [t.id, t.summary.segments || []]));
}

function table(root, sets, segmentsOf, { showStudy, segment = "", ctx, file }) {
  const rows = parameterRows(sets, segmentsOf, segment);
  const groups = summarise(rows);
  const columns = COLUMNS.filter(([key]) => groups.some((g) => g.values[key]));
  root.append(
    h("p", { class: "small muted", dataset: { testid: "parameter-count" } }, `${sets.length} parameter sets, ${rows.length} rows, ${groups.length} filter × calibration × segment groups.`),
    h("h2", {}, "Summary: median and spread over the starts"),
    tableBlock(summaryTable(groups, columns), { filename: `${file}-parameter-summary.csv` }),
  );
  const grid = h("div", { class: "grid2" });
  root.append(grid);
  for (const [key, title] of columns) summaryPlot(grid, key, title, groups, ctx);
  root.append(
    h("details", { class: "card", open: showStudy, dataset: { testid: "raw-parameters" } },
      h("summary", {}, `Every tuned parameter set (${rows.length} rows; starts numbered from 0, as the API numbers them)`),
      tableBlock(rowsTable(rows, showStudy), { filename: `${file}-parameters.csv`, apiCsv: showStudy ? null : `/api/studies/${file.replace("study-", "")}/parameters?format=csv`, apiCsvText: "one row per tuned value (CSV, from the API)" })),
  );
}

function median(sorted) {
  const n = sorted.length;
  return n % 2 ? sorted[(n - 1) / 2] : (sorted[n / 2 - 1] + sorted[n / 2]) / 2;
}

/** The rows grouped by filter × calibration × segment, each parameter's values summarised. */
function summarise(rows) {
  const groups = new Map();
  for (const { set, name, seg, values } of rows) {
    const key = JSON.stringify([set.filter, set.calibration, name]);
    if (!groups.has(key)) groups.set(key, { filter: set.filter, calibration: set.calibration, segment: name, n: 0, raw: {}, rmse: [] });
    const g = groups.get(key);
    g.n += 1;
    g.rmse.push(set.training_rmse_deg);
    for (const [k] of COLUMNS) {
      const v = seg[k] ?? values[k];
      if (typeof v === "number" && Number.isFinite(v)) (g.raw[k] = g.raw[k] || []).push(v);
    }
  }
  const stats = (list) => {
    const sorted = [...list].sort((a, b) => a - b);
    return { median: median(sorted), min: sorted[0], max: sorted[sorted.length - 1], n: sorted.length };
  };
  return [...groups.values()].map((g) => ({
    ...g,
    values: Object.fromEntries(Object.entries(g.raw).map(([k, list]) => [k, stats(list)])),
    training: stats(g.rmse.filter(Number.isFinite)),
  }));
}

function summaryTable(groups, columns) {
  return h(
    "table",
    { class: "data wide", dataset: { testid: "parameter-summary" } },
    h("thead", {}, h("tr", {}, h("th", { class: "sticky" }, "Filter × calibration"), h("th", {}, "Segment"), h("th", { class: "num" }, "Starts"),
      columns.map(([, title]) => h("th", { class: "num" }, title, h("div", { class: "muted small" }, "median [min – max]"))),
      h("th", { class: "num" }, "Training RMSE (deg)", h("div", { class: "muted small" }, "median [min – max]")))),
    h("tbody", {},
      groups.length === 0 ? h("tr", {}, h("td", { colspan: columns.length + 4 }, "No tuned parameters match.")) : null,
      groups.map((g) => h("tr", { dataset: { filter: g.filter, calibration: g.calibration, segment: g.segment } },
        h("th", { class: "sticky", dataset: { csv: `${g.filter} ${g.calibration}` } }, `${label(g.filter)} × ${g.calibration}`), h("td", {}, g.segment), h("td", { class: "num" }, g.n),
        columns.map(([key]) => {
          const s = g.values[key];
          if (!s) return h("td", { class: "num muted" }, "–");
          return h("td", { class: "num", dataset: { key, median: String(s.median), min: String(s.min), max: String(s.max), csv: `${s.median} [${s.min}, ${s.max}]` } },
            fmtParam(s.median), h("span", { class: "muted small" }, ` [${fmtParam(s.min)} – ${fmtParam(s.max)}]`));
        }),
        h("td", { class: "num", dataset: { csv: `${g.training.median} [${g.training.min}, ${g.training.max}]` } }, fmt(g.training.median, 3), h("span", { class: "muted small" }, ` [${fmt(g.training.min, 3)} – ${fmt(g.training.max, 3)}]`))))),
  );
}

/** One parameter: its median per filter × calibration (x) and segment (colour) as a bar, the error bar its min–max. */
function summaryPlot(parent, key, title, groups, ctx) {
  const cells = [...new Set(groups.map((g) => `${label(g.filter)} ${g.calibration}`))];
  const segments = [...new Set(groups.map((g) => g.segment))];
  const log = LOG.has(key) && groups.every((g) => !g.values[key] || g.values[key].min > 0);
  const datasets = segments.map((segment, i) => {
    const of = cells.map((c) => groups.find((g) => `${label(g.filter)} ${g.calibration}` === c && g.segment === segment));
    const color = COLORS[i % COLORS.length];
    return {
      label: segment,
      data: of.map((g) => (g && g.values[key] ? g.values[key].median : null)),
      intervals: of.map((g) => (g && g.values[key] ? [g.values[key].min, g.values[key].max] : null)),
      borderColor: color,
      backgroundColor: `${color}99`,
      borderWidth: 1,
    };
  });
  const chart = plot(parent, `parameter-${key}`, {
    type: "bar",
    data: { labels: cells, datasets },
    options: {
      scales: {
        x: { type: "category", ticks: { autoSkip: false, maxRotation: 60 } },
        y: { type: log ? "logarithmic" : "linear", title: { display: true, text: `${title}${log ? ", log scale" : ""}` } },
      },
      plugins: { tooltip: { callbacks: { label: (item) => `${item.dataset.label}: median ${fmtParam(item.raw)}` } } },
    },
  }, ctx, { title: `${title}: median and min–max over the starts` });
  chart.canvas.parentElement.dataset.scale = log ? "logarithmic" : "linear";
}

function parameterRows(sets, segmentsOf, segment) {
  const rows = [];
  for (const set of sets) {
    const names = segmentsOf.get(set.trial_id) || [];
    const values = set.values || {};
    (values.segments || []).forEach((seg, i) => {
      const name = names[i] || `segment ${i + 1}`;
      if (segment && name !== segment) return;
      rows.push({ set, name, seg, values });
    });
  }
  return rows;
}

function rowsTable(rows, showStudy) {
  // Only the columns some row has a value for (κ only for the complementary filter, σ²e
  // only for the Markovian one, p_θ only when it was tuned).
  const has = (key) => rows.some(({ seg, values }) => seg[key] !== undefined || values[key] !== undefined);
  const columns = COLUMNS.filter(([key]) => has(key));
  const showJoints = has("sigma2_e");
  const showPTheta = has("p_theta");
  const head = [
    ...(showStudy ? [["Study", ""], ["Trial", ""]] : []),
    ["Filter", ""], ["Calibration", ""], ["Start (0-based)", "num"], ["Segment", ""],
    ...columns.map(([, title]) => [title, "num"]),
    ...(showJoints ? [["σ²e per joint (deg²)", "num"]] : []),
    ...(showPTheta ? [["p_θ", "num"]] : []),
    ["Training RMSE (deg)", "num"],
  ];
  return h(
    "table",
    { class: "data", dataset: { testid: "parameters" } },
    h("thead", {}, h("tr", {}, head.map(([t, cls]) => h("th", { class: cls }, t)))),
    h(
      "tbody",
      {},
      rows.length === 0 ? h("tr", {}, h("td", { colspan: head.length }, "No tuned parameters match.")) : null,
      rows.map(({ set, name, seg, values }) => {
        const onBound = (key) => set.at_bounds.includes(`${name}.${key}`) || set.at_bounds.includes(key);
        const cell = (key) => {
          const v = seg[key] ?? values[key];
          if (v === undefined) return h("td", { class: "num muted" }, "–");
          return h("td", { class: "num", title: onBound(key) ? "on a bound of the search space" : null }, fmtParam(v), onBound(key) ? h("span", { class: "flag" }, " ⚑") : null);
        };
        const joints = values.sigma2_e ? values.sigma2_e.map((v) => fmtParam(v)).join(", ") : "–";
        return h(
          "tr",
          { dataset: { filter: set.filter, calibration: set.calibration, segment: name, study: set.study_id } },
          showStudy ? h("td", { class: "num" }, h("a", { href: `#/studies/${set.study_id}/parameters` }, set.study_id)) : null,
          showStudy ? h("td", { class: "nowrap" }, set.trial) : null,
          h("td", {}, label(set.filter)),
          h("td", {}, set.calibration),
          h("td", { class: "num" }, set.start),
          h("td", {}, name),
          columns.map(([key]) => cell(key)),
          showJoints ? h("td", { class: "num small" }, joints) : null,
          showPTheta ? h("td", { class: "num" }, values.p_theta === undefined ? "–" : fmtParam(values.p_theta)) : null,
          h("td", { class: "num" }, fmt(set.training_rmse_deg, 3)),
        );
      }),
    ),
  );
}
