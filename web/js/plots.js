// Small canvas charts for the experimenter's page (no plotting library: works offline).

export const PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
  "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"];

const STEPS = [1, 2, 5];

/**
 * Round tick values within [lo, hi]: the multiples of the smallest step of 1, 2 or 5 x 10^k
 * that gives at most maxCount of them (maxCount below 3 counts as 3: from 3 on, the first step
 * that fits leaves at least one multiple in the range).
 */
export function niceTicks(lo, hi, maxCount = 5) {
  if (!Number.isFinite(lo) || !Number.isFinite(hi)) return [];
  if (hi < lo) [lo, hi] = [hi, lo];
  if (hi - lo < 1e-12) return [lo];
  const n = Math.max(3, Math.floor(maxCount) || 3);
  for (let exp = Math.floor(Math.log10((hi - lo) / n)); ; exp += 1) {
    for (const m of STEPS) {
      const step = m * 10 ** exp;
      // The tolerance keeps ends that are multiples up to rounding (0.3 / 0.1 = 2.9999...).
      const first = Math.ceil(lo / step - 1e-9);
      const last = Math.floor(hi / step + 1e-9);
      if (last - first + 1 <= n) {
        const digits = Math.max(0, -exp);
        return Array.from({ length: last - first + 1 },
          (_, i) => Number(((first + i) * step).toFixed(digits)));
      }
    }
  }
}

/** Tick labels with as many decimals as the step needs ("0.2", "5", "-4"). */
function tickTexts(ticks) {
  const step = ticks.length > 1 ? ticks[1] - ticks[0] : 1;
  const digits = Math.max(0, -Math.floor(Math.log10(step) + 1e-9));
  return ticks.map((v) => (Math.abs(v) < step / 1e6 ? 0 : v).toFixed(digits));
}

const clamp = (v, lo, hi) => Math.min(Math.max(v, lo), hi);

/**
 * lineChart(canvas, {series: [{name, color, points: [[t, v]], band?: [[t, lo, hi]]}],
 *   marks: [{t, color, label}], xLabel, yLabel, yMin?, yMax?})
 * Time on x (seconds from the first point), values on y; bands drawn translucent under lines;
 * marks (human inputs) as dashed vertical lines. canvas.tickLabels: the drawn tick labels,
 * {axis, value, text, box: [x0, y0, x1, y1]} in CSS pixels of canvas.chartSize (for tests).
 */
