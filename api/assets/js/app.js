// The dashboard's router: one page, hash routes, one view at a time. Each view is a module
// whose `render(root, params, ctx)` fills `root`; `ctx.signal` aborts when the user navigates
// away (closing event streams and pending requests), and `ctx.charts` collects the charts to
// destroy. When a view has finished loading, <body data-view=NAME data-ready=true> says so,
// which is what the browser tests wait for.

import { ApiError, setToken } from "./api.js";
import { clear, errorBox, h } from "./dom.js";
import * as trials from "./views/trials.js";
import * as studies from "./views/studies.js";
import * as study from "./views/study.js";
import * as parameters from "./views/parameters.js";
import * as calibrations from "./views/calibrations.js";

const routes = [
  { pattern: /^\/trials$/, view: "trials", nav: "trials", render: trials.render },
  { pattern: /^\/studies$/, view: "studies", nav: "studies", render: studies.render },
  { pattern: /^\/parameters$/, view: "parameters", nav: "parameters", render: parameters.renderAll },
  { pattern: /^\/calibrations$/, view: "calibrations", nav: "calibrations", render: calibrations.render },
  {
    pattern: /^\/studies\/(\d+)(?:\/(table1|verdict|parameters|traces|intervals|convergence|anova))?$/,
    view: (m) => study.viewName(m[2] || "table1"),
    nav: "studies",
    render: (root, m, ctx) => study.render(root, Number(m[1]), m[2] || "table1", ctx),
  },
];

let current = null;

function parseHash() {
  const raw = location.hash.replace(/^#/, "") || "/studies";
  const [path, query = ""] = raw.split("?");
  return { path, query: new URLSearchParams(query) };
}

async function navigate() {
  if (current) {
    current.controller.abort();
    for (const chart of current.charts) chart.destroy();
  }
  const { path, query } = parseHash();
  const root = clear(document.getElementById("view"));
  document.body.dataset.ready = "false";
  document.body.dataset.file = "kftune"; // the stem of downloaded plots (a study view names its study)
  const route = routes.find((r) => r.pattern.test(path));
  const controller = new AbortController();
  const ctx = { signal: controller.signal, charts: [], query, rerender: navigate };
  current = { controller, charts: ctx.charts };
  for (const a of document.querySelectorAll("[data-nav]")) a.classList.toggle("active", route && a.dataset.nav === route.nav);
  if (!route) {
    document.body.dataset.view = "not-found";
    root.append(errorBox(new Error(`No such page: ${path}`)));
    document.body.dataset.ready = "true";
    return;
  }
  const match = path.match(route.pattern);
  document.body.dataset.view = typeof route.view === "function" ? route.view(match) : route.view;
  try {
    await route.render(root, match, ctx);
  } catch (error) {
    if (error.name === "AbortError") return;
    if (error instanceof ApiError && error.status === 401) {
      root.append(tokenForm());
    } else {
      root.append(errorBox(error));
    }
  }
  if (!controller.signal.aborted) document.body.dataset.ready = "true";
}

/** Shown when the service wants a token (it was started with --token). */
function tokenForm() {
  const input = h("input", { type: "password", name: "token", autocomplete: "off", size: 40 });
  return h(
    "form",
    {
      class: "card inline",
      dataset: { testid: "token-form" },
      onsubmit: (e) => {
        e.preventDefault();
        setToken(input.value.trim());
        navigate();
      },
    },
    h("label", {}, "This service needs its API token", input),
    h("button", { type: "submit" }, "Use token"),
  );
}

window.addEventListener("hashchange", navigate);
window.addEventListener("DOMContentLoaded", () => {
  if (!location.hash) history.replaceState(null, "", "#/studies");
  navigate();
});
