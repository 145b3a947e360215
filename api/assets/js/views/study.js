// One study: its configuration and state above, and one tab per way of looking at its result
// (Table 1, tuned parameters, angle traces, RMSE with 95% CI, GA convergence, ANOVA). The
// result endpoints answer 409 until the study has completed; the header says so and follows
// the study's progress meanwhile.

import { followEvents, get } from "../api.js";
import { h, label, stateBadge } from "../dom.js";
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
  const config = record.config || {};
  const ga = config.ga || {};
  const stateHolder = h("span", {}, stateBadge(record.state));
  root.append(
    h("h1", {}, `Study ${id} `, stateHolder),
    h(
      "dl",
      { class: "kv card small" },
      h("dt", {}, "Trials"), h("dd", {}, record.trial_ids.join(", ")),
      h("dt", {}, "Filters"), h("dd", {}, (config.filters || []).map(label).join(", ")),
      h("dt", {}, "Calibrations"), h("dd", {}, (config.calibrations || []).join(", ") || "all of the trial's"),
      h("dt", {}, "GA"), h("dd", {}, `population ${ga.population}, ${ga.generations} generations, seed ${config.seed}`),
      h("dt", {}, "Protocol"), h("dd", {}, protocolText(config)),
    ),
    h("nav", { class: "tabs" }, TABS.map(([key, title]) => h("a", { href: `#/studies/${id}/${key}`, class: key === tab ? "active" : "" }, title))),
  );
  const body = h("section");
  root.append(body);
  if (record.state !== "completed") {
    body.append(h("div", { class: "note" }, notReadyText(record)));
    if (record.state === "queued" || record.state === "running") {
      // Reload this tab when the study completes.
      followEvents(id, (name) => {
        if (name === "completed") ctx.rerender();
        else if (name === "failed" || name === "cancelled") stateHolder.replaceChildren(stateBadge(name));
      }, ctx.signal).catch(() => {});
    }
    return;
  }
  const render = TABS.find(([key]) => key === tab)[2];
  await render(body, { id, record, config }, ctx);
}

function protocolText(config) {
  const p = config.protocol || {};
  const parts = [];
  if (p.trim_s !== undefined) parts.push(`trim ${p.trim_s} s`);
  if (p.start_count !== undefined) parts.push(`${p.start_count} starts per half`);
  if (p.start_spacing_s !== undefined) parts.push(`spacing ${p.start_spacing_s} s`);
  if (p.window_s !== undefined && p.window_s !== null) parts.push(`window ${p.window_s} s`);
  parts.push(`${config.initialisation || "cold"} initialisation`);
  parts.push(`objective ${config.objective || "window"}, ${config.restarts || 1} restart(s)${config.seed_from_data ? ", seeded from the rests" : ""}`);
  return parts.join(", ");
}

function notReadyText(record) {
  switch (record.state) {
    case "failed": return `The study failed: ${record.error || "no reason recorded"}.`;
    case "cancelled": return "The study was cancelled; it has no results.";
    default: return `The study is ${record.state}; its results appear here when it completes.`;
  }
}
