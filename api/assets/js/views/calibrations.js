// Calibrations: fit a calibration file from a session CSV (POST /api/calibrations, nothing
// stored) and show how well it fits each section — static poses (accelerometer error against
// ±g, gravity-magnitude error, residual rate), rotations (angle error), turntable stages
// (rate error), multipose motions (gravity-direction error) — as a table and a bar chart,
// with the file to download. A session that cannot be fitted lists every problem.

import { post } from "../api.js";
import { errorBox, fmt, h } from "../dom.js";
import { COLORS, plot } from "../charts.js";

/** The residual each kind of section is judged by, with its unit. */
const MAIN = {
  static: ["accel_error_m_s2", "gravity_norm_error_m_s2", "m/s²"],
  rotation: ["angle_error_deg", null, "°"],
  stage: ["rate_error_deg_s", null, "deg/s"],
  motion: ["gravity_direction_error_deg", null, "°"],
};

export async function render(root, _match, ctx) {
  root.append(
    h("h1", {}, "Calibrations"),
    h("p", { class: "lead" }, "Fit a calibration file from a calibration session, as kftune calibrate does: Ferraris (six poses and a rotation about each axis), turntable (poses and constant-rate stages), multipose (nine or more poses, no equipment) or temperature (the Ferraris session across a temperature ramp). Nothing is stored; download the file and add it to a trial."),
  );
  const result = h("div", { dataset: { testid: "calibration-result" } });
  root.append(fitForm(result, ctx), result);
}

function fitForm(result, ctx) {
  const file = h("input", { type: "file", name: "session", accept: ".csv,text/csv" });
  const protocol = h("select", { name: "protocol" }, ["ferraris", "turntable", "multipose", "temperature"].map((p) => h("option", { value: p }, p)));
  const rate = h("input", { type: "number", name: "sample_rate_hz", step: "any", min: "0", value: "204.8", size: 8 });
  const angle = h("input", { type: "number", name: "rotation_angle_deg", step: "any", value: "-360", size: 8 });
  const imu = h("input", { type: "text", name: "imu", value: "imu", size: 10 });
  const correction = h("select", { name: "rate_correction" }, ["table", "polynomial"].map((p) => h("option", { value: p }, p)));
  return h(
    "form",
    {
      class: "card inline",
      dataset: { testid: "fit-calibration" },
      onsubmit: async (e) => {
        e.preventDefault();
        result.replaceChildren();
        try {
          if (!file.files.length) throw new Error("Choose a session CSV first.");
          const body = {
            protocol: protocol.value,
            session_csv: await file.files[0].text(),
            session_name: file.files[0].name,
            sample_rate_hz: Number(rate.value),
            rotation_angle_deg: Number(angle.value),
            imu: imu.value.trim() || "imu",
            rate_correction: correction.value,
          };
          const fitted = await post("/api/calibrations", body, ctx);
          showFit(result, fitted, ctx);
        } catch (error) {
          result.append(errorBox(error));
        }
      },
    },
    h("label", {}, "Session CSV (acc_x..z, gyr_x..z in counts; optional part, temperature_c)", file),
    h("label", {}, "protocol", protocol),
    h("label", {}, "sample rate (Hz)", rate),
    h("label", {}, "rotation angle (°, signed)", angle),
    h("label", {}, "IMU name", imu),
    h("label", {}, "turntable correction", correction),
    h("button", { type: "submit" }, "Fit"),
  );
}

function showFit(root, fitted, ctx) {
  const cal = fitted.calibration;
  const json = JSON.stringify(cal, null, 2) + "\n";
  const link = h("a", { href: URL.createObjectURL(new Blob([json], { type: "application/json" })), download: `${Object.keys(cal.imus)[0]}-${cal.protocol}.json` }, "Download the calibration file");
  root.append(
    h("h2", {}, `Fitted: ${cal.protocol}, ${fitted.sections.length} sections`),
    h("p", { class: "small" }, cal.provenance.method),
    h("p", {}, link),
    summaryTable(fitted.residuals),
  );
  const kinds = [...new Set(fitted.sections.map((s) => s.kind))];
  kinds.forEach((kind, i) => {
    const [key, second, unit] = MAIN[kind];
    const sections = fitted.sections.filter((s) => s.kind === kind && typeof s.residuals[key] === "number");
    if (!sections.length) return;
    const datasets = [{ label: `${key} (${unit})`, data: sections.map((s) => s.residuals[key]), backgroundColor: COLORS[i % COLORS.length] }];
    if (second) datasets.push({ label: `${second} (${unit})`, data: sections.map((s) => s.residuals[second]), backgroundColor: COLORS[(i + 3) % COLORS.length] });
    plot(root, `residuals-${kind}`, { type: "bar", data: { labels: sections.map((s) => s.label), datasets }, options: { scales: { y: { title: { display: true, text: unit } } } } }, ctx, { title: `Residuals per ${kind} section` });
  });
  root.append(h("div", { class: "table-wrap" }, sectionTable(fitted.sections)));
}

function summaryTable(residuals) {
  return h(
    "table",
    { class: "data", dataset: { testid: "calibration-summary" } },
    h("thead", {}, h("tr", {}, h("th", {}, "residual (RMS over sections)"), h("th", {}, "value"))),
    h("tbody", {}, Object.entries(residuals).map(([k, v]) => h("tr", {}, h("td", {}, k), h("td", { class: "num" }, fmt(v, 6))))),
  );
}

function sectionTable(sections) {
  const names = [...new Set(sections.flatMap((s) => Object.keys(s.residuals)))].sort();
  return h(
    "table",
    { class: "data", dataset: { testid: "calibration-sections" } },
    h("thead", {}, h("tr", {}, ["section", "kind", "samples", ...names].map((t) => h("th", {}, t)))),
    h(
      "tbody",
      {},
      sections.map((s) =>
        h(
          "tr",
          {},
          h("td", {}, s.label),
          h("td", {}, s.kind),
          h("td", { class: "num" }, `${s.start}–${s.end}`),
          names.map((n) => h("td", { class: "num" }, typeof s.residuals[n] === "number" ? fmt(s.residuals[n], 5) : "")),
        ),
      ),
    ),
  );
}
