// Charts with uPlot (vendored). Every chart is registered in window.dualarmCharts[id] so that tests (and the
// curious) can read the data a chart draws: chart.data is uPlot's [xs, ys...] arrays.
import uPlot from "/vendor/uplot/uPlot.esm.js";

window.dualarmCharts = window.dualarmCharts || {};
const COLORS = ["#2f6fde", "#e8710a", "#1e8e3e", "#c0392b", "#8e44ad", "#16a085", "#d35400", "#2c3e50", "#7f8c8d", "#b7950b"];
export const color = (i) => COLORS[i % COLORS.length];

function withAlpha(hex, a) {
  const n = parseInt(hex.slice(1), 16);
  return `rgba(${(n >> 16) & 255},${(n >> 8) & 255},${n & 255},${a})`;
}

// Draw shaded x-ranges (e.g. the disturbance window) under the series.
function shadePlugin(ranges) {
  return {
    hooks: {
      drawClear: (u) => {
        const { ctx } = u;
        ctx.save();
        ctx.fillStyle = "rgba(232,113,10,0.12)";
        for (const [x0, x1] of ranges) {
          const a = u.valToPos(x0, "x", true), b = u.valToPos(x1, "x", true);
          ctx.fillRect(a, u.bbox.top, b - a, u.bbox.height);
        }
        ctx.restore();
      },
    },
  };
}

// series: [{label, points: [[x, y], ...]}] on possibly different xs -> joined on the union of xs.
export function joinSeries(series) {
  const xs = [...new Set(series.flatMap((s) => s.points.map((p) => p[0])))].sort((a, b) => a - b);
  const index = new Map(xs.map((x, i) => [x, i]));
  const ys = series.map((s) => {
    const arr = new Array(xs.length).fill(null);
    for (const [x, y] of s.points) arr[index.get(x)] = y;
    return arr;
  });
  return [xs, ...ys];
}

/**
 * lineChart(el, id, {title, xLabel, yLabel, series: [{label, points}], bands: [{label, x, mean, std}], shade, yRange})
 * Replaces the chart registered under id (live updates redraw in place).
 */
export function lineChart(el, id, opts) {
  const width = Math.max(320, el.clientWidth || 480);
  let data, series = [{ label: opts.xLabel || "x" }], bands = [];
  if (opts.bands) {
    const xs = opts.bands.length ? opts.bands[0].x : [];
    data = [xs];
    opts.bands.forEach((b, i) => {
      const c = color(i);
      const lo = b.mean.map((m, k) => (m === null ? null : m - b.std[k]));
      const hi = b.mean.map((m, k) => (m === null ? null : m + b.std[k]));
      const base = data.length;
      data.push(hi, b.mean, lo);
      series.push({ label: `${b.label} +std`, stroke: withAlpha(c, 0.25), width: 1, points: { show: false } });
      series.push({ label: b.label, stroke: c, width: 2, spanGaps: true, points: { show: false } });
      series.push({ label: `${b.label} -std`, stroke: withAlpha(c, 0.25), width: 1, points: { show: false } });
      bands.push({ series: [base, base + 2], fill: withAlpha(c, 0.15) });
    });
  } else {
    data = joinSeries(opts.series);
    opts.series.forEach((s, i) => series.push({ label: s.label, stroke: color(i), width: 1.5, spanGaps: true, points: { show: s.points.length < 60 } }));
  }
  const options = {
    width, height: opts.height || 240, series, bands,
    scales: { x: { time: false }, y: opts.yRange ? { range: opts.yRange } : {} },
    axes: [{ label: opts.xLabel, size: 40 }, { label: opts.yLabel, size: 60 }],
    legend: { show: true },
    plugins: opts.shade ? [shadePlugin(opts.shade)] : [],
  };
  const old = window.dualarmCharts[id];
  if (old) old.destroy();
  el.innerHTML = "";
  const chart = new uPlot(options, data, el);
  chart.dualarm = { id, bands: opts.bands ? opts.bands.length : 0, nSeries: opts.series ? opts.series.length : 0 };
  window.dualarmCharts[id] = chart;
  return chart;
}

export function destroyCharts() {
  for (const [id, chart] of Object.entries(window.dualarmCharts)) {
    chart.destroy();
    delete window.dualarmCharts[id];
  }
}

// Mean and std over several series ([[x, y], ...] each) at the points of `grid` (linear interpolation, only
// inside each series' own x range); n = how many series have a value there.
export function meanStd(seriesList, grid) {
  const mean = [], std = [], n = [];
  for (const gx of grid) {
    const vals = [];
    for (const s of seriesList) {
      if (!s.length || gx < s[0][0] || gx > s[s.length - 1][0]) continue;
      let j = 0;
      while (j < s.length - 1 && s[j + 1][0] < gx) j++;
      const [x0, y0] = s[j], [x1, y1] = s[Math.min(j + 1, s.length - 1)];
      vals.push(x1 === x0 ? y0 : y0 + ((y1 - y0) * (gx - x0)) / (x1 - x0));
    }
    n.push(vals.length);
    if (vals.length) {
      const m = vals.reduce((a, b) => a + b, 0) / vals.length;
      mean.push(m); std.push(Math.sqrt(vals.reduce((a, b) => a + (b - m) ** 2, 0) / vals.length));
    } else { mean.push(null); std.push(null); }
  }
  return { x: grid, mean, std, n };
}

export const linspace = (top, count) => Array.from({ length: count }, (_, k) => (count === 1 ? top : (top * k) / (count - 1)));
