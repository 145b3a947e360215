// How sure a study's verdict is (SPEC §16): training vs validation RMSE per filter ×
// calibration, the spread between GA restarts, bootstrap 95% intervals of each mean, and
// every pairwise filter and calibration difference marked resolved or not.

import { fmt, h, label, tableBlock } from "../dom.js";

export async function render(root, { id, result }) {
  const v = result.verdict;
  if (!v || !v.rows || !v.rows.length) {
    root.append(h("div", { class: "note" }, "This result predates the verdict section; re-run the study to see it."));
    return;
  }
  const pct = Math.round(v.confidence * 100);
  root.append(
    h("p", { class: "lead" }, `Training vs validation RMSE (degrees) and ${pct}% bootstrap intervals over ${v.bootstrap_unit}s (${v.replicates} replicates). Windows of one recording are not independent samples: the intervals are optimistic for a new subject.`),
    tableBlock(h("table", { class: "data", dataset: { testid: "verdict" } },
      h("thead", {}, h("tr", {}, ["filter", "calibration", "training", "validation", "gap", `${pct}% CI`, "restarts", "restart spread (training)", "restart spread (validation)"].map((t) => h("th", {}, t)))),
      h("tbody", {}, v.rows.map((r) => h("tr", {},
        h("td", {}, label(r.filter)), h("td", {}, r.calibration),
        h("td", { class: "num" }, fmt(r.training_rmse_deg, 3)), h("td", { class: "num" }, fmt(r.validation_rmse_deg, 3)),
        h("td", { class: "num" }, fmt(r.gap_deg, 3)), h("td", { class: "num" }, `[${fmt(r.ci_low_deg, 3)}, ${fmt(r.ci_high_deg, 3)}]`),
        h("td", { class: "num" }, String(r.restarts)), h("td", { class: "num" }, fmt(r.restart_training_spread_deg, 3)),
        h("td", { class: "num" }, fmt(r.restart_validation_spread_deg, 3)))))), { filename: `study-${id}-verdict.csv` }),
    h("h3", {}, `Pairwise differences (${v.differences.filter((d) => d.resolved).length} of ${v.differences.length} resolved)`),
    tableBlock(h("table", { class: "data", dataset: { testid: "verdict-differences" } },
      h("thead", {}, h("tr", {}, ["compares", "within", "a − b", "difference", `${pct}% CI`, ""].map((t) => h("th", {}, t)))),
      h("tbody", {}, v.differences.map((d) => h("tr", { class: d.resolved ? "" : "muted" },
        h("td", {}, d.kind), h("td", {}, d.kind === "calibration" ? label(d.within) : d.within),
        h("td", {}, d.kind === "filter" ? `${label(d.a)} − ${label(d.b)}` : `${d.a} − ${d.b}`),
        h("td", { class: "num" }, fmt(d.difference_deg, 3)), h("td", { class: "num" }, `[${fmt(d.ci_low_deg, 3)}, ${fmt(d.ci_high_deg, 3)}]`),
        h("td", {}, d.resolved ? "resolved" : "not resolved"))))), { filename: `study-${id}-differences.csv` }),
  );
}
