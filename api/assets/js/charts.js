// Chart.js (vendored, global `Chart`) set up the way every plot here wants it: no animation
// (plots are data, and tests and screenshots see the final frame), responsive to their box,
// and a plugin that draws confidence intervals as error bars on bar charts.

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
 * A chart in a box `[data-plot=NAME]` appended to `parent`; registered in `ctx.charts` so the
 * router destroys it on navigation. Returns the chart.
 */
export function plot(parent, name, config, ctx, { title, tall = false } = {}) {
  const box = document.createElement("div");
  box.className = tall ? "plot tall" : "plot";
  box.dataset.plot = name;
  const canvas = document.createElement("canvas");
  canvas.setAttribute("role", "img");
  canvas.setAttribute("aria-label", title || name);
  box.append(canvas);
  if (title) {
    const h = document.createElement("h3");
    h.textContent = title;
    parent.append(h);
  }
  parent.append(box);
  const chart = new Chart(canvas, config);
  ctx.charts.push(chart);
  return chart;
}
