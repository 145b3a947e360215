// Chart.js (vendored, global `Chart`) set up the way every plot here wants it: no animation
// (plots are data, and tests and screenshots see the final frame), responsive to their box,
// and a plugin that draws confidence intervals as error bars on bar charts.

import { saveBlob } from "./dom.js";

const Chart = window.Chart;

Chart.defaults.animation = false;
Chart.defaults.responsive = true;
Chart.defaults.maintainAspectRatio = false;
Chart.defaults.font.family = getComputedStyle(document.documentElement).fontFamily;
Chart.defaults.color = "#1d2330";

/** Error bars from each dataset's `intervals: [[lower, upper], …]` (bar charts). */
const errorBars = {
  id: "kftuneErrorBars",
  afterDatasetsDraw(chart) {
    const { ctx } = chart;
    const y = chart.scales.y;
    chart.data.datasets.forEach((dataset, d) => {
      if (!dataset.intervals) return;
      const meta = chart.getDatasetMeta(d);
      if (meta.hidden) return;
      ctx.save();
      const area = chart.chartArea;
      ctx.beginPath();
      ctx.rect(area.left, area.top, area.right - area.left, area.bottom - area.top);
      ctx.clip();
      ctx.strokeStyle = "#111827";
      ctx.lineWidth = 1.5;
      meta.data.forEach((bar, i) => {
        const ci = dataset.intervals[i];
        if (!ci || ci.some((v) => v === null || !Number.isFinite(v))) return;
        const top = y.getPixelForValue(ci[1]);
        const bottom = y.getPixelForValue(ci[0]);
        const half = Math.min(8, (bar.width || 12) / 4);
        ctx.beginPath();
        ctx.moveTo(bar.x, top);
        ctx.lineTo(bar.x, bottom);
        ctx.moveTo(bar.x - half, top);
        ctx.lineTo(bar.x + half, top);
        ctx.moveTo(bar.x - half, bottom);
        ctx.lineTo(bar.x + half, bottom);
        ctx.stroke();
      });
      ctx.restore();
    });
  },
};
Chart.register(errorBars);

export const COLORS = ["#2563eb", "#dc2626", "#16a34a", "#9333ea", "#ea580c", "#0891b2", "#ca8a04", "#db2777"];

/**
 * A chart in a box `[data-plot=NAME]` appended to `parent`, with PNG and SVG downloads;
 * registered in `ctx.charts` so the router destroys it on navigation. The box's
 * `data-series` lists the datasets' labels (what the plot shows, for tests and scripts).
 * Returns the chart.
 */
export function plot(parent, name, config, ctx, { title, tall = false } = {}) {
  const box = document.createElement("div");
  box.className = tall ? "plot tall" : "plot";
  box.dataset.plot = name;
  const canvas = document.createElement("canvas");
  canvas.setAttribute("role", "img");
  canvas.setAttribute("aria-label", title || name);
  box.append(canvas);
  const bar = document.createElement("div");
  bar.className = "toolbar";
  if (title) {
    const h = document.createElement("h3");
    h.textContent = title;
    bar.append(h);
  }
  const spacer = document.createElement("span");
  spacer.className = "spacer";
  bar.append(spacer);
  const figure = document.createElement("div");
  figure.className = "figure";
  figure.append(bar, box);
  parent.append(figure);
  const chart = new Chart(canvas, config);
  ctx.charts.push(chart);
  const file = `${(document.body.dataset.file || "kftune")}-${name}`;
  bar.append(
    button("PNG", name, "png", () => canvas.toBlob((blob) => blob && saveBlob(blob, `${file}.png`), "image/png")),
    button("SVG", name, "svg", () => saveBlob(new Blob([toSvg(chart, title || name)], { type: "image/svg+xml" }), `${file}.svg`)),
  );
  markSeries(chart);
  return chart;
}

/** Record the labels of `chart`'s datasets on its box (call again after changing them). */
export function markSeries(chart) {
  const box = chart.canvas.parentElement;
  if (box) box.dataset.series = JSON.stringify(chart.data.datasets.map((d) => d.label));
}

function button(text, name, kind, onclick) {
  const b = document.createElement("button");
  b.type = "button";
  b.className = "secondary small";
  b.textContent = text;
  b.title = `Download this plot as ${text}`;
  b.dataset.testid = `plot-${kind}`;
  b.dataset.plotName = name;
  b.addEventListener("click", onclick);
  return b;
}

const esc = (s) => String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[c]);
const n = (v) => (Number.isFinite(v) ? Math.round(v * 10) / 10 : 0);

/**
 * The chart as a vector SVG: its axes with their ticks and titles, every visible dataset as
 * Chart.js laid it out (lines as polylines, bars as rectangles, points as circles), the
 * error bars, and a legend. Positions are the chart's own pixels, so it matches the canvas.
 */
