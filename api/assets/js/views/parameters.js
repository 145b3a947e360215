// Tuned parameters, one row per parameter set × segment: σ²g, σ²bg, τg, σ²a, ζ (κ for the
// complementary filter), the Markovian filter's joint variances σ²e, a tuned p_θ, and the
// training RMSE. Values the GA left on a bound of the search space are flagged. The same
// table serves one study (its tab) and every study (`GET /api/parameters`, filterable).

import { get } from "../api.js";
import { choiceForm, h, fmt, fmtParam, label, selectField } from "../dom.js";

const FILTERS = ["local", "matricial", "markovian", "complementary", "complementary-pi", "soft", "lp-local", "local-rts", "matricial-rts", "soft-rts", "lp-local-rts"];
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

/** The tab of one study. */
export async function renderStudy(root, { id }, ctx) {
  const [sets, trials] = await Promise.all([get(`/api/parameters?study=${id}`, ctx), get("/api/trials", ctx)]);
  root.append(
    h("p", { class: "lead" }, "The parameter sets the GA tuned on each optimisation start, per segment. ⚑ marks a value on a bound of the search space."),
    h("div", { class: "table-wrap" }, table(sets, segmentsByTrial(trials), { showStudy: false })),
  );
}

/** Tuned parameters across studies, filtered by the service (filter, calibration, trial, study) and by segment here. */
export async function renderAll(root, _match, ctx) {
  const q = ctx.query;
  const trials = await get("/api/trials", ctx);
  const query = new URLSearchParams();
  for (const key of ["filter", "calibration", "trial", "study"]) if (q.get(key)) query.set(key, q.get(key));
  const sets = await get(`/api/parameters${query.size ? `?${query}` : ""}`, ctx);
  const segments = segmentsByTrial(trials);
  const segment = q.get("segment") || "";
  const calibrations = [...new Set(trials.flatMap((t) => (t.summary.calibrations || []).map((c) => c.name)))];
  const segmentNames = [...new Set(trials.flatMap((t) => t.summary.segments || []))];

  const all = { all: "all" };
  const form = choiceForm(
    "#/parameters",
    { dataset: { testid: "parameter-filter" } },
    selectField("filter", FILTERS.map((f) => [f, label(f)]), q.get("filter") || "", all),
    selectField("calibration", calibrations.map((c) => [c, c]), q.get("calibration") || "", all),
    selectField("segment", segmentNames.map((s) => [s, s]), segment, all),
    selectField("trial", trials.map((t) => [t.id, `${t.id}: ${t.name}`]), q.get("trial") || "", all),
    h("label", {}, "study", h("input", { type: "number", name: "study", min: 1, value: q.get("study") || "", placeholder: "any" })),
  );
  root.append(
    h("h1", {}, "Tuned parameters"),
    h("p", { class: "lead" }, "Every parameter set tuned by a completed study, as served by GET /api/parameters. ⚑ marks a value on a bound of the search space."),
    form,
    h("div", { class: "table-wrap" }, table(sets, segments, { showStudy: true, segment })),
  );
}

function segmentsByTrial(trials) {
  return new Map(trials.map((t) => [t.id, t.summary.segments || []]));
}

function table(sets, segmentsOf, { showStudy, segment = "" }) {
  const rows = parameterRows(sets, segmentsOf, segment);
  return h("div", {}, h("p", { class: "small muted", dataset: { testid: "parameter-count" } }, `${sets.length} parameter sets, ${rows.length} rows.`), rowsTable(rows, showStudy));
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
    ["Filter", ""], ["Calibration", ""], ["Start", "num"], ["Segment", ""],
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
          h("td", { class: "num" }, set.start + 1),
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
