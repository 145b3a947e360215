// The study's repeated-measures ANOVA as SPSS lays it out: the tests of within-subjects
// effects with Mauchly's test and the Greenhouse–Geisser, Huynh–Feldt and lower-bound
// corrections, then the estimated marginal means and the Bonferroni-corrected pairwise
// comparisons. The caveat about what the subjects are comes first.

import { get } from "../api.js";
import { apiCsvLink, h, fmt, fmtP, fmtSmall, label, richText, tableBlock } from "../dom.js";
import { caveat } from "./intervals.js";

export async function render(root, { id }, ctx) {
  const { statistics } = await get(`/api/studies/${id}/statistics`, ctx);
  const anova = statistics.anova;
  root.append(caveat(statistics) || h("div", { class: "note small", dataset: { testid: "caveat" } }, "Subjects are not independent samples unless they are separate trials."));
  if (!anova) {
    root.append(h("div", { class: "note" }, "No repeated-measures ANOVA: ", richText(statistics.unavailable || "not computed"), "."));
    return;
  }
  root.append(
    h(
      "p",
      { class: "lead" },
      `Factors: ${anova.factors.map((f) => `${f.name} (${f.levels.map(label).join(", ")})`).join("; ")}. ${anova.n_subjects} subjects (${statistics.subjects}). ` +
        `Mauchly's χ² uses the ${anova.mauchly_approximation} approximation. `,
      apiCsvLink(`/api/studies/${id}/statistics?format=csv`, `study-${id}-anova-cells.csv`, "The cells it was computed from (CSV, from the API)"),
      ".",
    ),
    h("h2", {}, "Tests of within-subjects effects"),
    tableBlock(effectsTable(anova.effects), { filename: `study-${id}-anova-effects.csv` }),
    h("h2", {}, "Mauchly's test of sphericity"),
    tableBlock(mauchlyTable(anova.effects), { filename: `study-${id}-mauchly.csv` }),
    h("h2", {}, `Estimated marginal means (${Math.round(100 * anova.confidence_level)}% CI)`),
    h("div", { class: "grid2" }, anova.marginal_means.filter((m) => m.factors.length < 3).map((m) => meansTable(m, id))),
    collapsed("Three-way cell means", anova.marginal_means.filter((m) => m.factors.length >= 3).map((m) => meansTable(m, id))),
    h("h2", {}, "Pairwise comparisons"),
    h("div", { class: "grid2" }, anova.pairwise.map((f, i) => pairwiseTable(f, `study-${id}-pairwise-${i + 1}.csv`))),
    collapsed("Simple pairwise comparisons (one factor within each level of another)", (anova.simple_pairwise || []).map((f, i) => pairwiseTable(f, `study-${id}-simple-pairwise-${i + 1}.csv`))),
    anova.notes && anova.notes.length ? h("div", { class: "note small", dataset: { testid: "anova-notes" } }, richText(anova.notes.join(" "))) : null,
  );
}

function collapsed(title, children) {
  return children.length ? h("details", { class: "card" }, h("summary", {}, `${title} (${children.length})`), h("div", { class: "grid2" }, children)) : null;
}

function effectsTable(effects) {
  const head = ["Effect", "Correction", "SS", "df", "MS", "F", "p", "partial η²", "ε"];
  const rows = [];
  for (const e of effects) {
    const corrections = [
      ["sphericity assumed", { df1: e.df1, df2: e.df2, ms: e.ms, ms_error: e.ms_error, p: e.p, epsilon: 1 }],
      ["Greenhouse–Geisser", e.greenhouse_geisser],
      ["Huynh–Feldt", e.huynh_feldt],
      ["lower bound", e.lower_bound],
    ];
    corrections.forEach(([name, c], i) => {
      rows.push(
        h(
          "tr",
          { dataset: { effect: e.effect, correction: name } },
          i === 0 ? h("th", { rowspan: 4 }, e.effect) : null,
          h("td", {}, name),
          h("td", { class: "num", dataset: { value: e.ss } }, fmt(e.ss, 3)),
          h("td", { class: "num" }, `${fmt(c.df1, Number.isInteger(c.df1) ? 0 : 3)}, ${fmt(c.df2, Number.isInteger(c.df2) ? 0 : 3)}`),
          h("td", { class: "num" }, fmt(c.ms, 3)),
          h("td", { class: "num", dataset: { value: e.f } }, fmt(e.f, 3)),
          h("td", { class: "num", dataset: { value: c.p, stat: "p" } }, fmtP(c.p)),
          h("td", { class: "num" }, i === 0 ? fmt(e.partial_eta_squared, 3) : ""),
          h("td", { class: "num" }, fmt(c.epsilon, 3)),
        ),
      );
    });
  }
  return h("table", { class: "data", dataset: { testid: "anova" } }, h("thead", {}, h("tr", {}, head.map((t) => h("th", {}, t)))), h("tbody", {}, rows));
}

