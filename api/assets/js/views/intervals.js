// Mean RMSE with 95% confidence intervals (the paper's Fig. 6–9): the estimated marginal
// means of the study's repeated-measures ANOVA by segment, by filter, by calibration and by
// filter × calibration, each with its interval, drawn as bars with error bars.

import { get } from "../api.js";
import { h, label, richText } from "../dom.js";
import { COLORS, plot } from "../charts.js";

export async function render(root, { id }, ctx) {
  const { statistics } = await get(`/api/studies/${id}/statistics`, ctx);
  const anova = statistics.anova;
  if (!anova) {
    root.append(h("div", { class: "note" }, "No intervals: the study has no repeated-measures ANOVA (", richText(statistics.unavailable || "not computed"), ")."));
    return;
  }
  const level = Math.round(100 * anova.confidence_level);
  root.append(
    h("p", { class: "lead" }, `Estimated marginal means of the validation RMSE (degrees) with ${level}% confidence intervals, from the repeated-measures ANOVA (subjects: ${statistics.subjects}).`),
    caveat(statistics),
  );
  const find = (...factors) =>
    anova.marginal_means.find((m) => m.factors.length === factors.length && factors.every((f) => m.factors.includes(f)));
  const grid = h("div", { class: "grid2" });
  root.append(grid);
  const single = [
    ["segment", "rmse-segment", "By segment (Fig. 6)"],
    ["filter", "rmse-filter", "By filter (Fig. 7)"],
    ["calibration", "rmse-calibration", "By calibration (Fig. 8)"],
  ];
  for (const [factor, name, title] of single) {
    const means = find(factor);
    const box = h("div");
    grid.append(box);
    if (!means) {
      box.append(h("h3", {}, title), h("div", { class: "note" }, `The design has no ${factor} factor with two or more levels.`));
      continue;
    }
    barChart(box, name, title, means.cells.map((c) => (factor === "filter" ? label(c.levels[0]) : c.levels[0])), [{ label: `mean RMSE, ${level}% CI`, cells: means.cells }], ctx);
  }
  const both = find("filter", "calibration");
  const box = h("div");
  grid.append(box);
  const title = "By filter × calibration (Fig. 9)";
  if (!both) {
    box.append(h("h3", {}, title), h("div", { class: "note" }, "The design needs both a filter and a calibration factor for this plot."));
    return;
  }
  const fi = both.factors.indexOf("filter");
  const ci = both.factors.indexOf("calibration");
  const filters = [...new Set(both.cells.map((c) => c.levels[fi]))];
  const calibrations = [...new Set(both.cells.map((c) => c.levels[ci]))];
  const groups = calibrations.map((cal) => ({
    label: cal,
    cells: filters.map((f) => both.cells.find((c) => c.levels[fi] === f && c.levels[ci] === cal)),
  }));
  barChart(box, "rmse-filter-calibration", title, filters.map(label), groups, ctx);
}

export function caveat(statistics) {
  const notes = statistics.notes && statistics.notes.length ? statistics.notes : [];
  return notes.length ? h("div", { class: "note small", dataset: { testid: "caveat" } }, richText(notes.join(" "))) : null;
}

function barChart(parent, name, title, labels, groups, ctx) {
  plot(
    parent,
    name,
    {
      type: "bar",
      data: {
        labels,
        datasets: groups.map((g, i) => ({
          label: g.label,
          data: g.cells.map((c) => (c ? c.mean : null)),
          intervals: g.cells.map((c) => (c ? [c.ci_lower, c.ci_upper] : null)),
          backgroundColor: COLORS[i % COLORS.length] + "99",
          borderColor: COLORS[i % COLORS.length],
          borderWidth: 1,
        })),
      },
      options: {
        scales: { y: { beginAtZero: true, title: { display: true, text: "RMSE (deg)" } } },
        plugins: {
          legend: { display: groups.length > 1 },
          tooltip: {
            callbacks: {
              afterLabel: (item) => {
                const c = groups[item.datasetIndex].cells[item.dataIndex];
                return c ? `CI ${c.ci_lower.toFixed(3)} – ${c.ci_upper.toFixed(3)}, SE ${c.standard_error.toFixed(3)}` : "";
              },
            },
          },
        },
      },
    },
    ctx,
    { title },
  );
  // The y axis must take in every interval (with few subjects a lower limit can be negative).
  const chart = ctx.charts[ctx.charts.length - 1];
  const ends = groups.flatMap((g) => g.cells.flatMap((c) => (c ? [c.ci_lower, c.ci_upper] : []))).filter(Number.isFinite);
  if (ends.length) {
    chart.options.scales.y.suggestedMax = Math.max(...ends) * 1.05;
    chart.options.scales.y.suggestedMin = Math.min(0, Math.min(...ends) * 1.05);
    chart.update();
  }
}
