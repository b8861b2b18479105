"""``GET /plans/{id}/coverage`` (JSON) and ``/coverage.svg``: the wall unrolled, what the brush
passes touched and how deep they pressed (:mod:`app.planning.coverage`).

The map is computed from the plan's own cycles and its request's mold and brush when asked
(under the readers' semaphore, as the other heavy reads): a 140 000-cycle plan takes about a
tenth of a second. The SVG draws each row as runs of equal pass counts, so its size follows
the rows (≤ 240, rows alike drawn as one), not the cells; gaps are drawn in the console's warning colour, passes in its
greys.
"""
from __future__ import annotations

import html
import json
from typing import Any, Literal

import numpy as np
from fastapi import APIRouter, Depends, Query
from fastapi.responses import Response

from ..auth.tokens import Principal
from ..planning.coverage import Coverage, make_coverage
from ..planning.errors import InvalidRequest
from .deps import Context, get_ctx, viewer
from .errors import error_responses
from .plan_responses import CoverageMap
from .preview import FONTS, INK, SMALL, TEXT
from .responses import SVGResponse

router = APIRouter(tags=["plans"])
Lang = Literal["en", "zh-CN"]
GAP = "#e0a800"                                   # the console's --warn
PASSES = ("#d9d9d9", "#a6a6a6", "#6a6a6a")        # 1, 2, ≥ 3 passes
W, H = 1180, 560
LEFT, TOP, RIGHT, BOTTOM = 90, 70, 280, 60
WORDS = {
    "en": {"title": "coverage of plan {id}: the wall unrolled, {n} layers, brush {b} mm",
           "along": "along the wall at the rim (mm)", "depth": "depth below the rim (mm)",
           "gap": "not touched", "one": "1 pass", "two": "2 passes", "more": "3 or more",
           "gaps": "untouched: {a} mm²", "none": "no gap",
           "contact": "contact depth {lo} … {hi} mm",
           "corners": "of which corners the brush", "corners2": "cannot reach: {a} mm²"},
    "zh-CN": {"title": "规划 {id} 的覆盖：模壁展开，{n} 层，刷子 {b} mm",
              "along": "沿口沿模壁（mm）", "depth": "口沿以下深度（mm）",
              "gap": "未触及", "one": "1 遍", "two": "2 遍", "more": "3 遍及以上",
              "gaps": "未触及：{a} mm²", "none": "无遗漏",
              "contact": "接触深度 {lo} … {hi} mm",
              "corners": "其中刷子够不到的角落：", "corners2": "{a} mm²"},
}


def _coverage(ctx: Context, plan_id: str) -> Coverage:
    from ..schemas import PlanRequest

    row = ctx.library.record(plan_id)
    try:
        job = PlanRequest.model_validate(row.get("request") or {}).to_job()
    except ValueError:
        raise InvalidRequest(f"plan {plan_id} has no request this service can read; the "
                             "coverage needs its mold and brush", field="plan_id") from None
    with ctx.library.heavy:
        plan = ctx.library.load(plan_id)
        layers = [(float(lay["depth_mm"]), plan.q[int(a):int(b)])
                  for lay, (a, b) in zip(plan.summary["layers"], plan.layer_cycles)]
        return make_coverage(job.mold, job.brush_diameter_mm, job.press_mm,
                             ctx.machine.kinematics, layers,
                             allow_uncleaned=job.allow_uncleaned)


def coverage_json(cov: Coverage) -> dict[str, Any]:
    contact = [[None if np.isnan(v) else round(float(v), 3) for v in row]
               for row in cov.contact_mm]
    return {"along_mm": np.round(cov.along_mm, 2).tolist(),
            "depth_mm": np.round(cov.depth_mm, 2).tolist(),
            "passes": cov.passes.tolist(), "contact_mm": contact,
            "gap_mm2": round(cov.gap_mm2, 1),
            "gaps": [{"from_depth_mm": round(a, 2), "to_depth_mm": round(b, 2),
                      "share": round(s, 4)} for a, b, s in cov.gaps()],
            "uncleaned_mm2": round(cov.uncleaned_mm2, 1),
            "corners": [{"layer": i, "from_mm": round(a, 2), "to_mm": round(b, 2),
                         "area_mm2": round(area, 1)} for i, a, b, area in cov.corners],
            "layer_depths_mm": cov.layer_depths_mm.tolist(), "brush_diameter_mm": cov.band_mm}


@router.get("/plans/{plan_id}/coverage", response_model=CoverageMap,
            summary="the wall unrolled: brush passes and contact depth per cell, and the gaps",
            responses=error_responses(401, 403, 404, 422, s404="no such plan"))
def get_coverage(plan_id: str, ctx: Context = Depends(get_ctx),
                 _: Principal = Depends(viewer)) -> Response:
    body = json.dumps(coverage_json(_coverage(ctx, plan_id)), separators=(",", ":"))
    return Response(body, media_type="application/json")


@router.get("/plans/{plan_id}/coverage.svg", response_class=SVGResponse,
            summary="the coverage map drawn",
            responses={**error_responses(401, 403, 404, 422, not_json=True, s404="no such plan"),
                       200: {"content": {"image/svg+xml": {"schema": {"type": "string"}}},
                             "description": "SVG image"}})