export function lineChart(canvas, { series, marks = [], xLabel = "", yLabel = "", yMin, yMax, title = "" }) {
  const dpr = window.devicePixelRatio || 1;
  const cssW = Math.max(300, canvas.parentElement?.clientWidth || 480);
  const cssH = Math.round(cssW * 0.55);
  canvas.width = Math.round(cssW * dpr);
  canvas.height = Math.round(cssH * dpr);
  canvas.style.aspectRatio = `${cssW} / ${cssH}`;
  canvas.chartSize = { width: cssW, height: cssH };
  canvas.tickLabels = [];
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.fillStyle = "#fff";
  ctx.fillRect(0, 0, cssW, cssH);
  ctx.font = "11px system-ui, sans-serif";
  const all = series.flatMap((s) => [...s.points, ...(s.band || []).flatMap(([t, lo, hi]) => [[t, lo], [t, hi]])]);
  if (!all.length) {
    ctx.fillStyle = "#5b6475";
    ctx.fillText("no data", cssW / 2 - 20, cssH / 2);
    return;
  }
  const t0 = Math.min(...all.map((p) => p[0]));
  const t1 = Math.max(t0 + 1e-6, ...all.map((p) => p[0]));
  const v0 = yMin ?? Math.min(...all.map((p) => p[1]));
  let v1 = yMax ?? Math.max(...all.map((p) => p[1]));
  if (v1 - v0 < 1e-9) v1 = v0 + 1;
  const pad = { l: 0, r: 12, t: title || yLabel ? 24 : 10, b: 36 };
  const yTicks = niceTicks(v0, v1, Math.floor((cssH - pad.t - pad.b) / 34));
  const yTexts = tickTexts(yTicks);
  // The left margin as wide as the widest value label (they were "-0.03" and "5.76").
  pad.l = Math.max(36, ...yTexts.map((t) => ctx.measureText(t).width + 12));
  const xTicks = niceTicks(0, t1 - t0, Math.floor((cssW - pad.l - pad.r) / 60));
  const X = (t) => pad.l + ((t - t0) / (t1 - t0)) * (cssW - pad.l - pad.r);
  const Y = (v) => cssH - pad.b - ((v - v0) / (v1 - v0)) * (cssH - pad.t - pad.b);
  ctx.strokeStyle = "#999";
  ctx.lineWidth = 1;
  ctx.strokeRect(pad.l, pad.t, cssW - pad.l - pad.r, cssH - pad.t - pad.b);
  ctx.fillStyle = "#333";
  // Each label's box: right of it at the y ticks, centred under the x ticks; kept inside the
  // canvas (the last time tick was cut at the right edge) and recorded.
  const label = (axis, value, text, x, y) => {
    const m = ctx.measureText(text);
    const h = m.actualBoundingBoxAscent + m.actualBoundingBoxDescent;
    const left = clamp(axis === "y" ? x - m.width : x - m.width / 2, 1, cssW - m.width - 1);
    const top = clamp(axis === "y" ? y - h / 2 : y, 1, cssH - h - 1);
    ctx.fillText(text, left, top + m.actualBoundingBoxAscent);
    canvas.tickLabels.push({ axis, value, text, box: [left, top, left + m.width, top + h] });
  };
  ctx.beginPath();
  yTicks.forEach((v, i) => {
    ctx.moveTo(pad.l - 4, Y(v));
    ctx.lineTo(pad.l, Y(v));
    label("y", v, yTexts[i], pad.l - 6, Y(v));
  });
  tickTexts(xTicks).forEach((text, i) => {
    const x = X(t0 + xTicks[i]);
    ctx.moveTo(x, cssH - pad.b);
    ctx.lineTo(x, cssH - pad.b + 4);
    label("x", xTicks[i], text, x, cssH - pad.b + 6);
  });
  ctx.stroke();
  ctx.fillText(xLabel, cssW / 2 - 20, cssH - 6);
  if (title || yLabel) {
    ctx.font = "bold 12px system-ui, sans-serif";
    ctx.fillText(yLabel ? `${title} (${yLabel})` : title, pad.l, 15);
    ctx.font = "11px system-ui, sans-serif";
  }
  for (const m of marks) {
    if (m.t < t0 || m.t > t1) continue; // before the first or after the last point: off the chart
    ctx.strokeStyle = m.color || "#aaa";
    ctx.setLineDash([3, 3]);
    ctx.beginPath();
    ctx.moveTo(X(m.t), pad.t);
    ctx.lineTo(X(m.t), cssH - pad.b);
    ctx.stroke();
    ctx.setLineDash([]);
  }
  for (const s of series) {
    if (s.band && s.band.length) {
      ctx.fillStyle = `${s.color}33`;
      ctx.beginPath();
      s.band.forEach(([t, , hi], i) => (i ? ctx.lineTo(X(t), Y(hi)) : ctx.moveTo(X(t), Y(hi))));
      [...s.band].reverse().forEach(([t, lo]) => ctx.lineTo(X(t), Y(lo)));
      ctx.closePath();
      ctx.fill();
    }
    ctx.strokeStyle = s.color;
    ctx.lineWidth = 1.8;
    ctx.beginPath();
    s.points.forEach(([t, v], i) => (i ? ctx.lineTo(X(t), Y(v)) : ctx.moveTo(X(t), Y(v))));
    ctx.stroke();
  }
  // legend
  let lx = pad.l + 6;
  let ly = pad.t + 12;
  for (const s of series) {
    const w = ctx.measureText(s.name).width + 22;
    if (lx + w > cssW - pad.r) {
      lx = pad.l + 6;
      ly += 14;
    }
    ctx.fillStyle = "#ffffffd0"; // the names stay legible over the lines behind them
    ctx.fillRect(lx - 2, ly - 12, w - 4, 14);
    ctx.fillStyle = s.color;
    ctx.fillRect(lx, ly - 7, 10, 3);
    ctx.fillStyle = "#333";
    ctx.fillText(s.name, lx + 13, ly - 2);
    lx += w;
  }
}
