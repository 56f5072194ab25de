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
 * lineChart(el, id, {title, xLabel, yLabel, series: [{label, points, color?, dash?}], bands: [{label, x, mean, std | lo, hi}], shade, yRange})
 * A band is mean +- std, or the interval [lo, hi] where the band gives one (e.g. a 95% interval).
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
      const lo = b.lo ?? b.mean.map((m, k) => (m === null ? null : m - b.std[k]));
      const hi = b.hi ?? b.mean.map((m, k) => (m === null ? null : m + b.std[k]));
      const base = data.length;
      data.push(hi, b.mean, lo);
      series.push({ label: `${b.label} +std`, stroke: withAlpha(c, 0.25), width: 1, points: { show: false } });
      series.push({ label: b.label, stroke: c, width: 2, spanGaps: true, points: { show: false } });
      series.push({ label: `${b.label} -std`, stroke: withAlpha(c, 0.25), width: 1, points: { show: false } });
      bands.push({ series: [base, base + 2], fill: withAlpha(c, 0.15) });
    });
  } else {
    data = joinSeries(opts.series);
    // a series may name its colour's index (s.color) and be dashed (s.dash), e.g. a reference beside its trace
    opts.series.forEach((s, i) => series.push({ label: s.label, stroke: color(s.color ?? i), width: s.dash ? 1 : 1.5, dash: s.dash,
      spanGaps: true, points: { show: s.points.length < 60 } }));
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
  // the band edges draw, but the legend lists each band once (its mean)
  chart.root.querySelectorAll(".u-legend .u-series").forEach((row, i) => { if (/[+-]std$/.test(series[i]?.label || "")) row.style.display = "none"; });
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

// meanStd on another grid -> values at the points of `grid` (null outside its range)
export function resample(ms, grid) {
  const at = (arr, gx) => {
    const xs = ms.x;
    if (!xs.length || gx < xs[0] || gx > xs[xs.length - 1]) return null;
    let j = 0;
    while (j < xs.length - 1 && xs[j + 1] < gx) j++;
    const a = arr[j], b = arr[Math.min(j + 1, xs.length - 1)];
    if (a === null || b === null) return a ?? b;
    const x0 = xs[j], x1 = xs[Math.min(j + 1, xs.length - 1)];
    return x1 === x0 ? a : a + ((b - a) * (gx - x0)) / (x1 - x0);
  };
  return { mean: grid.map((g) => at(ms.mean, g)), std: grid.map((g) => at(ms.std, g)) };
}

/**
 * barChart(el, id, {bars: [{label, mean, std}], yLabel, yRange}): bars with +-std whiskers on a canvas,
 * registered like the line charts (chart.data: [labels, means, stds]).
 */
export function barChart(el, id, opts) {
  const width = Math.max(320, el.clientWidth || 480), height = opts.height || 240;
  const canvas = document.createElement("canvas");
  const ratio = window.devicePixelRatio || 1;
  canvas.width = width * ratio; canvas.height = height * ratio;
  canvas.style.width = `${width}px`; canvas.style.height = `${height}px`;
  const ctx = canvas.getContext("2d");
  ctx.scale(ratio, ratio);
  // a bar's whisker: [b.lo, b.hi] where given (an interval), else mean +- std
  const whisker = (b) => (b.lo !== undefined && b.lo !== null ? [b.lo, b.hi] : b.std ? [b.mean - b.std, b.mean + b.std] : null);
  const [lo, hi] = opts.yRange || [0, Math.max(1e-9, ...opts.bars.map((b) => (whisker(b) ?? [0, b.mean ?? 0])[1]))];
  const left = 56, bottom = 30, top = 10, plotH = height - bottom - top, plotW = width - left - 10;
  const y = (v) => top + plotH * (1 - (v - lo) / (hi - lo));
  ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, width, height);
  ctx.strokeStyle = "#999"; ctx.fillStyle = "#333"; ctx.font = "12px sans-serif"; ctx.textAlign = "right";
  for (let k = 0; k <= 4; k++) {
    const v = lo + ((hi - lo) * k) / 4;
    ctx.fillText(v.toFixed(2), left - 6, y(v) + 4);
    ctx.beginPath(); ctx.moveTo(left, y(v)); ctx.lineTo(left + plotW, y(v)); ctx.strokeStyle = "#eee"; ctx.stroke();
  }
  const slot = plotW / Math.max(1, opts.bars.length);
  opts.bars.forEach((b, i) => {
    const x0 = left + slot * i + slot * 0.2, w = slot * 0.6;
    ctx.fillStyle = color(i);
    if (b.mean !== null && b.mean !== undefined) {
      ctx.fillRect(x0, y(b.mean), w, y(lo) - y(b.mean));
      const wk = whisker(b);
      if (wk) {
        ctx.strokeStyle = "#333"; ctx.beginPath();
        ctx.moveTo(x0 + w / 2, y(Math.max(lo, wk[0]))); ctx.lineTo(x0 + w / 2, y(Math.min(hi, wk[1]))); ctx.stroke();
      }
    }
    ctx.fillStyle = "#333"; ctx.textAlign = "center";
    ctx.fillText(`${b.label} ${b.mean === null || b.mean === undefined ? "–" : b.mean.toFixed(2)}`, x0 + w / 2, height - 10);
  });
  ctx.save(); ctx.translate(14, top + plotH / 2); ctx.rotate(-Math.PI / 2); ctx.textAlign = "center"; ctx.fillText(opts.yLabel || "", 0, 0); ctx.restore();
  const old = window.dualarmCharts[id];
  if (old) old.destroy();
  el.replaceChildren(canvas);
  const chart = { data: [opts.bars.map((b) => b.label), opts.bars.map((b) => b.mean), opts.bars.map((b) => whisker(b))],
                  dualarm: { id, bars: opts.bars.length }, destroy: () => canvas.remove() };
  window.dualarmCharts[id] = chart;
  return chart;
}

// The charts inside el as one PNG (stacked, each with its legend and the title on top); returns a data URL.
export function chartsPng(el, title) {
  const charts = Object.values(window.dualarmCharts).filter((c) => c.root && el.contains(c.root));
  const canvases = [...el.querySelectorAll("canvas")];
  const legendH = 18, titleH = 26;
  const w = Math.max(320, ...canvases.map((c) => c.width));
  const h = titleH + canvases.reduce((a, c) => a + c.height + legendH, 0);
  const out = document.createElement("canvas");
  out.width = w; out.height = h;
  const ctx = out.getContext("2d");
  ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, w, h);
  ctx.fillStyle = "#111"; ctx.font = "bold 15px sans-serif"; ctx.fillText(title, 8, 18);
  let y = titleH;
  for (const c of canvases) {
    ctx.drawImage(c, 0, y);
    y += c.height;
    const chart = charts.find((ch) => ch.root && ch.root.contains(c));
    if (chart) {
      let x = 8;
      ctx.font = "12px sans-serif";
      for (const s of chart.series.slice(1)) {
        if (!s.label || /[+-]std$/.test(s.label)) continue;
        ctx.fillStyle = typeof s.stroke === "function" ? s.stroke(chart, 1) : s.stroke || "#333";
        ctx.fillRect(x, y + 5, 10, 10);
        ctx.fillStyle = "#333"; ctx.fillText(s.label, x + 14, y + 14);
        x += 24 + ctx.measureText(s.label).width;
      }
    }
    y += legendH;
  }
  return out.toDataURL("image/png");
}

export function download(url, filename) {
  const a = document.createElement("a");
  a.href = url; a.download = filename;
  document.body.appendChild(a); a.click(); a.remove();
}
