// Label placement for the plan view: each label takes the first of its candidate positions
// that overlaps no label placed before it and no obstacle (object shapes), inside its area
// (its room) if possible; when none is free, the one overlapping least.

/** Boxes are [x0, y0, x1, y1] in canvas pixels. */
export function overlapArea(a, b) {
  const w = Math.min(a[2], b[2]) - Math.max(a[0], b[0]);
  const h = Math.min(a[3], b[3]) - Math.max(a[1], b[1]);
  return w > 0 && h > 0 ? w * h : 0;
}

function outside(box, area) {
  if (!area) return 0;
  const w = box[2] - box[0];
  const h = box[3] - box[1];
  const inside = overlapArea(box, area);
  return w * h - inside;
}

/**
 * items: [{text, w, h, candidates: [[cx, cy]], area: box | null, own: box | null}] in the
 * order of priority; obstacles: boxes. Returns [{...item, box, x, y}] (x, y: the centre).
 */
export function placeLabels(items, obstacles, canvasBox) {
  const placed = [];
  for (const it of items) {
    let best = null;
    for (const [cx, cy] of it.candidates) {
      const box = [cx - it.w / 2, cy - it.h / 2, cx + it.w / 2, cy + it.h / 2];
      let cost = 0;
      for (const p of placed) cost += 10 * overlapArea(box, p.box);
      for (const o of obstacles) if (o !== it.own) cost += 4 * overlapArea(box, o);
      cost += outside(box, it.area) + 10 * outside(box, canvasBox);
      if (best === null || cost < best.cost) best = { cost, box, x: cx, y: cy };
      if (cost === 0) break;
    }
    if (best) placed.push({ ...it, box: best.box, x: best.x, y: best.y });
  }
  return placed;
}
