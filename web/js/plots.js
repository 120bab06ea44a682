// Small canvas charts for the experimenter's page (no plotting library: works offline).

export const PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
  "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"];

/**
 * lineChart(canvas, {series: [{name, color, points: [[t, v]], band?: [[t, lo, hi]]}],
 *   marks: [{t, color, label}], xLabel, yLabel, yMin?, yMax?})
 * Time on x (seconds from the first point), values on y; bands drawn translucent under lines.
 */
export function lineChart(canvas, { series, marks = [], xLabel = "", yLabel = "", yMin, yMax, title = "" }) {
  const dpr = window.devicePixelRatio || 1;
  const cssW = Math.max(300, canvas.parentElement?.clientWidth || 480);
  const cssH = Math.round(cssW * 0.55);
  canvas.width = Math.round(cssW * dpr);
  canvas.height = Math.round(cssH * dpr);
  canvas.style.aspectRatio = `${cssW} / ${cssH}`;
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.fillStyle = "#fff";
  ctx.fillRect(0, 0, cssW, cssH);
  const pad = { l: 48, r: 10, t: title || yLabel ? 24 : 10, b: 36 };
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
  const X = (t) => pad.l + ((t - t0) / (t1 - t0)) * (cssW - pad.l - pad.r);
  const Y = (v) => cssH - pad.b - ((v - v0) / (v1 - v0)) * (cssH - pad.t - pad.b);
  ctx.strokeStyle = "#999";
  ctx.lineWidth = 1;
  ctx.strokeRect(pad.l, pad.t, cssW - pad.l - pad.r, cssH - pad.t - pad.b);
  ctx.fillStyle = "#333";
  ctx.font = "11px system-ui, sans-serif";
  for (let i = 0; i <= 4; i += 1) {
    const v = v0 + ((v1 - v0) * i) / 4;
    ctx.fillText(v.toFixed(2), 4, Y(v) + 4);
    const t = t0 + ((t1 - t0) * i) / 4;
    // The end ticks aligned inward: the last one was cut at the canvas's right edge.
    ctx.textAlign = i === 0 ? "left" : i === 4 ? "right" : "center";
    ctx.fillText(`${(t - t0).toFixed(t1 - t0 < 10 ? 1 : 0)}`, X(t), cssH - pad.b + 14);
    ctx.textAlign = "left";
  }
  ctx.fillText(xLabel, cssW / 2 - 20, cssH - 6);
  if (title || yLabel) {
    ctx.font = "bold 12px system-ui, sans-serif";
    ctx.fillText(yLabel ? `${title} (${yLabel})` : title, pad.l, 15);
    ctx.font = "11px system-ui, sans-serif";
  }
  for (const m of marks) {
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
    ctx.fillStyle = s.color;
    ctx.fillRect(lx, ly - 7, 10, 3);
    ctx.fillStyle = "#333";
    ctx.fillText(s.name, lx + 13, ly - 2);
    lx += w;
  }
}
