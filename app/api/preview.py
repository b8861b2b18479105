"""``preview.svg``: plain SVG text (no plotting dependency), in English or Chinese.

Left: top view (machine X right, Y up) of the brush-centre path of every layer over the wall
contour at that layer's depth, with the waypoints; a layer whose path lies on one already drawn
(a straight mold: every layer) is named, not drawn again. Right: per axis, |velocity| and
|acceleration| against time with the axis limits as dashed lines (each plotted point is the
maximum over its bin, so a peak is never hidden by the decimation).
"""
from __future__ import annotations

import html
from collections.abc import Sequence
from typing import Literal

import numpy as np

from ..planning.machine import AXES, UNITS

#: the console's ISA-101 palette: normal data in greys (the layers from dark to light, in the
#: order they run), the axis limits in a darker dashed grey; no alarm colour on normal data
PALETTE = ("#1e1e1e", "#4a4a4a", "#6a6a6a", "#858585", "#9d9d9d", "#b0b0b0")
LIMIT = "#3d3d3d"
WALL = "#7a7a7a"
INK = "#1e1e1e"
#: text in SVG units: the console shows the 1180-wide drawing about 760 px wide, so 17 units
#: read as 11 px on the panel
TEXT, SMALL = 18, 16
W, H = 1180, 640
#: the drawing's words, per language (``?lang=``); layers counted from 1 as on every screen
WORDS = {
    "en": {"title": "plan {id}: {n} layers, {s} s",
           "top": "top view: brush path per layer over the wall (mm)",
           "layer": "layer {n}: z {z} mm, {s} s", "same": "layer {n}: z {z} mm, {s} s, path of layer {m}",
           "shown": "{k} of {n} layers shown (evenly spread)", "limit": "limit {v}",
           "no_path": "no path", "short": "trajectory too short to plot",
           "every": "v and a over every {k}th cycle (plan of {n} cycles); the stream is verified "
                    "per cycle"},
    "zh-CN": {"title": "规划 {id}：{n} 层，{s} 秒",
              "top": "俯视图：每层刷子路径与模壁（mm）",
              "layer": "第 {n} 层：z {z} mm，{s} 秒", "same": "第 {n} 层：z {z} mm，{s} 秒，路径同第 {m} 层",
              "shown": "显示 {n} 层中的 {k} 层（均匀抽取）", "limit": "限值 {v}",
              "no_path": "无路径", "short": "轨迹太短，无法绘图",
              "every": "每 {k} 个周期取一点绘制 v 和 a（共 {n} 个周期）；下发的数据逐周期校验"},
}
Lang = Literal["en", "zh-CN"]
#: a layer's path closer than this to one drawn before (in drawing units) is not drawn again
SAME_PATH_UNITS = 1.5
TOP = (20, 60, 550, 550)          # x, y, width, height of the top view
PLOTS = (620, 60, 260, 104, 26)   # x, y, width, height, gap of the small plots


def _poly(points: np.ndarray, color: str, width: float = 1.2, dash: str | None = None,
          closed: bool = False) -> str:
    if len(points) == 0:
        return ""
    coords = " ".join(f"{x:.1f},{y:.1f}" for x, y in points)
    tag = "polygon" if closed else "polyline"
    d = f' stroke-dasharray="{dash}"' if dash else ""
    return (f'<{tag} points="{coords}" fill="none" stroke="{color}" '
            f'stroke-width="{width}"{d}/>')


def _text(x: float, y: float, s: str, size: int = 12, anchor: str = "start",
          color: str = "#222") -> str:
    return (f'<text x="{x:.1f}" y="{y:.1f}" font-size="{size}" text-anchor="{anchor}" '
            f'fill="{color}">{html.escape(s)}</text>')


