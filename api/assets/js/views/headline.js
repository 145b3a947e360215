// The answer first (SPEC §10): the best filter × calibration of a completed study with its
// bootstrap interval, and which of the differences that decide it are resolved at the
// result's confidence — from the result's verdict (SPEC §16). A result without a verdict
// (computed before it existed) falls back to Table 1's mean row and its SD, and says so.

import { fmt, h, label, isBaseline } from "../dom.js";

/** The headline for `result` (the whole StudyResult) of study `id`. */
export function headline(result, id) {
  const v = result.verdict;
  if (v && v.rows && v.rows.length) return fromVerdict(v, id);
  return fromTable1(result.table1);
}

function cellName(filter, calibration) {
  return `${label(filter)} × ${calibration}`;
}

function fromVerdict(v, id) {
  const pct = Math.round(v.confidence * 100);
  const best = v.rows.reduce((a, b) => (b.validation_rmse_deg < a.validation_rmse_deg ? b : a));
  // The differences that decide the answer: other filters under the best calibration, and
  // other calibrations for the best filter. `difference_deg` is a − b; turned round so that
  // a negative number means the best one is lower (better).
  const deciding = v.differences
    .filter((d) => (d.kind === "filter" && d.within === best.calibration && (d.a === best.filter || d.b === best.filter))
      || (d.kind === "calibration" && d.within === best.filter && (d.a === best.calibration || d.b === best.calibration)))
    .map((d) => {
      const bestIsA = d.kind === "filter" ? d.a === best.filter : d.a === best.calibration;
      const other = bestIsA ? d.b : d.a;
      const sign = bestIsA ? 1 : -1;
      const lo = sign > 0 ? d.ci_low_deg : -d.ci_high_deg;
      const hi = sign > 0 ? d.ci_high_deg : -d.ci_low_deg;
      return { d, other, diff: sign * d.difference_deg, lo, hi };
    });
  const item = (x) => h(
    "li",
    { dataset: { kind: x.d.kind, other: x.other, resolved: String(x.d.resolved), difference: String(x.diff) } },
    x.d.kind === "filter" ? `vs ${label(x.other)} (under ${best.calibration}): ` : `vs ${x.other} (for ${label(best.filter)}): `,
    h("span", { class: "num" }, `${x.diff > 0 ? "+" : ""}${fmt(x.diff, 2)}° [${fmt(x.lo, 2)}, ${fmt(x.hi, 2)}]`),
    x.d.resolved ? (x.diff < 0 ? " — lower, resolved" : " — higher, resolved") : " — not resolved",
  );
  const resolved = deciding.filter((x) => x.d.resolved);
  const open = deciding.filter((x) => !x.d.resolved);
  const total = v.differences.filter((d) => d.resolved).length;
  return h(
    "section",
    {
      class: "headline card",
      dataset: {
        testid: "headline",
        source: "verdict",
        bestFilter: best.filter,
        bestCalibration: best.calibration,
        value: String(best.validation_rmse_deg),
        ciLow: String(best.ci_low_deg),
        ciHigh: String(best.ci_high_deg),
      },
    },
    h("div", { class: "answer" },
      "Lowest validation RMSE: ", h("strong", {}, cellName(best.filter, best.calibration)), ", ",
      h("strong", { dataset: { testid: "headline-value" } }, `${fmt(best.validation_rmse_deg, 2)}°`),
      ` (${pct}% CI ${fmt(best.ci_low_deg, 2)}–${fmt(best.ci_high_deg, 2)}°, bootstrap over ${v.bootstrap_unit}s; training ${fmt(best.training_rmse_deg, 2)}°).`),
    deciding.length
      ? h("div", { class: "grid-answers" },
        h("div", {}, h("h3", {}, `Resolved at ${pct}% (${resolved.length})`), resolved.length ? h("ul", { dataset: { testid: "headline-resolved" } }, resolved.map(item)) : h("p", { class: "muted" }, "None: no other filter or calibration is distinguishable from it.")),
        h("div", {}, h("h3", {}, `Not resolved (${open.length})`), open.length ? h("ul", { class: "muted", dataset: { testid: "headline-open" } }, open.map(item)) : h("p", { class: "muted" }, "None: it differs from every alternative."))) : null,
    h("p", { class: "small muted" },
      `Differences are the other option minus this one's mean (negative: this one is lower). ${total} of ${v.differences.length} pairwise differences in the study are resolved; `,
      h("a", { href: `#/studies/${id}/verdict` }, "all intervals"), ". Windows of one recording are not independent: intervals are optimistic for a new subject."),
  );
}

function fromTable1(t) {
  const row = t && t.rows.find((r) => r.label === "mean");
  let best = null;
  (row ? row.cells : []).forEach((cell, i) => {
    const col = t.columns[i];
    if (isBaseline(col.method) || !cell || typeof cell.mean !== "number") return;
    if (!best || cell.mean < best.cell.mean) best = { col, cell };
  });
  if (!best) return h("section", { class: "headline card", dataset: { testid: "headline", source: "none" } }, "No filter has a finite mean RMSE.");
  return h(
    "section",
    { class: "headline card", dataset: { testid: "headline", source: "table1", bestFilter: best.col.method, bestCalibration: best.col.calibration, value: String(best.cell.mean) } },
    h("div", { class: "answer" }, "Lowest mean validation RMSE: ", h("strong", {}, cellName(best.col.method, best.col.calibration)), ", ",
      h("strong", { dataset: { testid: "headline-value" } }, `${fmt(best.cell.mean, 2)}°`), ` (SD ${fmt(best.cell.sd, 2)}° over the validations).`),
    h("p", { class: "small muted" }, "This result has no bootstrap intervals (it predates them), so which differences are resolved is not known; re-run the study to see them."),
  );
}
