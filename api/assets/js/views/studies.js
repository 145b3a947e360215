// Studies: every study with its state and progress, kept live by each running study's event
// stream, and the form that starts a new one.

import { del, followEvents, get, getList, post } from "../api.js";
import { errorBox, fmtTime, h, label, stateBadge, tableBlock } from "../dom.js";

/** Checked when the form opens (where the trial supports them). */
const DEFAULT_CHECKED = ["local", "matricial", "markovian"];
const TERMINAL = new Set(["completed", "failed", "cancelled"]);

export async function render(root, _match, ctx) {
  const [list, trials] = await Promise.all([getList("/api/studies", ctx), getList("/api/trials", ctx)]);
  const trialNames = new Map(trials.map((t) => [t.id, t.name]));
  const tbody = h("tbody");
  const table = h(
    "table",
    { class: "data", dataset: { testid: "studies" } },
    h("thead", {}, h("tr", {}, ["Id", "Name", "Trials", "Filters", "Calibrations", "GA", "Seed", "State", "Progress", "Started", "Finished", ""].map((t) => h("th", {}, t)))),
    tbody,
  );
  const rows = new Map();
  const addRow = (record, { prepend = false } = {}) => {
    const row = studyRow(record, trialNames, ctx);
    rows.set(record.id, row);
    if (prepend) tbody.prepend(row.tr);
    else tbody.append(row.tr);
    if (!TERMINAL.has(record.state)) follow(record.id, row, ctx);
  };
  for (const record of [...list].sort((a, b) => b.id - a.id)) addRow(record);

  root.append(
    h("h1", {}, "Studies"),
    h("p", { class: "lead" }, "A study tunes each filter × calibration × optimisation start with the GA and validates the tuned filters on the other half of the trial. Running studies update live."),
    tableBlock(table, { filename: "studies.csv" }),
    newStudyForm(trials, ctx, (record) => addRow(record, { prepend: true })),
  );
}

function configOf(record) {
  return record.config || {};
}

function studyRow(record, trialNames, ctx) {
  const config = configOf(record);
  const ga = config.ga || {};
  const progress = h("progress", { max: 1, value: 0 });
  const progressText = h("span", { class: "small muted" });
  const stateCell = h("td");
  const startedCell = h("td", { class: "small" });
  const finishedCell = h("td", { class: "small" });
  const errorCell = h("div", { class: "small bad" });
  const actions = h("td");
  const tr = h(
    "tr",
    { dataset: { studyId: record.id } },
    h("td", { class: "num" }, h("a", { href: `#/studies/${record.id}` }, record.id)),
    h("td", { dataset: { testid: "study-name" }, title: record.notes || "" }, record.name ? h("a", { href: `#/studies/${record.id}` }, record.name) : h("span", { class: "muted" }, "–")),
    h("td", {}, record.trial_ids.map((id) => trialNames.get(id) || `#${id}`).join(", ")),
    h("td", {}, (config.filters || []).map(label).join(", ")),
    h("td", {}, (config.calibrations || []).join(", ") || "all"),
    h("td", { class: "small" }, `${ga.population ?? "?"} × ${ga.generations ?? "?"}`),
    h("td", { class: "num" }, config.seed ?? ""),
    stateCell,
    h("td", { class: "nowrap" }, progress, " ", progressText, errorCell),
    startedCell,
    finishedCell,
    actions,
  );
  const row = {
    tr,
    update(status) {
      const state = status.state || record.state;
      stateCell.replaceChildren(stateBadge(state));
      const p = status.progress || record.progress;
      if (p) {
        progress.max = Math.max(1, p.generations_total);
        progress.value = state === "completed" ? progress.max : p.generations_done;
        progressText.textContent = `${p.ga_runs_done}/${p.ga_runs_total} GA runs`;
      }
      if (status.error) errorCell.textContent = status.error;
      if (status.started_at) startedCell.textContent = fmtTime(status.started_at);
      if (status.finished_at) finishedCell.textContent = fmtTime(status.finished_at);
      actions.replaceChildren(
        state === "completed"
          ? h("a", { href: `#/studies/${record.id}/table1` }, "Table 1")
          : TERMINAL.has(state)
            ? ""
            : h("button", { class: "secondary", type: "button", onclick: () => post(`/api/studies/${record.id}/cancel`).catch(() => {}) }, "Cancel"),
        " ",
        h("button", { class: "secondary", type: "button", dataset: { testid: "delete-study" }, onclick: () => deleteStudy(record.id, tr, errorCell) }, "Delete"),
      );
    },
  };
  row.update(record);
  return row;
}

