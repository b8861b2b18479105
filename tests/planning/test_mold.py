"""Mold geometry: analytic point/tangent/normal/curvature against independent checks."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.planning.errors import InvalidRequest
from app.planning.mold import make_mold

FAST = settings(max_examples=30, deadline=None)


@st.composite
def molds(draw):
    shape = draw(st.sampled_from(["plum_blossom", "round", "rounded_rectangle"]))
    height = draw(st.floats(200, 2500))
    taper = draw(st.floats(-20, 20))
    center = (draw(st.floats(-500, 1500)), draw(st.floats(-500, 1500)))
    if shape == "plum_blossom":
        r0 = draw(st.floats(200, 800))
        return make_mold(shape, height_mm=height, taper_mm=taper, center_mm=center,
                         petals=draw(st.integers(3, 9)), r0_mm=r0,
                         amplitude_mm=draw(st.floats(0.01, 0.12)) * r0,
                         phase_deg=draw(st.floats(0, 90)))
    if shape == "round":
        return make_mold(shape, height_mm=height, taper_mm=taper, center_mm=center,
                         r0_mm=draw(st.floats(100, 800)))
    w, d = draw(st.floats(200, 1200)), draw(st.floats(200, 1200))
    rc = draw(st.floats(10, min(w, d) / 2 - 25))
    return make_mold(shape, height_mm=height, taper_mm=taper, center_mm=center,
                     width_mm=w, depth_mm=d, corner_radius_mm=rc)


def _interior_params(sec, n=200, seed=0):
    """Parameters away from the rectangle's piece joints (where κ jumps)."""
    u = np.random.default_rng(seed).uniform(0, sec.period, n)
    if hasattr(sec, "_starts"):
        starts = np.append(sec._starts, sec.period)
        gap = np.min(np.abs(u[:, None] - starts[None, :]), axis=1)
        u = u[gap > 1e-3 * sec.period]
    return u


@FAST
@given(molds(), st.floats(0, 1))
def test_derivatives_match_finite_differences(mold, frac):
    sec = mold.section(frac * mold.height_mm)
    u = _interior_params(sec)
    h = 1e-5 * sec.period
    for k in (1, 2, 3):
        fd = (sec.derivative(u + h, k - 1) - sec.derivative(u - h, k - 1)) / (2 * h)
        scale = np.max(np.abs(sec.derivative(u, k))) + 1e-3
        assert np.max(np.abs(fd - sec.derivative(u, k))) < 1e-5 * scale * (1 + sec.period)


@FAST
@given(molds(), st.floats(0, 1))
def test_curvature_matches_finite_differences_of_points(mold, frac):
    sec = mold.section(frac * mold.height_mm)
    u = _interior_params(sec)
    uu = np.linspace(0, sec.period, 2000)
    h = 2e-3 / (np.max(np.abs(sec.curvature(uu))) * np.max(sec.speed(uu)))   # small vs 1/κ
    p0, pp, pm = sec.point(u), sec.point(u + h), sec.point(u - h)
    d1, d2 = (pp - pm) / (2 * h), (pp - 2 * p0 + pm) / h ** 2
    k_fd = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.linalg.norm(d1, axis=1) ** 3
    k = sec.curvature(u)
    assert np.max(np.abs(k_fd - k)) < 1e-4 * (np.max(np.abs(k)) + 1e-4)


@FAST
@given(molds(), st.floats(0, 1))
def test_tangent_normal_frame_and_outward(mold, frac):
    sec = mold.section(frac * mold.height_mm)
    u = _interior_params(sec)
    t, n = sec.tangent(u), sec.normal(u)
    assert np.allclose(np.linalg.norm(t, axis=1), 1) and np.allclose(np.linalg.norm(n, axis=1), 1)
    assert np.allclose(np.einsum("ij,ij->i", t, n), 0, atol=1e-12)
    # outward: the cross z-component t × n = −1 for a ccw curve (n = t rotated by −90°)
    assert np.allclose(t[:, 0] * n[:, 1] - t[:, 1] * n[:, 0], -1)
    # the curve runs ccw: signed area > 0 ; curvature integrates to 2π (turning number 1)
    m = 20000
    uu = np.arange(m) * sec.period / m
    p = sec.point(uu)
    area = 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
    assert area > 0
    tt = sec.tangent(uu)
    ang = np.arctan2(tt[:, 1], tt[:, 0])
    steps = (np.diff(np.append(ang, ang[0])) + np.pi) % (2 * np.pi) - np.pi
    assert abs(steps.sum() - 2 * np.pi) < 1e-9          # turning number +1 (simple, ccw)