def same_as(path: np.ndarray, drawn: Sequence[np.ndarray], tol: float) -> int | None:
    """Index of the first of ``drawn`` that ``path`` lies on (every one of 64 of its points
    within ``tol`` of it, and the other way round), or None; arrays shape (n, 2)."""
    def within(a: np.ndarray, b: np.ndarray) -> bool:
        pick = a[np.linspace(0, len(a) - 1, min(64, len(a))).astype(int)]
        d2 = ((pick[:, None, :] - b[None, :, :]) ** 2).sum(axis=2).min(axis=1)
        return bool(np.all(d2 <= tol * tol))
    for j, other in enumerate(drawn):
        if len(path) and len(other) and within(path, other) and within(other, path):
            return j
    return None


def _envelope(t: np.ndarray, y: np.ndarray, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Max of |y| per bin: at most ``bins`` points, every peak kept."""
    if len(y) <= bins:
        return t, np.abs(y)
    edges = np.linspace(0, len(y), bins + 1).astype(int)
    hi = np.maximum.reduceat(y, edges[:-1])  # max |y| = max(max y, −min y): no |y| copy
    lo = np.minimum.reduceat(y, edges[:-1])
    return t[edges[:-1]], np.maximum(hi, -lo)


def top_view(xy_paths: Sequence[np.ndarray], walls: Sequence[np.ndarray],
             waypoints: Sequence[np.ndarray], layers: Sequence[tuple[int, float, float]],
             note: str = "", words: dict[str, str] = WORDS["en"]) -> str:
    """SVG group of the top view; every array shape (n, 2) in machine mm; ``layers`` one
    (number from 1, z [mm], duration [s]) per path."""
    x0, y0, w, h = TOP
    allp = [a for a in (*xy_paths, *walls, *waypoints) if len(a)]
    if not allp:
        return _text(x0, y0 + 20, words["no_path"])
    pts = np.vstack(allp)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = max(float(np.max(hi - lo)), 1e-6) * 1.08
    mid = (lo + hi) / 2
    scale = min(w, h) / span

    def tr(p: np.ndarray) -> np.ndarray:
        q = (np.asarray(p, float) - mid) * scale
        return np.column_stack([x0 + w / 2 + q[:, 0], y0 + h / 2 - q[:, 1]])

    out = [f'<rect x="{x0}" y="{y0}" width="{w}" height="{h}" fill="#fafafa" stroke="#ccc"/>',
           _text(x0, y0 - 8, words["top"], TEXT)]
    drawn_walls: list[np.ndarray] = []
    for wall in walls:
        t = tr(wall)
        if same_as(t, drawn_walls, SAME_PATH_UNITS) is None:
            drawn_walls.append(t)
            out.append(_poly(t, WALL, 1.2, closed=True))
    drawn: list[np.ndarray] = []
    first_of: list[int] = []  # the layer number each drawn path belongs to
    labels = [note] if note else []
    for i, path in enumerate(xy_paths):
        n, z, dur = layers[i]
        t = tr(path)
        j = same_as(t, drawn, SAME_PATH_UNITS)
        if j is not None:
            labels.append(words["same"].format(n=n, z=f"{z:.0f}", s=f"{dur:.1f}", m=first_of[j]))
            continue
        labels.append(words["layer"].format(n=n, z=f"{z:.0f}", s=f"{dur:.1f}"))
        color = PALETTE[len(drawn) % len(PALETTE)]
        drawn.append(t)
        first_of.append(n)
        out.append(_poly(t, color, 1.4))
        if i < len(waypoints) and len(waypoints[i]):
            for x, y in tr(waypoints[i]):
                out.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="1.6" fill="{color}"/>')
    shown = labels[:12]
    if shown:  # on a pale ground, so the path under the list does not cross the words
        longest = max(sum(1.0 if ord(c) > 0x2E7F else 0.56 for c in x) for x in shown) * SMALL
        out.append(f'<rect x="{x0 + 2}" y="{y0 + 4}" width="{min(w - 4, longest + 14):.0f}" '
                   f'height="{21 * len(shown) + 6}" fill="#fafafa" fill-opacity="0.9"/>')
    for i, label in enumerate(shown):
        out.append(_text(x0 + 8, y0 + 22 + 21 * i, label, SMALL, color=INK))
    out.append(_text(x0 + w, y0 + h + 20,
                     f"x {lo[0]:.0f}…{hi[0]:.0f} mm, y {lo[1]:.0f}…{hi[1]:.0f} mm", SMALL, "end"))
    return "\n".join(out)


def _plot(x: float, y: float, w: float, h: float, t: np.ndarray, v: np.ndarray, limit: float,
          title: str, words: dict[str, str]) -> str:
    top = max(float(np.max(v)) if len(v) else 0.0, limit if np.isfinite(limit) else 0.0) * 1.1
    top = top or 1.0
    t_end = float(t[-1]) if len(t) and t[-1] > 0 else 1.0
    pts = np.column_stack([x + t / t_end * w, y + h - v / top * h]) if len(t) else np.zeros((0, 2))
    out = [f'<rect x="{x}" y="{y}" width="{w}" height="{h}" fill="#fff" stroke="#ccc"/>',
           _text(x, y - 5, title, SMALL), _poly(pts, INK, 1.3)]
    if np.isfinite(limit):
        ly = y + h - limit / top * h
        out.append(_poly(np.array([[x, ly], [x + w, ly]]), LIMIT, 1.2, dash="6,4"))
        out.append(_text(x + w - 3, ly - 3, words["limit"].format(v=f"{limit:g}"), SMALL, "end",
                         LIMIT))
    out.append(_text(x + w, y + h + 16, f"{t_end:.1f} s", SMALL, "end"))
    return "\n".join(out)


#: above this many cycles the plots read every k-th cycle (k = ⌈K / this⌉), so any plan renders
#: in well under a second; the title then says so
FULL_RESOLUTION_CYCLES = 1_000_000


def kinematic_plots(q: np.ndarray, cycle_s: float, v_max: np.ndarray, a_max: np.ndarray,
                    bins: int = 400, words: dict[str, str] = WORDS["en"]) -> str:
    """Per-axis |v| and |a| from the sampled joint positions q, shape (K, 4). Up to
    ``FULL_RESOLUTION_CYCLES`` every cycle counts (each point is its bin's maximum); beyond,
    v and a are differences over k cycles (smoothed: a peak shorter than k cycles shows lower;
    the verification of the full stream is unaffected)."""
    x0, y0, w, h, gap = PLOTS
    if len(q) < 3:
        return _text(x0, y0 + 20, words["short"])
    n_cycles = len(q)
    k = -(-n_cycles // FULL_RESOLUTION_CYCLES)
    if k > 1:
        q = q[::k]
        cycle_s = cycle_s * k
    t = np.arange(len(q)) * cycle_s
    out = []
    for i, (ax, unit) in enumerate(zip(AXES, UNITS)):
        yy = y0 + i * (h + gap + 12)
        col = np.ascontiguousarray(q[:, i])  # one axis at a time: a few 8-byte arrays per cycle
        dv = np.diff(col)
        tv, ev = _envelope(t[1:], dv, bins)
        ta, ea = _envelope(t[2:], np.diff(dv), bins)
        ev, ea = ev / cycle_s, ea / cycle_s ** 2
        del col, dv
        out.append(_plot(x0, yy, w, h, tv, ev, float(v_max[i]), f"|v| {ax} [{unit}/s]", words))
        out.append(_plot(x0 + w + 30, yy, w, h, ta, ea, float(a_max[i]), f"|a| {ax} [{unit}/s²]",
                         words))
    if k > 1:
        out.append(_text(x0, H - 8, words["every"].format(k=k, n=n_cycles), SMALL))
    return "\n".join(out)


#: the console's Chinese font first when the drawing is shown inside the console (its
#: unicode-range keeps it to the Chinese characters); elsewhere the viewer's own fonts
FONTS = "MoldcleanSC, sans-serif"


def render(title: str, top: str, plots: str) -> str:
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" '
            f'viewBox="0 0 {W} {H}" font-family="{FONTS}">\n<title>{html.escape(title)}</title>\n'
            f'<rect width="{W}" height="{H}" fill="#fff"/>\n{_text(20, 26, title, TEXT)}\n'
            f'{top}\n{plots}\n</svg>\n')