/** Delete a study (a running one is stopped first) and drop its row. */
async function deleteStudy(id, tr, errorCell) {
  if (!window.confirm(`Delete study ${id} with its results? A running study is stopped first.`)) return;
  try {
    await del(`/api/studies/${id}`);
    tr.remove();
  } catch (error) {
    errorCell.textContent = error.message;
  }
}

/** Keep a row current from the study's event stream; on the end event, fetch the final record. */
async function follow(id, row, ctx) {
  try {
    await followEvents(
      id,
      (name, data) => {
        row.update(data);
        if (TERMINAL.has(name)) get(`/api/studies/${id}`, ctx).then((r) => row.update(r), () => {});
      },
      ctx.signal,
    );
  } catch (error) {
    if (error.name !== "AbortError") row.update({ error: `live progress lost: ${error.message}` });
  }
}

function newStudyForm(trials, ctx, onCreated) {
  const status = h("div");
  const trialSelect = h("select", { name: "trial" }, trials.map((t) => h("option", { value: t.id }, `${t.id}: ${t.name}`)));
  const calibrations = h("fieldset", {}, h("legend", {}, "Calibrations"));
  const fillCalibrations = () => {
    const trial = trials.find((t) => String(t.id) === trialSelect.value);
    calibrations.replaceChildren(h("legend", {}, "Calibrations"));
    for (const c of (trial && trial.summary.calibrations) || []) {
      calibrations.append(h("label", { title: c.protocol }, h("input", { type: "checkbox", name: "calibrations", value: c.name, checked: true }), c.name));
    }
  };
  // The filters the selected trial supports (SPEC §3), as the service judges them: each trial
  // summary lists every filter with `supported` and the `reason` when not (no joint sensors:
  // no Markovian; one segment: no Matricial). Unsupported ones are greyed out with the reason.
  const support = (trial) => new Map(((trial && trial.summary.filters) || []).map((f) => [f.name, f]));
  const names = [...support(trials[0]).keys()];
  const filterBoxes = names.map((f) => h("input", { type: "checkbox", name: "filters", value: f, checked: DEFAULT_CHECKED.includes(f) }));
  const filterReason = h("div", { class: "small muted", dataset: { testid: "filter-reason" } });
  const fitFilters = () => {
    const filters = support(trials.find((t) => String(t.id) === trialSelect.value));
    const reasons = [];
    names.forEach((name, i) => {
      const f = filters.get(name);
      const unsupported = !!f && !f.supported;
      const box = filterBoxes[i];
      box.disabled = unsupported;
      if (unsupported) box.checked = false;
      else if (box.dataset.wasDisabled) box.checked = DEFAULT_CHECKED.includes(name);
      box.dataset.wasDisabled = unsupported ? "1" : "";
      if (box.parentElement) box.parentElement.title = unsupported ? f.reason : "";
      if (unsupported && !reasons.includes(f.reason)) reasons.push(f.reason);
    });
    filterReason.textContent = reasons.map((r) => r.charAt(0).toUpperCase() + r.slice(1) + ".").join(" ");
  };
  trialSelect.addEventListener("change", () => {
    fillCalibrations();
    fitFilters();
  });
  fillCalibrations();
  const number = (name, value, min) => h("label", {}, name, h("input", { type: "number", name, value, min, step: 1, required: true }));
  // The protocol (SPEC §7, §13); left empty, the paper's. The service judges the trial's
  // length against it and names the field when it does not fit.
  const optional = (name, text, placeholder, attrs) =>
    h("label", { title: text }, name, h("input", { name, placeholder, ...attrs }));
  const protocol = h(
    "fieldset",
    {},
    h("legend", {}, "Protocol"),
    optional("trim", "Seconds (2) or percent of the trial (10%) discarded at each end", "10", { type: "text", size: 5 }),
    optional("starts", "Start points per half", "6", { type: "number", min: 1, step: 1 }),
    optional("spacing", "Seconds between start points", "1", { type: "number", min: 0, step: "any" }),
    optional("window", "Window length, seconds (default: half − spread)", "auto", { type: "number", min: 0, step: "any" }),
  );
  const form = h(
    "form",
    {
      class: "card inline",
      dataset: { testid: "new-study" },
      onsubmit: async (e) => {
        e.preventDefault();
        status.replaceChildren();
        const data = new FormData(form);
        const body = {
          trials: [Number(data.get("trial"))],
          name: String(data.get("name") || ""),
          notes: String(data.get("notes") || ""),
          filters: data.getAll("filters"),
          calibrations: data.getAll("calibrations"),
          population: Number(data.get("population")),
          generations: Number(data.get("generations")),
          seed: Number(data.get("seed")),
          initialisation: data.get("initialisation"),
        };
        // Tuning (SPEC §16): left empty, the service's defaults.
        const objective = String(data.get("objective") || "");
        if (objective) body.objective = objective;
        const restarts = String(data.get("restarts") || "").trim();
        if (restarts) body.restarts = Number(restarts);
        const tuneInit = String(data.get("tune_init") || "");
        if (tuneInit) body.tune_init = tuneInit;
        const seeded = String(data.get("seed_from_data") || "");
        if (seeded) body.seed_from_data = seeded === "on";
        const trim = String(data.get("trim") || "").trim();
        if (trim) body.trim = trim.endsWith("%") ? trim : Number(trim);
        for (const name of ["starts", "spacing", "window"]) {
          const value = String(data.get(name) || "").trim();
          if (value) body[name] = Number(value);
        }
        const button = form.querySelector("button");
        button.disabled = true;
        try {
          const created = await post("/api/studies", body, ctx);
          onCreated(created.study);
          status.append(h("p", { class: "small" }, `Study ${created.id} queued.`));
        } catch (error) {
          if (error.name !== "AbortError") status.append(errorBox(error));
        } finally {
          button.disabled = false;
        }
      },
    },
    h("label", {}, "Name", h("input", { name: "name", maxlength: 200, size: 28, placeholder: "optional" })),
    h("label", {}, "Notes", h("textarea", { name: "notes", rows: 1, cols: 36, maxlength: 10000, placeholder: "optional" })),
    h("label", {}, "Trial", trialSelect),
    h("fieldset", {}, h("legend", {}, "Filters"), names.map((f, i) => h("label", {}, filterBoxes[i], label(f))), filterReason),
    calibrations,
    protocol,
    number("population", 60, 4),
    number("generations", 60, 1),
    number("seed", 1, 0),
    h("label", {}, "Initialisation", h("select", { name: "initialisation" }, h("option", { value: "cold" }, "cold (paper)"), h("option", { value: "warm" }, "warm"))),
    h("label", { title: "window: one GA run per optimisation window (the paper's); pooled: one per filter × calibration, fitted to every window" }, "Objective",
      h("select", { name: "objective" }, h("option", { value: "" }, "default"), h("option", { value: "window" }, "window (paper)"), h("option", { value: "pooled" }, "pooled"))),
    h("label", { title: "the initialisation the GA tunes with: the study's own, or cold-started windows whatever the validation's (for warm studies)" }, "Tune with",
      h("select", { name: "tune_init" }, h("option", { value: "" }, "default"), h("option", { value: "same" }, "same initialisation"), h("option", { value: "cold" }, "cold windows"))),
    optional("restarts", "GA runs per unit of work from derived seeds; the best training fitness is kept", "1", { type: "number", min: 1, max: 64, step: 1 }),
    h("label", { title: "start a quarter of each GA run's population at what the trial's rests say about the sensor noise" }, "Data seeding",
      h("select", { name: "seed_from_data" }, h("option", { value: "" }, "default"), h("option", { value: "on" }, "on"), h("option", { value: "off" }, "off"))),
    h("button", { type: "submit" }, "Start study"),
  );
  fitFilters();
  return h("div", {}, h("h2", {}, "Start a study"), form, status);
}
