// Angle traces (the paper's Fig. 4 and 5): for one calibration, segment, tuned parameter set
// (optimisation start, numbered from 0 as the API numbers them) and window, the optical
// reference with the estimates of several filters overlaid, the accelerometer-only and
// gyroscope-only angles, and a marker at every step whose update used that segment's
// accelerometer (for the first filter chosen); below, each filter's error (estimate minus
// reference). Recomputed by the service from the stored trial and parameters, one request per
// filter (`GET /api/studies/{id}/traces`).

import { get, getList } from "../api.js";
import { h, fmt, label, selectField } from "../dom.js";
import { plot } from "../charts.js";

const ESTIMATE_COLORS = ["#2563eb", "#dc2626", "#0891b2", "#db2777", "#ca8a04", "#4b5563", "#65a30d", "#c2410c"];

export async function render(root, { id, record, config }, ctx) {
  const trials = await getList("/api/trials", ctx);
  const q = ctx.query;
  // A multi-trial study traces one of its trials at a time.
  const trialId = Number(q.get("trial")) || record.trial_ids[0];
  const trial = trials.find((t) => t.id === trialId);
  const segments = (trial && trial.summary.segments) || [];
  const calibrations = config.calibrations && config.calibrations.length ? config.calibrations : ((trial && trial.summary.calibrations) || []).map((c) => c.name);
  const starts = (config.protocol && config.protocol.start_count) || 6;
  const asked = q.getAll("filters").filter((f) => config.filters.includes(f));
  const chosenFilters = asked.length ? asked : q.get("filter") ? [q.get("filter")] : config.filters.slice(0, 3);
  const choice = {
    trial: String(trialId),
    calibration: q.get("calibration") || calibrations[0],
    segment: q.get("segment") || segments[0],
    opt_start: q.get("opt_start") || "0",
    val_start: q.get("val_start") || "0",
    window: q.get("window") || "validation",
  };
  const range = (n) => [...Array(n).keys()].map((i) => [String(i), `start ${i}`]);
  const select = (name, options) => selectField(name, options, choice[name]);
  const route = `#/studies/${id}/traces`;
  const form = h(
    "form",
    {
      class: "card inline",
      dataset: { testid: "trace-choice" },
      onchange: () => {
        const next = new URLSearchParams();
        for (const [key, value] of new FormData(form)) if (value) next.append(key, value);
        location.hash = `${route}?${next}`;
      },
      onsubmit: (e) => e.preventDefault(),
    },
    h("fieldset", {}, h("legend", {}, "Filters (overlaid)"), config.filters.map((f) => h("label", {}, h("input", { type: "checkbox", name: "filters", value: f, checked: chosenFilters.includes(f) }), label(f)))),
    record.trial_ids.length > 1 ? select("trial", record.trial_ids.map((id) => [String(id), (trials.find((t) => t.id === id) || {}).name || `trial ${id}`])) : null,
    select("calibration", calibrations.map((c) => [c, c])),
    select("segment", segments.map((s) => [s, s])),
    select("opt_start", range(starts)),
    select("val_start", range(starts)),
    select("window", [["validation", "validation"], ["optimisation", "optimisation (tuned on)"]]),
  );
  root.append(form);
  if (!chosenFilters.length) {
    root.append(h("div", { class: "note" }, "Choose at least one filter."));
    return;
  }

  const traceOf = (filter) => {
    const query = new URLSearchParams({ filter, calibration: choice.calibration, segment: choice.segment, opt_start: choice.opt_start, val_start: choice.val_start });
    if (choice.window === "optimisation") query.set("window", "optimisation");
    if (record.trial_ids.length > 1) query.set("trial", choice.trial);
    return get(`/api/studies/${id}/traces?${query}`, ctx);
  };
  const traces = await Promise.all(chosenFilters.map(traceOf));
  const first = traces[0];
  const seg0 = first.segments[0];
  const series = (t, values) => values.map((y, i) => ({ x: t.time_s[i], y }));
  const updates = [];
  // Update markers as a rug along the bottom of the plot (their own 0–1 axis), so that they
  // neither hide the curves nor change the angle axis.
  seg0.accel_update.forEach((used, i) => used && updates.push({ x: first.time_s[i], y: 0.025 }));
  // Estimate colours that none of the fixed curves (reference, accelerometer-only, gyro-only, VQF) use.
  const colorOf = (i) => ESTIMATE_COLORS[i % ESTIMATE_COLORS.length];
  root.append(
    h("p", { class: "small" },
      `${first.calibration}, ${seg0.segment}, parameters of optimisation start ${first.opt_start}, ${first.window} window` +
        (first.val_start !== null && first.val_start !== undefined ? ` from start ${first.val_start}` : "") +
        ` (samples ${first.first_sample}–${first.end}, scored from ${first.score_start}).`),
    h("ul", { class: "small scores", dataset: { testid: "trace-scores" } }, traces.map((t, i) => {
      const seg = t.segments[0];
      return h("li", { dataset: { filter: t.filter, rmse: String(seg.rmse_deg) } },
        swatch(colorOf(i)), ` ${label(t.filter)}: RMSE ${fmt(seg.rmse_deg, 3)}°, mean error ${fmt(seg.me_deg, 3)}°, accelerometer used at ${fmt(100 * seg.accel_fraction, 1)}% of steps.`);
    })),
  );
  const line = (labelText, data, color, extra = {}) => ({ label: labelText, data, borderColor: color, backgroundColor: color, borderWidth: 1.5, pointRadius: 0, ...extra });
  const x = { type: "linear", min: first.time_s[0], max: first.time_s[first.time_s.length - 1], title: { display: true, text: "time (s)" } };
  plot(
    root,
    "traces",
    {
      type: "line",
      data: {
        datasets: [
          line("reference (optical)", series(first, seg0.reference_deg), "#111827", { borderWidth: 2.5 }),
          ...traces.map((t, i) => line(`estimate (${label(t.filter)})`, series(t, t.segments[0].estimate_deg), colorOf(i), { borderWidth: 1.5 })),
          line("accelerometer only", series(first, seg0.accel_only_deg), "#f59e0b", { borderWidth: 1, borderDash: [1, 2] }),
          line("gyroscope only", series(first, seg0.gyro_only_deg), "#16a34a", { borderWidth: 1, borderDash: [6, 3] }),
          ...(seg0.vqf_deg ? [line("VQF (untuned)", series(first, seg0.vqf_deg), "#7c3aed", { borderWidth: 1, borderDash: [2, 2] })] : []),
          { type: "scatter", label: `accelerometer update (${label(first.filter)})`, data: updates, yAxisID: "updates", pointRadius: 5, pointStyle: "line", rotation: 90, borderWidth: 1, borderColor: "#dc2626", backgroundColor: "#dc2626", showLine: false },
        ],
      },
      options: {
        parsing: false,
        normalized: true,
        interaction: { mode: "nearest", intersect: false },
        scales: { x, y: { title: { display: true, text: `${seg0.segment} angle (deg)` } }, updates: { type: "linear", min: 0, max: 1, display: false } },
        plugins: { legend: { position: "top" }, tooltip: { enabled: true } },
      },
    },
    ctx,
    { tall: true, title: "Angle: reference and estimates" },
  );
  plot(
    root,
    "traces-error",
    {
      type: "line",
      data: {
        datasets: traces.map((t, i) => {
          const seg = t.segments[0];
          return line(`error (${label(t.filter)})`, seg.estimate_deg.map((e, k) => ({ x: t.time_s[k], y: e - seg.reference_deg[k] })), colorOf(i));
        }),
      },
      options: {
        parsing: false,
        normalized: true,
        interaction: { mode: "nearest", intersect: false },
        scales: { x, y: { title: { display: true, text: "estimate − reference (deg)" } } },
      },
    },
    ctx,
    { title: "Error against the reference" },
  );
}

function swatch(color) {
  const el = h("span", { class: "swatch" });
  el.style.background = color; // CSSOM, which the page's CSP allows (an inline style attribute it does not)
  return el;
}
