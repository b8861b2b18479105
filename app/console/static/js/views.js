// Drawings in SVG: the wall contour of a mold section (the formulas of docs/request.md), the top view of
// a layer with the completed part and the live dot, and the side view with the layer depths.
import { s } from "./core.js";

// wall contour at `depth` mm below the rim: [[x, y], …] in the machine frame
export function wall(mold, depth, n = 240) {
  const [cx, cy] = mold.center_mm;
  const k = Math.min(Math.max(depth / mold.height_mm, 0), 1) * (mold.taper_mm || 0);
  const pts = [];
  for (let i = 0; i <= n; i++) {
    const th = (2 * Math.PI * i) / n;
    let r;
    if (mold.shape === "plum_blossom") {
      r = mold.r0_mm - k + mold.amplitude_mm * Math.cos(mold.petals * (th - ((mold.phase_deg || 0) * Math.PI) / 180));
      pts.push([cx + r * Math.cos(th), cy + r * Math.sin(th)]);
    } else if (mold.shape === "round") {
      r = mold.r0_mm - k;
      pts.push([cx + r * Math.cos(th), cy + r * Math.sin(th)]);
    } else {
      const a = mold.width_mm / 2 - k, b = mold.depth_mm / 2 - k, rc = mold.corner_radius_mm;
      // a point of the rounded rectangle along the ray at angle th (clamped superellipse-free)
      const c = Math.cos(th), sn = Math.sin(th);
      let tt = Math.min(Math.abs(c) > 1e-9 ? a / Math.abs(c) : Infinity, Math.abs(sn) > 1e-9 ? b / Math.abs(sn) : Infinity);
      let x = tt * c, y = tt * sn;
      const ix = a - rc, iy = b - rc;
      if (Math.abs(x) > ix && Math.abs(y) > iy) { // in a corner: intersect the corner circle
        const ox = Math.sign(x) * ix, oy = Math.sign(y) * iy;
        const B = ox * c + oy * sn, C = ox * ox + oy * oy - rc * rc;
        tt = B + Math.sqrt(Math.max(B * B - C, 0)); x = tt * c; y = tt * sn;
      }
      const turn = ((mold.rotation_deg || 0) * Math.PI) / 180;   // ccw about the mold axis
      pts.push([cx + x * Math.cos(turn) - y * Math.sin(turn), cy + x * Math.sin(turn) + y * Math.cos(turn)]);
    }
  }
  return pts;
}

export function bounds(pointSets) {
  let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
  for (const pts of pointSets) for (const [x, y] of pts) {
    x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y);
  }
  return { x0, y0, x1, y1 };
}

const path = (pts, tr) => pts.length ? "M" + pts.map((p) => tr(p).map((v) => v.toFixed(1)).join(",")).join("L") : "";

// a round length for a scale bar about a fifth of `span` mm: 1, 2 or 5 × 10^k
function niceLength(span) {
  const raw = span / 5, p = 10 ** Math.floor(Math.log10(raw));
  return [5, 2, 1].map((m) => m * p).find((v) => v <= raw) || p;
}

// a square view of `size` px over the point sets, X to the right and Y up, one scale for both,
// `margin` × the larger extent: {tr([x, y]) → [px, py], sc px/mm, span mm}
function frame(pointSets, size, margin) {
  const b = bounds(pointSets);
  const span = Math.max(b.x1 - b.x0, b.y1 - b.y0) * margin || 1;
  const mx = (b.x0 + b.x1) / 2, my = (b.y0 + b.y1) / 2, sc = size / span;
  return { span, sc, tr: ([x, y]) => [size / 2 + (x - mx) * sc, size / 2 - (y - my) * sc] };
}

const centreMark = ([cx, cy]) => s("path", { class: "centre", d: `M${cx - 8},${cy}H${cx + 8}M${cx},${cy - 8}V${cy + 8}` });

// a scale bar of a round length, `inset` px from the view's bottom-left corner
function scaleBar(svg, f, size, inset) {
  const bar = niceLength(f.span), x0 = inset, y0 = size - inset, bw = bar * f.sc;
  svg.append(s("path", { class: "scalebar", d: `M${x0},${y0 - 5}V${y0}H${x0 + bw}V${y0 - 5}` }));
  const lbl = s("text", { x: x0 + bw / 2, y: y0 - 8, "text-anchor": "middle", class: "lbl scale" });
  lbl.textContent = `${bar} mm`;
  svg.append(lbl);
}

// the top view, X to the right and Y up, one scale for both: the wall, the planned path with
// an arrow for the direction of travel, the done part, the dot (kept inside the view: a
// position outside it is drawn at the edge, hollow), the centre and a scale bar.
// Returns {svg, update(done points, dot)} for the live job screen.
export function topView(mold, depth, planned, size = 500) {
  const W = wall(mold, depth);
  const f = frame([W, planned], size, 1.15), tr = f.tr;
  const svg = s("svg", { viewBox: `0 0 ${size} ${size}`, class: "topview", role: "img" });
  svg.append(s("path", { d: path(W, tr), class: "wall" }), s("path", { d: path(planned, tr), class: "planned" }));
  if (planned.length > 8) { // the direction of travel: an arrow along the path near its start
    const [x0, y0] = tr(planned[2]), [x1, y1] = tr(planned[8]);
    const a = Math.atan2(y1 - y0, x1 - x0), L = 16;
    const tip = [x1, y1], l = [x1 - L * Math.cos(a - 0.45), y1 - L * Math.sin(a - 0.45)],
      r = [x1 - L * Math.cos(a + 0.45), y1 - L * Math.sin(a + 0.45)];
    svg.append(s("path", { class: "arrow", d: `M${l.join(",")}L${tip.join(",")}L${r.join(",")}` }));
  }
  svg.append(centreMark(tr(mold.center_mm)));
  scaleBar(svg, f, size, 16);
  const done = s("path", { d: "", class: "done" });
  const dot = s("circle", { r: 9, cx: -20, cy: -20, class: "dot" });
  svg.append(done, dot);
  const m = 10;
  return {
    svg,
    update(donePts, at) {
      done.setAttribute("d", path(donePts, tr));
      if (at) {
        const [x, y] = tr(at);
        const X = Math.min(Math.max(x, m), size - m), Y = Math.min(Math.max(y, m), size - m);
        dot.setAttribute("cx", X.toFixed(1)); dot.setAttribute("cy", Y.toFixed(1));
        dot.classList.toggle("outside", X !== x || Y !== y);
      }
    },
  };
}

