// 2-D plan view on a <canvas>: heatmap under the rooms, doors, objects (name, front side),
// security cameras, belief mean with its 2-sigma ellipse, cop pose with viewcone, planned path.
import { placeLabels } from "./labels.js";

const MARGIN_PX = 12;

/** The 2-sigma ellipse of a 2x2 covariance: semi-axes and angle (eigen-decomposition). */
export function sigmaEllipse(cov, nSigma = 2) {
  const [[a, b], [, d]] = cov;
  const tr = a + d;
  const det = a * d - b * b;
  const disc = Math.sqrt(Math.max(0, (tr * tr) / 4 - det));
  const l1 = Math.max(0, tr / 2 + disc);
  const l2 = Math.max(0, tr / 2 - disc);
  const angle = Math.abs(b) < 1e-12 ? (a >= d ? 0 : Math.PI / 2) : Math.atan2(l1 - a, b);
  return { rx: nSigma * Math.sqrt(l1), ry: nSigma * Math.sqrt(l2), angle };
}

const MAX_DETECTION_MARKS = 3;

export class MapView {
  /** Options: viewconeRangeM / viewconeHalfFovRad (the simulated cop's detector). */
  constructor(canvas, { viewconeRangeM = 1.5, viewconeHalfFovRad = Math.PI / 6 } = {}) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.map = null;
    this.heatmap = null; // {img, bounds}
    this.heatmapKey = null;
    this.mean = null;
    this.cov = null;
    this.cop = null;
    this.path = [];
    this.detections = [];
    this.trails = []; // [{points:[[x,y]], color, label}] (experimenter's path plot)
    this.marks = []; // [{x, y, color, label}]
    this.viewconeRangeM = viewconeRangeM;
    this.viewconeHalfFovRad = viewconeHalfFovRad;
    this.pending = false;
    this.drawCount = 0;
    if (typeof ResizeObserver !== "undefined") {
      this.resizer = new ResizeObserver(() => this.request());
      this.resizer.observe(canvas.parentElement || canvas);
    }
  }

  setMap(map) {
    this.map = map;
    this.request();
  }

  /** A belief message or GET /belief body: heatmap PNG, mean, cov, cop, path. */
  setBelief(b) {
    if (b.mean) this.mean = b.mean;
    if (b.cov) this.cov = b.cov;
    if (b.cop) this.cop = b.cop;
    if (Array.isArray(b.path)) this.path = b.path;
    const hm = b.heatmap;
    if (hm && hm.png_base64 && hm.png_base64 !== this.heatmapKey) {
      const key = hm.png_base64;
      this.heatmapKey = key;
      const img = new Image();
      img.src = `data:image/png;base64,${key}`;
      img
        .decode()
        .then(() => {
          if (this.heatmapKey !== key) return; // a newer one arrived meanwhile
          this.heatmap = { img, bounds: hm.bounds };
          this.request();
        })
        .catch(() => {});
    }
    this.request();
  }

  setCop(pose) {
    if (pose) {
      this.cop = pose;
      this.request();
    }
  }

  setDetections(list) {
    this.detections = list || [];
    this.request();
  }

  setTrails(trails, marks = []) {
    this.trails = trails;
    this.marks = marks;
    this.request();
  }

  /** Draw on the next animation frame (many updates per frame cost one draw). */
  request() {
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => {
      this.pending = false;
      this.draw();
    });
  }

  layout() {
    const [x0, y0, x1, y1] = this.map.bounds;
    const cssW = Math.max(200, this.canvas.parentElement?.clientWidth || this.canvas.clientWidth || 600);
    const scale = (cssW - 2 * MARGIN_PX) / (x1 - x0);
    const cssH = Math.round((y1 - y0) * scale + 2 * MARGIN_PX);
    const dpr = window.devicePixelRatio || 1;
    const w = Math.round(cssW * dpr);
    const h = Math.round(cssH * dpr);
    if (this.canvas.width !== w || this.canvas.height !== h) {
      this.canvas.width = w;
      this.canvas.height = h;
    }
    this.canvas.style.aspectRatio = `${cssW} / ${cssH}`;
    return { x0, y1, s: scale * dpr, m: MARGIN_PX * dpr, dpr };
  }

  draw() {
    if (!this.map) return;
    const ctx = this.ctx;
    const L = this.layout();
    const X = (x) => L.m + (x - L.x0) * L.s;
    const Y = (y) => L.m + (L.y1 - y) * L.s;
    this.X = X;
    this.Y = Y;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, this.canvas.width, this.canvas.height);
    ctx.fillStyle = "#ffffff";
    ctx.fillRect(0, 0, this.canvas.width, this.canvas.height);
    const px = L.dpr;

    if (this.heatmap) {
      const [hx0, hy0, hx1, hy1] = this.heatmap.bounds;
      ctx.imageSmoothingEnabled = true;
      ctx.drawImage(this.heatmap.img, X(hx0), Y(hy1), (hx1 - hx0) * L.s, (hy1 - hy0) * L.s);
    }
    this.pendingLabels = [];
    this.objectBoxes = [];
    this.drawRooms(ctx, X, Y, px);
    this.drawCameras(ctx, X, Y, px, L.s);
    this.drawObjects(ctx, X, Y, px, L.s);
    this.drawBelief(ctx, X, Y, px, L.s);
    this.drawTrails(ctx, X, Y, px);
    this.drawCop(ctx, X, Y, px, L.s);
    this.drawDetections(ctx, X, Y, px);
    this.drawLabels(ctx, px);
    this.drawCount += 1;
  }

  drawRooms(ctx, X, Y, px) {
    ctx.lineWidth = 2 * px;
    ctx.strokeStyle = "#1d2330";
    for (const room of this.map.rooms) {
      ctx.beginPath();
      room.polygon.forEach(([x, y], i) => (i ? ctx.lineTo(X(x), Y(y)) : ctx.moveTo(X(x), Y(y))));
      ctx.closePath();
      ctx.stroke();
    }
    // Doors: gaps in the walls, drawn as a light band over the wall line.
    ctx.lineWidth = 5 * px;
    ctx.strokeStyle = "#9be7a6";
    for (const d of this.map.doors) {
      ctx.beginPath();
      ctx.moveTo(X(d.a[0]), Y(d.a[1]));
      ctx.lineTo(X(d.b[0]), Y(d.b[1]));
      ctx.stroke();
    }
    // Room names: along the room's top or bottom edge, inside it, wherever they are free.
    this.roomBoxes = new Map();
    for (const room of this.map.rooms) {
      const xs = room.polygon.map((p) => X(p[0]));
      const ys = room.polygon.map((p) => Y(p[1]));
      const area = [Math.min(...xs), Math.min(...ys), Math.max(...xs), Math.max(...ys)];
      this.roomBoxes.set(room.name, area);
      const size = 12 * px;
      const w = this.textWidth(ctx, room.name.toUpperCase(), size) + 6 * px;
      const h = size * 1.3;
      const top = area[1] + h / 2 + 3 * px;
      const bottom = area[3] - h / 2 - 3 * px;
      const left = area[0] + w / 2 + 4 * px;
      const right = area[2] - w / 2 - 4 * px;
      const mid = (area[0] + area[2]) / 2;
      const cands = [];
      for (const y of [top, bottom]) for (const x of [mid, left, right, (mid + left) / 2, (mid + right) / 2]) cands.push([x, y]);
      cands.push([mid, (area[1] + area[3]) / 2]);
      this.pendingLabels.push({ text: room.name.toUpperCase(), kind: "room", size, color: "#1d2330",
        w, h, candidates: cands, area, own: null });
    }
  }

  textWidth(ctx, text, size) {
    ctx.font = `${size}px system-ui, sans-serif`;
    return ctx.measureText(text).width;
  }

  /** Rooms' names first (drawRooms queues them before drawObjects), then objects'; none
   * over another or over an object's shape. */
  drawLabels(ctx, px) {
    const canvasBox = [0, 0, this.canvas.width, this.canvas.height];
    const placed = placeLabels(this.pendingLabels, this.objectBoxes, canvasBox);
    for (const l of placed) {
      ctx.font = `${l.size}px system-ui, sans-serif`;
      this.label(ctx, l.text, l.x, l.y, l.color, px);
    }
    // In CSS pixels, for the browser tests.
    const css = (b) => b.map((v) => v / px);
    this.labelBoxes = placed.map((l) => ({ text: l.text, kind: l.kind, box: css(l.box) }));
    this.objectBoxesCss = this.objectBoxes.map(css);
  }

  drawObjects(ctx, X, Y, px, s) {
    for (const o of this.map.objects) {
      const [cx, cy] = o.centroid;
      const [w, h] = o.size;
      // The shape's axis-aligned box on the canvas: labels keep off it.
      const c = Math.abs(Math.cos(o.orientation_rad));
      const sn = Math.abs(Math.sin(o.orientation_rad));
      const hx = ((w / 2) * c + (h / 2) * sn) * s;
      const hy = ((w / 2) * sn + (h / 2) * c) * s;
      const own = [X(cx) - hx, Y(cy) - hy, X(cx) + hx, Y(cy) + hy];
      this.objectBoxes.push(own);
      ctx.save();
      ctx.translate(X(cx), Y(cy));
      ctx.rotate(-o.orientation_rad); // canvas y points down: world angles turn the other way
      ctx.fillStyle = o.color || "#888";
      ctx.strokeStyle = "#333";
      ctx.lineWidth = px;
      ctx.beginPath();
      if (o.shape === "oval" || o.shape === "circle") {
        ctx.ellipse(0, 0, (w / 2) * s, (h / 2) * s, 0, 0, 2 * Math.PI);
      } else {
        ctx.rect((-w / 2) * s, (-h / 2) * s, w * s, h * s);
      }
      ctx.fill();
      ctx.stroke();
      ctx.restore();
      // Front side: an arrow from the centroid along the object's front direction.
      const [fx, fy] = o.front;
      const reach = (Math.max(w, h) / 2) * s + 8 * px;
      const x0 = X(cx);
      const y0 = Y(cy);
      const x1 = x0 + fx * reach;
      const y1 = y0 - fy * reach;
      ctx.strokeStyle = "#d62828";
      ctx.fillStyle = "#d62828";
      ctx.lineWidth = 1.5 * px;
      ctx.beginPath();
      ctx.moveTo(x0, y0);
      ctx.lineTo(x1, y1);
      ctx.stroke();
      const ang = Math.atan2(y1 - y0, x1 - x0);
      ctx.beginPath();
      ctx.moveTo(x1, y1);
      ctx.lineTo(x1 - 6 * px * Math.cos(ang - 0.5), y1 - 6 * px * Math.sin(ang - 0.5));
      ctx.lineTo(x1 - 6 * px * Math.cos(ang + 0.5), y1 - 6 * px * Math.sin(ang + 0.5));
      ctx.closePath();
      ctx.fill();
      // Beside the shape, inside its room, away from the front arrow where possible.
      const size = 10 * px;
      const lw = this.textWidth(ctx, o.name, size) + 6 * px;
      const lh = size * 1.3;
      const gap = 3 * px;
      const above = [x0, own[1] - lh / 2 - gap];
      const below = [x0, own[3] + lh / 2 + gap];
      const rightOf = [own[2] + lw / 2 + gap, y0];
      const leftOf = [own[0] - lw / 2 - gap, y0];
      const cands = fy > 0.5 ? [below, rightOf, leftOf, above]
        : fy < -0.5 ? [above, rightOf, leftOf, below]
          : fx > 0.5 ? [above, below, leftOf, rightOf] : [above, below, rightOf, leftOf];
      cands.push([x0, own[1] - 1.5 * lh - gap], [x0, own[3] + 1.5 * lh + gap]);
      this.pendingLabels.push({ text: o.name, kind: "object", size, color: "#222", w: lw, h: lh,
        candidates: cands, area: this.roomBoxes.get(o.room) || null, own });
    }
  }

  drawCameras(ctx, X, Y, px, s) {
    const rooms = new Map(this.map.rooms.map((r) => [r.name, r.polygon]));
    for (const c of this.map.cameras) {
      const [x, y] = c.position;
      const r = c.range_m * s;
      const a = -c.heading_rad;
      ctx.save();
      const poly = rooms.get(c.room);
      if (poly) {
        // A camera sees its own room: clip the field of view to it.
        ctx.beginPath();
        poly.forEach(([px_, py_], i) => (i ? ctx.lineTo(X(px_), Y(py_)) : ctx.moveTo(X(px_), Y(py_))));
        ctx.closePath();
        ctx.clip();
      }
      ctx.fillStyle = "rgba(31, 95, 191, 0.12)";
      ctx.beginPath();
      ctx.moveTo(X(x), Y(y));
      ctx.arc(X(x), Y(y), r, a - c.fov_rad / 2, a + c.fov_rad / 2);
      ctx.closePath();
      ctx.fill();
      ctx.restore();
      ctx.fillStyle = "#1f5fbf";
      ctx.beginPath();
      ctx.arc(X(x), Y(y), 4 * px, 0, 2 * Math.PI);
      ctx.fill();
    }
  }

  drawBelief(ctx, X, Y, px, s) {
    if (!this.mean) return;
    const [mx, my] = this.mean;
    if (this.cov) {
      const e = sigmaEllipse(this.cov, 2);
      ctx.strokeStyle = "#ffffff";
      ctx.setLineDash([5 * px, 4 * px]);
      ctx.lineWidth = 1.5 * px;
      ctx.beginPath();
      ctx.ellipse(X(mx), Y(my), Math.max(1, e.rx * s), Math.max(1, e.ry * s), -e.angle, 0, 2 * Math.PI);
      ctx.stroke();
      ctx.setLineDash([]);
    }
    ctx.strokeStyle = "#ffffff";
    ctx.lineWidth = 2 * px;
    ctx.beginPath();
    ctx.moveTo(X(mx) - 6 * px, Y(my));
    ctx.lineTo(X(mx) + 6 * px, Y(my));
    ctx.moveTo(X(mx), Y(my) - 6 * px);
    ctx.lineTo(X(mx), Y(my) + 6 * px);
    ctx.stroke();
  }

  drawTrails(ctx, X, Y, px) {
    for (const t of this.trails) {
      if (!t.points.length) continue;
      ctx.strokeStyle = t.color;
      ctx.lineWidth = 2 * px;
      ctx.beginPath();
      t.points.forEach(([x, y], i) => (i ? ctx.lineTo(X(x), Y(y)) : ctx.moveTo(X(x), Y(y))));
      ctx.stroke();
    }
    for (const mk of this.marks) {
      ctx.fillStyle = mk.color;
      ctx.beginPath();
      ctx.arc(X(mk.x), Y(mk.y), 5 * px, 0, 2 * Math.PI);
      ctx.fill();
      if (mk.label) this.label(ctx, mk.label, X(mk.x), Y(mk.y) - 12 * px, mk.color, px);
    }
  }

  drawCop(ctx, X, Y, px, s) {
    if (!this.cop) return;
    const [x, y, h] = this.cop;
    if (this.path.length) {
      ctx.strokeStyle = "#ff9f1c";
      ctx.lineWidth = 2.5 * px;
      ctx.setLineDash([8 * px, 5 * px]);
      ctx.beginPath();
      ctx.moveTo(X(x), Y(y));
      for (const [px_, py_] of this.path) ctx.lineTo(X(px_), Y(py_));
      ctx.stroke();
      ctx.setLineDash([]);
      const [gx, gy] = this.path[this.path.length - 1];
      ctx.fillStyle = "#ff9f1c";
      ctx.fillRect(X(gx) - 4 * px, Y(gy) - 4 * px, 8 * px, 8 * px);
    }
    const a = -h;
    ctx.fillStyle = "rgba(255, 159, 28, 0.35)";
    ctx.beginPath();
    ctx.moveTo(X(x), Y(y));
    ctx.arc(X(x), Y(y), this.viewconeRangeM * s, a - this.viewconeHalfFovRad, a + this.viewconeHalfFovRad);
    ctx.closePath();
    ctx.fill();
    ctx.fillStyle = "#e85d04";
    ctx.strokeStyle = "#1d2330";
    ctx.lineWidth = 1.5 * px;
    ctx.beginPath();
    ctx.arc(X(x), Y(y), 7 * px, 0, 2 * Math.PI);
    ctx.fill();
    ctx.stroke();
    ctx.beginPath();
    ctx.moveTo(X(x), Y(y));
    ctx.lineTo(X(x) + 12 * px * Math.cos(a), Y(y) + 12 * px * Math.sin(a));
    ctx.stroke();
  }

  drawDetections(ctx, X, Y, px) {
    ctx.strokeStyle = "#d00000";
    ctx.lineWidth = 3 * px;
    // The newest few only: a robot reports ~4 a second, and 20 crosses pile into a blot.
    for (const d of this.detections.slice(-MAX_DETECTION_MARKS)) {
      const cx = X(d.x_m);
      const cy = Y(d.y_m);
      ctx.beginPath();
      ctx.moveTo(cx - 7 * px, cy - 7 * px);
      ctx.lineTo(cx + 7 * px, cy + 7 * px);
      ctx.moveTo(cx + 7 * px, cy - 7 * px);
      ctx.lineTo(cx - 7 * px, cy + 7 * px);
      ctx.stroke();
    }
  }

  label(ctx, text, x, y, color, px) {
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    ctx.lineWidth = 3 * px;
    ctx.strokeStyle = "rgba(255,255,255,0.85)";
    ctx.strokeText(text, x, y);
    ctx.fillStyle = color;
    ctx.fillText(text, x, y);
  }
}
