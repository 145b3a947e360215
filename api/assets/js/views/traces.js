// Angle traces (the paper's Fig. 4 and 5): for one filter, calibration, segment, tuned
// parameter set (optimisation start) and window, the optical reference, the filter's
// estimate, the accelerometer-only and gyroscope-only angles, and a marker at every step
// whose update used that segment's accelerometer. Recomputed by the service from the stored
// trial and parameters (`GET /api/studies/{id}/traces`).

import { get } from "../api.js";
import { choiceForm, h, fmt, label, selectField } from "../dom.js";
import { plot } from "../charts.js";

export async function render(root, { id, record, config }, ctx) {
  const trials = await get("/api/trials", ctx);
  const q = ctx.query;
  // A multi-trial study traces one of its trials at a time.
  const trialId = Number(q.get("trial")) || record.trial_ids[0];
  const trial = trials.find((t) => t.id === trialId);
  const segments = (trial && trial.summary.segments) || [];
  const calibrations = config.calibrations && config.calibrations.length ? config.calibrations : ((trial && trial.summary.calibrations) || []).map((c) => c.name);
  const starts = (config.protocol && config.protocol.start_count) || 6;
  const choice = {
    trial: String(trialId),
    filter: q.get("filter") || config.filters[0],
    calibration: q.get("calibration") || calibrations[0],
    segment: q.get("segment") || segments[0],
    opt_start: q.get("opt_start") || "0",
    val_start: q.get("val_start") || "0",
    window: q.get("window") || "validation",
  };
  const range = (n) => [...Array(n).keys()].map((i) => [String(i), `start ${i + 1}`]);
  const select = (name, options) => selectField(name, options, choice[name]);
  const form = choiceForm(
    `#/studies/${id}/traces`,
    { dataset: { testid: "trace-choice" } },
    record.trial_ids.length > 1 ? select("trial", record.trial_ids.map((id) => [String(id), (trials.find((t) => t.id === id) || {}).name || `trial ${id}`])) : null,
    select("filter", config.filters.map((f) => [f, label(f)])),
    select("calibration", calibrations.map((c) => [c, c])),
    select("segment", segments.map((s) => [s, s])),
    select("opt_start", range(starts)),
    select("val_start", range(starts)),
    select("window", [["validation", "validation"], ["optimisation", "optimisation (tuned on)"]]),
  );
  root.append(form);

  const query = new URLSearchParams({ filter: choice.filter, calibration: choice.calibration, segment: choice.segment, opt_start: choice.opt_start, val_start: choice.val_start });
  if (choice.window === "optimisation") query.set("window", "optimisation");
  if (record.trial_ids.length > 1) query.set("trial", choice.trial);
  const t = await get(`/api/studies/${id}/traces?${query}`, ctx);
  const seg = t.segments[0];
  const series = (values) => values.map((y, i) => ({ x: t.time_s[i], y }));
  const updates = [];
  // Update markers as a rug along the bottom of the plot (their own 0–1 axis), so that they
  // neither hide the curves nor change the angle axis.
  seg.accel_update.forEach((used, i) => used && updates.push({ x: t.time_s[i], y: 0.025 }));
  root.append(
    h(
      "p",
      { class: "small", dataset: { testid: "trace-scores" } },
      `${label(t.filter)}, ${t.calibration}, ${seg.segment}, parameters of optimisation start ${t.opt_start + 1}, ${t.window} window` +
        (t.val_start !== null && t.val_start !== undefined ? ` from start ${t.val_start + 1}` : "") +
        ` (samples ${t.first_sample}–${t.end}, scored from ${t.score_start}): RMSE ${fmt(seg.rmse_deg, 3)}°, mean error ${fmt(seg.me_deg, 3)}°, accelerometer used at ${fmt(100 * seg.accel_fraction, 1)}% of steps.`,
    ),
  );
  const line = (labelText, data, color, extra = {}) => ({ label: labelText, data, borderColor: color, backgroundColor: color, borderWidth: 1.5, pointRadius: 0, ...extra });
  plot(
    root,
    "traces",
    {
      type: "line",
      data: {
        datasets: [
          line("reference (optical)", series(seg.reference_deg), "#111827", { borderWidth: 2 }),
          line(`estimate (${label(t.filter)})`, series(seg.estimate_deg), "#2563eb", { borderWidth: 2 }),
          line("accelerometer only", series(seg.accel_only_deg), "#f59e0b", { borderWidth: 1 }),
          line("gyroscope only", series(seg.gyro_only_deg), "#16a34a", { borderDash: [6, 3] }),
          ...(seg.vqf_deg ? [line("VQF (untuned)", series(seg.vqf_deg), "#7c3aed", { borderWidth: 1, borderDash: [2, 2] })] : []),
          { type: "scatter", label: "accelerometer update", data: updates, yAxisID: "updates", pointRadius: 5, pointStyle: "line", rotation: 90, borderWidth: 1, borderColor: "#dc2626", backgroundColor: "#dc2626", showLine: false },
        ],
      },
      options: {
        parsing: false,
        normalized: true,
        interaction: { mode: "nearest", intersect: false },
        scales: {
          x: { type: "linear", min: t.time_s[0], max: t.time_s[t.time_s.length - 1], title: { display: true, text: "time (s)" } },
          y: { title: { display: true, text: `${seg.segment} angle (deg)` } },
          updates: { type: "linear", min: 0, max: 1, display: false },
        },
        plugins: { legend: { position: "top" }, tooltip: { enabled: true } },
      },
    },
    ctx,
    { tall: true },
  );
}