// side view to scale (one mm/px for width and depth): the mold's half-profile, every layer
// depth (counted from 1), finished layers solid, the brush's Z
export function sideView(mold, layers, finished = -1, zNow = null, w = 300, hgt = 220) {
  const svg = s("svg", { viewBox: `0 0 ${w} ${hgt}`, class: "sideview", role: "img" });
  const half = mold.shape === "rounded_rectangle" ? mold.width_mm / 2 : mold.r0_mm + (mold.amplitude_mm || 0);
  const scale = Math.min((hgt - 40) / mold.height_mm, (w - 110) / (2 * half));
  const H = mold.height_mm * scale, top = 20;
  const cx = 10 + (w - 110) / 2, tp = (mold.taper_mm || 0) * scale;
  const rw = half * scale;
  svg.append(s("path", { class: "wall", d: `M${cx - rw},${top}L${cx - rw + tp},${top + H}L${cx + rw - tp},${top + H}L${cx + rw},${top}` }));
  let lastLabel = -Infinity; // labels at least 13 px apart; the last layer always labelled
  const lastY = layers.length ? top + layers[layers.length - 1].depth_mm * scale : 0;
  for (const l of layers) {
    const y = top + l.depth_mm * scale;
    svg.append(s("line", { x1: cx - rw + 4, x2: cx + rw - 4, y1: y, y2: y,
      class: l.index <= finished ? "layer finished" : "layer" }));
    const isLast = l.index === layers.length - 1;
    if (!isLast && (y - lastLabel < 13 || lastY - y < 13)) continue;
    lastLabel = y;
    const label = s("text", { x: w - 4, y: y + 4, "text-anchor": "end", class: "lbl" });
    label.textContent = `${l.index + 1}: ${Math.round(l.depth_mm)} mm`;
    svg.append(label);
  }
  if (zNow !== null) {
    const depth = zNow - mold.rim_z_mm;
    const y = top + Math.min(Math.max(depth, -15 / scale), mold.height_mm) * scale;
    svg.append(s("circle", { cx, cy: y, r: 6, class: "dot" }));
  }
  return svg;
}

// The Plan form's live sketch of the section at the rim, to scale, drawn on every change
// without a round trip: the wall, the brush at its diameter against the wall (pressed in by
// `press_mm`) at the contour's start, the mold's centre, its rotation (plum blossom: the first
// petal's direction) and a scale bar. Returns null while a needed value is not a number.
export function sectionSketch(mold, cleaning, size = 260) {
  const need = { plum_blossom: ["r0_mm", "amplitude_mm", "petals"], round: ["r0_mm"],
    rounded_rectangle: ["width_mm", "depth_mm", "corner_radius_mm"] }[mold.shape] || [];
  const finite = (v) => typeof v === "number" && Number.isFinite(v);
  const c = mold.center_mm || [];
  if (![...need.map((k) => mold[k]), c[0], c[1], cleaning.brush_diameter_mm].every(finite)) return null;
  const m = { ...mold, taper_mm: 0, phase_deg: finite(mold.phase_deg) ? mold.phase_deg : 0 };
  const W = wall(m, 0, 360);
  const d = cleaning.brush_diameter_mm, press = finite(cleaning.press_mm) ? cleaning.press_mm : 0;
  // the brush against the wall at the contour's start: inward along the wall's normal there
  const [p, q] = [W[0], W[1]];
  const tx = q[0] - p[0], ty = q[1] - p[1], tl = Math.hypot(tx, ty) || 1;
  let nx = -ty / tl, ny = tx / tl;                          // left of the travel direction
  if ((c[0] - p[0]) * nx + (c[1] - p[1]) * ny < 0) { nx = -nx; ny = -ny; } // towards the centre
  const bc = [p[0] + nx * (d / 2 - press), p[1] + ny * (d / 2 - press)];
  const f = frame([W, [[bc[0] - d / 2, bc[1] - d / 2], [bc[0] + d / 2, bc[1] + d / 2]]], size, 1.12);
  const { tr, sc } = f;
  const svg = s("svg", { viewBox: `0 0 ${size} ${size}`, class: "sketch", role: "img" });
  svg.append(s("path", { d: path(W, tr), class: "wall" }));
  const [bx, by] = tr(bc);
  svg.append(s("circle", { cx: bx.toFixed(1), cy: by.toFixed(1), r: (d / 2 * sc).toFixed(1), class: "brush" }));
  const [cx, cy] = tr(c);
  svg.append(centreMark([cx, cy]));
  if (mold.shape === "plum_blossom") { // the first petal's direction: the rotation
    const a = (m.phase_deg * Math.PI) / 180, r = (m.r0_mm + m.amplitude_mm) * sc * 0.9;
    svg.append(s("path", { class: "rotation", d: `M${cx},${cy}L${cx + r * Math.cos(a)},${cy - r * Math.sin(a)}` }));
  }
  scaleBar(svg, f, size, 10);
  return svg;
}
