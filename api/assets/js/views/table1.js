// Table 1 of the paper for one study: mean validation RMSE (degrees) per segment and over
// segments, and the fraction of steps that used an accelerometer, for every filter and the
// baselines under every calibration. The SD over the validations shows on hover; the lowest
// RMSE of each row is bold.

import { get } from "../api.js";
import { fmt, h, label, tableBlock, isBaseline } from "../dom.js";

export async function render(root, { id }, ctx) {
  const { table1 } = await get(`/api/studies/${id}/results`, ctx);
  root.append(
    h("p", { class: "lead" }, "Mean over the optimisation × validation start combinations. RMSE in degrees; the last row is the fraction of steps whose update used an accelerometer. Hover a cell for its SD. The segment column stays in place while the table scrolls sideways."),
    tableBlock(table(table1), {
      filename: `study-${id}-table1.csv`,
      apiCsv: `/api/studies/${id}/results?format=csv`,
      apiCsvText: "result rows (CSV, from the API)",
    }),
  );
}

function table(t) {
  // Header: one group per method, one column per calibration under it.
  const methods = [];
  for (const c of t.columns) {
    const last = methods[methods.length - 1];
    if (last && last.method === c.method) last.span += 1;
    else methods.push({ method: c.method, span: 1 });
  }
  const thead = h(
    "thead",
    {},
    h("tr", { class: "group-head" }, h("th", { class: "sticky" }, ""), methods.map((m) => h("th", { colspan: m.span, class: isBaseline(m.method) ? "baseline" : "" }, label(m.method)))),
    h("tr", {}, h("th", { class: "sticky" }, "segment"), t.columns.map((c) => h("th", { class: "num", title: `protocol group: ${c.group}`, dataset: { csv: `${c.calibration} (${c.group})` } }, c.calibration, h("div", { class: "muted small" }, c.group)))),
  );
  const tbody = h(
    "tbody",
    {},
    t.rows.map((row) => {
      const isRmse = row.label !== "accel use";
      const values = row.cells.map((c) => (c && typeof c.mean === "number" ? c.mean : null));
      const finite = values.filter((v) => v !== null);
      const best = isRmse && finite.length ? Math.min(...finite) : null;
      return h(
        "tr",
        {},
        h("th", { class: "sticky", dataset: { testid: "segment-cell" } }, row.label === "accel use" ? "accel use (fraction)" : row.label),
        row.cells.map((cell, i) => {
          const col = t.columns[i];
          const v = values[i];
          const classes = ["num"];
          if (v !== null && v === best) classes.push("best");
          if (isBaseline(col.method)) classes.push("baseline");
          const attrs = { class: classes.join(" "), dataset: { row: row.label, column: `${col.method}/${col.calibration}` } };
          if (v !== null) {
            attrs.dataset.value = String(v);
            if (cell && typeof cell.sd === "number") attrs.title = `SD ${fmt(cell.sd, 3)}`;
          }
          return h("td", attrs, fmt(v, 2));
        }),
      );
    }),
  );
  return h("table", { class: "data wide", dataset: { testid: "table1" } }, thead, tbody);
}