@given(st.floats(200, 900), st.floats(0.01, 0.15), st.integers(3, 10), st.floats(0, 120))
@FAST
def test_plum_petal_tip_curvature(r0, afrac, n, phase):
    a = afrac * r0
    mold = make_mold("plum_blossom", height_mm=1000, petals=n, r0_mm=r0, amplitude_mm=a, phase_deg=phase)
    sec = mold.section(0.0)
    r = r0 + a                               # polar curvature with r' = 0, r'' = −A n²
    expected = (r + a * n * n) / r ** 2
    assert sec.curvature([np.deg2rad(phase)])[0] == pytest.approx(expected, rel=1e-12)


def test_paper_plum_tip_radius_and_maximum():
    sec = make_mold("plum_blossom", height_mm=1800, petals=6, r0_mm=500, amplitude_mm=50).section(0)
    kmax, u = sec.max_curvature()
    assert 1 / kmax == pytest.approx(550 ** 2 / 2350, rel=1e-9)   # 128.723… mm
    assert round(1 / kmax, 1) == 128.7
    assert min(abs(u - np.arange(7) * np.pi / 3)) < 1e-6


@FAST
@given(molds())
def test_taper_shrinks_nominal_size_linearly(mold):
    top, bottom = mold.section(0.0), mold.section(mold.height_mm)
    if mold.shape == "rounded_rectangle":
        assert bottom.hx == pytest.approx(mold.params["width_mm"] / 2 - mold.taper_mm)
        assert bottom.rc == top.rc
        u = bottom.support_parameter(0.0)
        assert bottom.point([u])[0, 0] - mold.center_mm[0] == pytest.approx(bottom.hx)
    else:
        th = np.linspace(0, 2 * np.pi, 50)
        dr = np.linalg.norm(top.point(th) - top.center, axis=1) - np.linalg.norm(
            bottom.point(th) - bottom.center, axis=1)
        assert np.allclose(dr, mold.taper_mm)
    assert mold.z_at(mold.height_mm) == pytest.approx(mold.rim_z_mm + mold.height_mm)


def test_rounded_rectangle_period_and_corner_curvature():
    mold = make_mold("rounded_rectangle", height_mm=1000, width_mm=600, depth_mm=400, corner_radius_mm=50)
    sec = mold.section(0.0)
    assert sec.period == pytest.approx(2 * (600 + 400) - 8 * 50 + 2 * np.pi * 50)
    assert sec.max_curvature()[0] == pytest.approx(1 / 50)
    u = sec.support_parameter(np.pi / 4)
    assert np.allclose(sec.normal([u])[0], np.sqrt(0.5))
    assert sec.curvature([u])[0] == pytest.approx(1 / 50)
    assert sec.curvature([1.0])[0] == 0.0


@pytest.mark.parametrize("shape, params, field", [
    ("hexagon", {}, "mold.shape"),
    ("round", {}, "mold"),
    ("plum_blossom", dict(petals=6, r0_mm=100, amplitude_mm=100), "mold.amplitude_mm"),
    ("rounded_rectangle", dict(width_mm=100, depth_mm=100, corner_radius_mm=60), "mold.corner_radius_mm"),
    ("rounded_rectangle", dict(width_mm=100, depth_mm=100, corner_radius_mm=0), "mold.corner_radius_mm"),
])
def test_make_mold_refuses(shape, params, field):
    with pytest.raises(InvalidRequest) as e:
        make_mold(shape, height_mm=100, **params)
    assert e.value.field == field
