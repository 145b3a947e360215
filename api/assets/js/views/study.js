// One study: its name and notes (editable), the answer first — the headline of a completed
// study, above everything else — then its configuration and one tab per way of looking at its
// result (Table 1, verdict, tuned parameters, angle traces, RMSE with 95% CI, GA convergence,
// ANOVA). A study that has not completed shows its live convergence instead (live.js), and a
// cancelled or failed one what its finished GA runs computed. It can be cancelled and
// deleted from here.

import { del, get, patch, post } from "../api.js";
import { errorBox, h, label, richText, stateBadge } from "../dom.js";
import { headline } from "./headline.js";
import * as live from "./live.js";
import * as table1 from "./table1.js";
import * as parameters from "./parameters.js";
import * as traces from "./traces.js";
import * as intervals from "./intervals.js";
import * as convergence from "./convergence.js";
import * as anova from "./anova.js";
import * as verdict from "./verdict.js";

const TABS = [
  ["table1", "Table 1", table1.render],
  ["verdict", "Verdict", verdict.render],
  ["parameters", "Tuned parameters", parameters.renderStudy],
  ["traces", "Angle traces", traces.render],
  ["intervals", "RMSE · 95% CI", intervals.render],
  ["convergence", "GA convergence", convergence.render],
  ["anova", "ANOVA", anova.render],
];

/** The `data-view` name of a tab. */
export function viewName(tab) {
  return tab === "parameters" ? "study-parameters" : tab;
}

export async function render(root, id, tab, ctx) {
  const record = await get(`/api/studies/${id}`, ctx);
  document.body.dataset.file = `study-${id}`;
  const config = record.config || {};
  const ga = config.ga || {};
  const stateHolder = h("span", {}, stateBadge(record.state));
  const actions = h("div", { class: "actions" });
  let shown = null;
  const setState = (state) => {
    if (state === shown) return; // progress events repeat the state: keep the buttons as they are
    shown = state;
    stateHolder.replaceChildren(stateBadge(state));
    actions.replaceChildren(...actionButtons(id, state, actions));
  };
  setState(record.state);
  root.append(h("div", { class: "title-row" }, h("h1", {}, record.name ? record.name : `Study ${id}`, " ", stateHolder, record.name ? h("span", { class: "muted small" }, ` study ${id}`) : null), actions));
  root.append(textEditor(record));
  const completed = record.state === "completed";
  // The answer first: for a completed study, before its configuration and tabs.
  const result = completed ? await get(`/api/studies/${id}/result`, ctx) : null;
  if (result) root.append(headline(result, id));
  root.append(
    h(
      "dl",
      { class: "kv card small" },
      h("dt", {}, "Trials"), h("dd", {}, record.trial_ids.join(", ")),
      h("dt", {}, "Filters"), h("dd", {}, (config.filters || []).map(label).join(", ")),
      h("dt", {}, "Calibrations"), h("dd", {}, (config.calibrations || []).join(", ") || "all of the trial's"),
      h("dt", {}, "GA"), h("dd", {}, `population ${ga.population}, ${ga.generations} generations, seed ${config.seed}`),
      h("dt", {}, "Protocol"), h("dd", {}, protocolText(config)),
    ),
  );
  const body = h("section");
  if (!completed) {
    root.append(body);
    await live.render(body, record, ctx, setState);
    return;
  }
  root.append(h("nav", { class: "tabs" }, TABS.map(([key, title]) => h("a", { href: `#/studies/${id}/${key}`, class: key === tab ? "active" : "" }, title))), body);
  const render = TABS.find(([key]) => key === tab)[2];
  await render(body, { id, record, config, result }, ctx);
}

/** Cancel (while it may still run) and Delete. */
function actionButtons(id, state, host) {
  const status = (error) => host.append(errorBox(error));
  const running = state === "queued" || state === "running";
  return [
    running ? h("button", { type: "button", class: "secondary", dataset: { testid: "cancel-study" }, onclick: () => post(`/api/studies/${id}/cancel`).catch(status) }, "Cancel") : null,
    h("button", {
      type: "button",
      class: "secondary danger",
      dataset: { testid: "delete-study" },
      onclick: async () => {
        if (!window.confirm(`Delete study ${id} with its results? A running study is stopped first.`)) return;
        try {
          await del(`/api/studies/${id}`);
          location.hash = "#/studies";
        } catch (error) {
          status(error);
        }
      },
    }, "Delete"),
  ].filter(Boolean);
}

/** The study's notes, and a form to change its name and notes (PATCH /api/studies/{id}). */
function textEditor(record) {
  const notes = h("div", { class: "notes", dataset: { testid: "study-notes" } }, record.notes ? richText(record.notes) : h("span", { class: "muted" }, "No notes."));
  const name = h("input", { name: "name", value: record.name || "", maxlength: 200, size: 40, placeholder: `Study ${record.id}` });
  const text = h("textarea", { name: "notes", rows: 3, cols: 60, maxlength: 10000 }, record.notes || "");
  const status = h("div");
  const form = h(
    "form",
    {
      class: "card inline",
      hidden: true,
      dataset: { testid: "edit-study" },
      onsubmit: async (e) => {
        e.preventDefault();
        status.replaceChildren();
        try {
          await patch(`/api/studies/${record.id}`, { name: name.value, notes: text.value });
          window.dispatchEvent(new HashChangeEvent("hashchange"));
        } catch (error) {
          status.append(errorBox(error));
        }
      },
    },
    h("label", {}, "Name", name),
    h("label", {}, "Notes", text),
    h("button", { type: "submit" }, "Save"),
    status,
  );
  const edit = h("button", { type: "button", class: "secondary small", dataset: { testid: "edit-study-open" }, onclick: () => { form.hidden = !form.hidden; } }, "Edit name and notes");
  return h("div", { class: "study-text" }, h("div", { class: "notes-row" }, notes, edit), form);
}

function protocolText(config) {
  const p = config.protocol || {};
  const parts = [];
  if (p.trim_s !== undefined) parts.push(`trim ${p.trim_s} s`);
  if (p.start_count !== undefined) parts.push(`${p.start_count} starts per half`);
  if (p.start_spacing_s !== undefined) parts.push(`spacing ${p.start_spacing_s} s`);
  if (p.window_s !== undefined && p.window_s !== null) parts.push(`window ${p.window_s} s`);
  parts.push(`${config.initialisation || "cold"} initialisation${config.tune_init === "cold" && config.initialisation === "warm" ? " (tuned on cold windows)" : ""}`);
  parts.push(`objective ${config.objective || "window"}, ${config.restarts || 1} restart(s)${config.seed_from_data ? ", seeded from the rests" : ""}`);
  return parts.join(", ");
}
