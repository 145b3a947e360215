// GA convergence: the best (and, optionally, the population's mean) training cost per
// generation of each GA run of one filter and calibration, one line per optimisation start (numbered from 0, as the API numbers them).

import { get } from "../api.js";
import { apiCsvLink, choiceForm, h, label, selectField } from "../dom.js";
import { COLORS, plot } from "../charts.js";

export async function render(root, { id, config }, ctx) {
  const { convergence } = await get(`/api/studies/${id}/convergence`, ctx);
  const q = ctx.query;
  const filters = [...new Set(convergence.map((r) => r.filter))];
  const calibrations = [...new Set(convergence.map((r) => r.calibration))];
  const choice = { filter: q.get("filter") || filters[0], calibration: q.get("calibration") || calibrations[0], mean: q.get("mean") === "1" };
  const form = choiceForm(
    `#/studies/${id}/convergence`,
    {},
    selectField("filter", filters.map((f) => [f, label(f)]), choice.filter),
    selectField("calibration", calibrations.map((c) => [c, c]), choice.calibration),
    h("label", {}, "population mean", h("input", { type: "checkbox", name: "mean", value: "1", checked: choice.mean })),
  );
  const severalTrials = new Set(convergence.map((r) => r.trial)).size > 1;
  const runs = convergence.filter((r) => r.filter === choice.filter && r.calibration === choice.calibration);
  const datasets = [];
  runs.forEach((run, i) => {
    const color = COLORS[i % COLORS.length];
    const points = (key) => run.history.filter((g) => typeof g[key] === "number").map((g) => ({ x: g.generation, y: g[key] }));
    datasets.push({ label: severalTrials ? `start ${run.start} (${run.trial})` : `start ${run.start}`, data: points("best_cost"), borderColor: color, backgroundColor: color, pointRadius: 0, borderWidth: 2 });
    if (choice.mean) datasets.push({ label: `start ${run.start} mean`, data: points("mean_cost"), borderColor: color, backgroundColor: color, pointRadius: 0, borderWidth: 1, borderDash: [4, 3] });
  });
  const evaluations = runs.reduce((n, r) => n + (r.history.length ? r.history[r.history.length - 1].evaluations : 0), 0);
  root.append(
    form,
    h("p", { class: "lead" }, `Training cost (mean RMSE over segments on the optimisation window, degrees) of the best individual per generation; ${runs.length} GA runs, ${evaluations} evaluations. Population ${config.ga.population}, ${config.ga.generations} generations. `,
      apiCsvLink(`/api/studies/${id}/convergence?format=csv`, `study-${id}-convergence.csv`, "Every run's history (CSV, from the API)")),
  );
  plot(
    root,
    "convergence",
    {
      type: "line",
      data: { datasets },
      options: {
        parsing: false,
        scales: {
          x: { type: "linear", min: 0, max: config.ga.generations, title: { display: true, text: "generation" } },
          y: { type: choice.mean ? "logarithmic" : "linear", title: { display: true, text: "training cost (deg)" } },
        },
      },
    },
    ctx,
    { tall: true },
  );
}
