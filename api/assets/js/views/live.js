// A study that has not completed: while it runs, its GA convergence so far (best training
// cost per generation of every GA run, from `GET /api/studies/{id}/runs?history=true`),
// redrawn as its event stream reports progress; once cancelled or failed, what it finished —
// the done runs with their best training cost — and their convergence.

import { followEvents, getList } from "../api.js";
import { fmt, h, label, tableBlock } from "../dom.js";
import { COLORS, markSeries, plot } from "../charts.js";

const TERMINAL = new Set(["completed", "failed", "cancelled"]);
/** The least time between two reloads of the runs while the study runs (ms). */
const REFRESH_MS = 1000;

/**
 * Fill `root` for study `record`; `onState(state)` hears every state change, and
 * `ctx.rerender()` runs when the study completes (its results are then shown instead).
 */
export async function render(root, record, ctx, onState) {
  const id = record.id;
  const config = record.config || {};
  const filters = config.filters || [];
  const note = h("div", { class: "note", dataset: { testid: "not-ready" } }, noteText(record));
  const progress = h("progress", { max: 1, value: 0, dataset: { testid: "live-progress" } });
  const progressText = h("span", { class: "small muted" });
  const summary = h("p", { class: "small", dataset: { testid: "live-summary" } });
  const tableHost = h("div");
  root.append(note, h("p", {}, progress, " ", progressText), h("h2", {}, "GA convergence so far"), summary);
  const chart = plot(root, "live-convergence", {
    type: "line",
    data: { datasets: [] },
    options: {
      parsing: false,
      scales: {
        x: { type: "linear", min: 0, max: (config.ga && config.ga.generations) || undefined, title: { display: true, text: "generation" } },
        y: { type: "linear", title: { display: true, text: "best training cost (deg)" } },
      },
      plugins: { legend: { display: false } },
    },
  }, ctx, { tall: true });
  root.append(h("h2", {}, "Finished GA runs"), tableHost);

  const showProgress = (p, state) => {
    if (!p) return;
    progress.max = Math.max(1, p.generations_total);
    progress.value = state === "completed" ? progress.max : p.generations_done;
    progressText.textContent = `${p.ga_runs_done} of ${p.ga_runs_total} GA runs done, ${p.generations_done} of ${p.generations_total} generations`;
  };
  showProgress(record.progress, record.state);

  let state = record.state;
  let loading = null;
  let again = false;
  let last = 0;
  const refresh = async () => {
    if (loading) {
      again = true;
      return loading;
    }
    loading = (async () => {
      const wait = last + REFRESH_MS - Date.now();
      if (wait > 0) await new Promise((r) => setTimeout(r, wait));
      last = Date.now();
      const runs = await getList(`/api/studies/${id}/runs?history=true`, ctx);
      draw(chart, runs, filters);
      tableHost.replaceChildren(runsTable(runs, id));
      const done = runs.filter((r) => r.status === "done").length;
      const points = runs.reduce((n, r) => n + (r.history ? r.history.length : 0), 0);
      summary.dataset.points = String(points);
      summary.dataset.done = String(done);
      summary.textContent = `${runs.length} GA runs: ${done} done, ${runs.filter((r) => r.status === "running").length} ${TERMINAL.has(state) ? "stopped part-way" : "running"}; ${points} generations recorded. One line per run, coloured by filter (${filters.map(label).join(", ")}).`;
    })();
    try {
      await loading;
    } finally {
      loading = null;
    }
    if (again) {
      again = false;
      await refresh();
    }
  };
  await refresh();

  if (!TERMINAL.has(record.state)) {
    followEvents(id, (name, data) => {
      state = TERMINAL.has(name) ? name : data.state || state;
      showProgress(data.progress, state);
      onState(state);
      if (name === "completed") {
        ctx.rerender();
        return;
      }
      if (TERMINAL.has(name)) note.textContent = noteText({ ...record, state: name, error: data.error });
      refresh().catch(() => {});
    }, ctx.signal).catch(() => {});
  }
}

function noteText(record) {
  switch (record.state) {
    case "failed": return `The study failed: ${record.error || "no reason recorded"}. Below is what its finished GA runs computed; it has no validation results.`;
    case "cancelled": return "The study was cancelled. Below is what its finished GA runs computed (training cost only: validation runs once every GA run is done).";
    default: return `The study is ${record.state}; its convergence updates live below, and its results appear here when it completes.`;
  }
}

function draw(chart, runs, filters) {
  chart.data.datasets = runs
    .filter((r) => r.history && r.history.length)
    .map((r) => {
      const color = COLORS[Math.max(0, filters.indexOf(r.filter)) % COLORS.length];
      return {
        label: `${label(r.filter)} ${r.calibration} start ${r.start_point}`,
        data: r.history.filter((g) => typeof g.best_cost === "number").map((g) => ({ x: g.generation, y: g.best_cost })),
        borderColor: color,
        backgroundColor: color,
        pointRadius: 0,
        borderWidth: r.status === "done" ? 1.5 : 2.5,
      };
    });
  chart.update();
  markSeries(chart);
}

function runsTable(runs, id) {
  const done = runs.filter((r) => r.status === "done");
  const table = h(
    "table",
    { class: "data", dataset: { testid: "partial-runs" } },
    h("thead", {}, h("tr", {}, ["filter", "calibration", "start (0-based)", "generations", "best training cost (deg)", "attempts"].map((t) => h("th", {}, t)))),
    h("tbody", {},
      done.length === 0 ? h("tr", {}, h("td", { colspan: 6 }, "No GA run has finished yet.")) : null,
      done.map((r) => h("tr", { dataset: { runIndex: r.run_index } },
        h("td", { dataset: { csv: r.filter } }, label(r.filter)), h("td", {}, r.calibration), h("td", { class: "num" }, r.start_point),
        h("td", { class: "num" }, r.history ? r.history.length - 1 : "–"),
        h("td", { class: "num", dataset: { value: r.best_cost ?? "" } }, fmt(r.best_cost, 3)),
        h("td", { class: "num" }, r.attempts)))),
  );
  return tableBlock(table, { filename: `study-${id}-finished-runs.csv` });
}