function mauchlyTable(effects) {
  const head = ["Effect", "W", "χ²", "df", "p", "ε GG", "ε HF", "ε lower bound"];
  return h(
    "table",
    { class: "data", dataset: { testid: "mauchly" } },
    h("thead", {}, h("tr", {}, head.map((t) => h("th", {}, t)))),
    h(
      "tbody",
      {},
      effects.map((e) => {
        const m = e.mauchly;
        return h(
          "tr",
          {},
          h("th", {}, e.effect),
          h("td", { class: "num", dataset: m.applicable ? { value: m.w, stat: "w" } : {} }, m.applicable ? fmtSmall(m.w, 4) : "1 (two levels)"),
          h("td", { class: "num" }, m.applicable ? fmt(m.chi_square, 3) : "–"),
          h("td", { class: "num" }, m.df),
          h("td", { class: "num", dataset: m.applicable ? { value: m.p, stat: "p" } : {} }, m.applicable ? fmtP(m.p) : "–"),
          h("td", { class: "num" }, fmt(e.greenhouse_geisser.epsilon, 3)),
          h("td", { class: "num" }, fmt(e.huynh_feldt.epsilon, 3)),
          h("td", { class: "num" }, fmt(e.lower_bound.epsilon, 3)),
        );
      }),
    ),
  );
}

function meansTable(m, id) {
  return tableBlock(
    h(
      "table",
      { class: "data" },
      h("thead", {}, h("tr", {}, [...m.factors, "mean", "SE", "CI lower", "CI upper"].map((t) => h("th", {}, t)))),
      h(
        "tbody",
        {},
        m.cells.map((c) => h("tr", {}, c.levels.map((l) => h("td", {}, label(l))), [c.mean, c.standard_error, c.ci_lower, c.ci_upper].map((v) => h("td", { class: "num", dataset: { value: v } }, fmt(v, 3))))),
      ),
    ),
    { title: m.effect, filename: `study-${id}-means-${m.factors.join("-")}.csv` },
  );
}

function pairwiseTable(family, filename) {
  const within = family.within ? ` within ${family.within.factor} = ${label(family.within.level)}` : "";
  return h(
    "div",
    {},
    h("p", { class: "small muted" }, `${family.adjustment} over ${family.family_size} comparisons (`, richText(family.family), ")."),
    tableBlock(h(
      "table",
      { class: "data" },
      h("thead", {}, h("tr", {}, ["I", "J", "I − J", "SE", "t", "df", "p (adj.)", "CI"].map((t) => h("th", {}, t)))),
      h(
        "tbody",
        {},
        family.comparisons.map((c) =>
          h(
            "tr",
            {},
            h("td", {}, label(c.level_i)),
            h("td", {}, label(c.level_j)),
            h("td", { class: "num" }, fmt(c.mean_difference, 3)),
            h("td", { class: "num" }, fmt(c.standard_error, 3)),
            h("td", { class: "num" }, fmt(c.t, 3)),
            h("td", { class: "num" }, c.df),
            h("td", { class: "num", dataset: { value: c.p_bonferroni, stat: "p" } }, fmtP(c.p_bonferroni)),
            h("td", { class: "num" }, `${fmt(c.ci_lower, 3)} – ${fmt(c.ci_upper, 3)}`),
          ),
        ),
      ),
    ), { title: `${family.factor}${within}`, filename }),
  );
}