def get_coverage_svg(plan_id: str,
                     lang: Lang = Query("en", description="the drawing's words"),
                     ctx: Context = Depends(get_ctx),
                     _: Principal = Depends(viewer)) -> Response:
    return Response(render(plan_id, _coverage(ctx, plan_id), WORDS[lang]),
                    media_type="image/svg+xml")


def render(plan_id: str, cov: Coverage, words: dict[str, str]) -> str:
    """The map as SVG text: columns along the wall, depth downwards, a rect per run of equal
    passes in a row, the layers' centre lines, a legend with the untouched area."""
    pw, ph = W - LEFT - RIGHT, H - TOP - BOTTOM
    length, height = float(cov.along_mm[-1]), float(cov.depth_mm[-1])
    x = lambda v: LEFT + pw * v / length            # noqa: E731 - two short scales
    y = lambda v: TOP + ph * v / height             # noqa: E731
    e = html.escape
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {W} {H}" width="{W}" '
           f'height="{H}" font-family="{FONTS}">',
           f'<rect width="{W}" height="{H}" fill="#f5f5f5"/>',
           f'<text x="{LEFT}" y="30" font-size="{TEXT}" fill="{INK}">'
           f'{e(words["title"].format(id=plan_id, n=len(cov.layer_depths_mm), b=f"{cov.band_mm:g}"))}'
           '</text>']
    cols, rows = cov.passes.shape[1], cov.passes.shape[0]
    out.append('<g shape-rendering="crispEdges">')
    r0 = 0
    for r in range(1, rows + 1):               # rows alike are one block, a rect per run
        if r < rows and np.array_equal(cov.passes[r], cov.passes[r0]):
            continue
        row = cov.passes[r0]
        starts = np.r_[0, np.flatnonzero(np.diff(row)) + 1]
        for a, b in zip(starts, np.r_[starts[1:], cols]):
            n = int(row[a])
            fill = GAP if n == 0 else PASSES[min(n, 3) - 1]
            out.append(f'<rect x="{x(cov.along_mm[a]):.1f}" y="{y(cov.depth_mm[r0]):.1f}" '
                       f'width="{x(cov.along_mm[b]) - x(cov.along_mm[a]):.1f}" '
                       f'height="{y(cov.depth_mm[r]) - y(cov.depth_mm[r0]):.2f}" '
                       f'fill="{fill}"/>')
        r0 = r
    out.append("</g>")
    for d in cov.layer_depths_mm:
        out.append(f'<line x1="{LEFT}" x2="{LEFT + pw}" y1="{y(d):.1f}" y2="{y(d):.1f}" '
                   f'stroke="{INK}" stroke-width="1" stroke-dasharray="6 4"/>')
    out.append(f'<rect x="{LEFT}" y="{TOP}" width="{pw}" height="{ph}" fill="none" '
               f'stroke="{INK}"/>')
    for v in np.linspace(0.0, length, 5):
        out.append(f'<text x="{x(v):.1f}" y="{TOP + ph + 22}" font-size="{SMALL}" '
                   f'text-anchor="middle" fill="{INK}">{v:.0f}</text>')
    for v in np.linspace(0.0, height, 5):
        out.append(f'<text x="{LEFT - 8}" y="{y(v) + 5:.1f}" font-size="{SMALL}" '
                   f'text-anchor="end" fill="{INK}">{v:.0f}</text>')
    out.append(f'<text x="{LEFT + pw / 2}" y="{H - 10}" font-size="{SMALL}" '
               f'text-anchor="middle" fill="{INK}">{e(words["along"])}</text>')
    out.append(f'<text x="20" y="{TOP + ph / 2}" font-size="{SMALL}" fill="{INK}" '
               f'text-anchor="middle" transform="rotate(-90 20 {TOP + ph / 2})">'
               f'{e(words["depth"])}</text>')
    lx = LEFT + pw + 20
    for k, (fill, key) in enumerate(((GAP, "gap"), (PASSES[0], "one"), (PASSES[1], "two"),
                                     (PASSES[2], "more"))):
        yy = TOP + 10 + 30 * k
        out.append(f'<rect x="{lx}" y="{yy}" width="22" height="18" fill="{fill}" '
                   f'stroke="{INK}"/><text x="{lx + 30}" y="{yy + 15}" font-size="{SMALL}" '
                   f'fill="{INK}">{e(words[key])}</text>')
    gap = cov.gap_mm2
    found = cov.contact_mm[np.isfinite(cov.contact_mm)]
    notes = [words["gaps"].format(a=f"{gap:,.0f}") if gap > 0 else words["none"]]
    if cov.corners:
        notes += [words["corners"], words["corners2"].format(a=f"{cov.uncleaned_mm2:,.0f}")]
    if found.size:
        notes.append(words["contact"].format(lo=f"{found.min():.2f}", hi=f"{found.max():.2f}"))
    for k, text in enumerate(notes):
        out.append(f'<text x="{lx}" y="{TOP + 150 + 24 * k}" font-size="{SMALL}" '
                   f'fill="{INK}">{e(text)}</text>')
    out.append("</svg>")
    return "\n".join(out)