export function toSvg(chart, title) {
  const { width, height } = chart;
  const area = chart.chartArea;
  const out = [];
  out.push(`<svg xmlns="http://www.w3.org/2000/svg" width="${width}" height="${height + 24}" viewBox="0 -24 ${width} ${height + 24}" font-family="sans-serif" font-size="11">`);
  out.push(`<title>${esc(title)}</title><rect x="0" y="-24" width="${width}" height="${height + 24}" fill="#fff"/>`);
  out.push(`<text x="${width / 2}" y="-8" text-anchor="middle" font-size="13" font-weight="bold">${esc(title)}</text>`);
  out.push(`<defs><clipPath id="area"><rect x="${n(area.left)}" y="${n(area.top)}" width="${n(area.right - area.left)}" height="${n(area.bottom - area.top)}"/></clipPath></defs>`);
  for (const scale of Object.values(chart.scales)) {
    if (!scale.options.display) continue;
    const horizontal = scale.isHorizontal();
    const g = [`<g class="axis" data-axis="${esc(scale.id)}">`];
    if (horizontal) g.push(`<line x1="${n(area.left)}" y1="${n(area.bottom)}" x2="${n(area.right)}" y2="${n(area.bottom)}" stroke="#444"/>`);
    else g.push(`<line x1="${n(area.left)}" y1="${n(area.top)}" x2="${n(area.left)}" y2="${n(area.bottom)}" stroke="#444"/>`);
    scale.ticks.forEach((tick, i) => {
      const p = scale.getPixelForTick(i);
      const text = esc(Array.isArray(tick.label) ? tick.label.join(" ") : (tick.label ?? ""));
      if (horizontal) {
        g.push(`<line x1="${n(p)}" y1="${n(area.top)}" x2="${n(p)}" y2="${n(area.bottom)}" stroke="#e5e7eb"/>`);
        g.push(`<text x="${n(p)}" y="${n(area.bottom + 14)}" text-anchor="middle">${text}</text>`);
      } else {
        g.push(`<line x1="${n(area.left)}" y1="${n(p)}" x2="${n(area.right)}" y2="${n(p)}" stroke="#e5e7eb"/>`);
        g.push(`<text x="${n(area.left - 4)}" y="${n(p + 4)}" text-anchor="end">${text}</text>`);
      }
    });
    const t = scale.options.title;
    if (t && t.display && t.text) {
      if (horizontal) g.push(`<text x="${n((area.left + area.right) / 2)}" y="${n(height - 4)}" text-anchor="middle">${esc(t.text)}</text>`);
      else g.push(`<text transform="translate(12 ${n((area.top + area.bottom) / 2)}) rotate(-90)" text-anchor="middle">${esc(t.text)}</text>`);
    }
    g.push("</g>");
    out.push(g.join(""));
  }
  const legend = [];
  chart.data.datasets.forEach((dataset, d) => {
    const meta = chart.getDatasetMeta(d);
    if (meta.hidden || !chart.isDatasetVisible(d)) return;
    const color = esc(dataset.borderColor || "#333");
    const fill = esc(dataset.backgroundColor || color);
    const g = [`<g class="dataset" data-label="${esc(dataset.label ?? "")}" clip-path="url(#area)">`];
    const type = meta.type;
    if (type === "bar") {
      for (const bar of meta.data) {
        const props = bar.getProps(["x", "y", "base", "width"], true);
        const top = Math.min(props.y, props.base);
        g.push(`<rect x="${n(props.x - props.width / 2)}" y="${n(top)}" width="${n(props.width)}" height="${n(Math.abs(props.base - props.y))}" fill="${fill}" stroke="${color}"/>`);
      }
    } else {
      const points = meta.data.filter((p) => !p.skip && Number.isFinite(p.x) && Number.isFinite(p.y));
      const showLine = dataset.showLine !== false && type !== "scatter";
      if (showLine && points.length > 1) {
        const dash = dataset.borderDash && dataset.borderDash.length ? ` stroke-dasharray="${dataset.borderDash.join(" ")}"` : "";
        g.push(`<polyline fill="none" stroke="${color}" stroke-width="${dataset.borderWidth ?? 1.5}"${dash} points="${points.map((p) => `${n(p.x)},${n(p.y)}`).join(" ")}"/>`);
      }
      const radius = dataset.pointRadius ?? 3;
      if (!showLine || radius > 0) {
        for (const p of points) {
          if (dataset.pointStyle === "line") g.push(`<line x1="${n(p.x)}" y1="${n(p.y - radius)}" x2="${n(p.x)}" y2="${n(p.y + radius)}" stroke="${color}"/>`);
          else g.push(`<circle cx="${n(p.x)}" cy="${n(p.y)}" r="${Math.max(1, radius)}" fill="${fill}"/>`);
        }
      }
    }
    if (dataset.intervals) {
      const y = chart.scales[meta.yAxisID || "y"];
      meta.data.forEach((el, i) => {
        const ci = dataset.intervals[i];
        if (!ci || ci.some((v) => v === null || !Number.isFinite(v))) return;
        const top = y.getPixelForValue(ci[1]);
        const bottom = y.getPixelForValue(ci[0]);
        g.push(`<path d="M${n(el.x)} ${n(top)}V${n(bottom)}M${n(el.x - 4)} ${n(top)}h8M${n(el.x - 4)} ${n(bottom)}h8" stroke="#111827" fill="none"/>`);
      });
    }
    g.push("</g>");
    out.push(g.join(""));
    legend.push([dataset.label ?? "", color]);
  });
  // The legend along the top of the plot area.
  let x = area.left;
  const lg = ['<g class="legend">'];
  for (const [label, color] of legend) {
    lg.push(`<rect x="${n(x)}" y="${n(area.top - 14)}" width="10" height="10" fill="${color}"/><text x="${n(x + 14)}" y="${n(area.top - 5)}">${esc(label)}</text>`);
    x += 24 + 6.5 * String(label).length;
  }
  lg.push("</g>");
  out.push(lg.join(""), "</svg>");
  return out.join("\n");
}
