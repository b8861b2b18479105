"""Interpolation methods: pass-through, C2 continuity, closure with drift, and the paper's
closed forms (eq. 7–9, 11) tested against the construction (eq. 2 + 3)."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import BSpline, PPoly

from app.planning.errors import InvalidRequest
from app.planning.path import Path
from app.planning.spline import BASIS, METHODS, closed_form_matrices, improved_control_points, make_path

FAST = settings(max_examples=30, deadline=None)

# eq. 7–9 exactly as printed (the 1/6 prefactor is outside in the paper; applied here)
EQ7 = np.array([[1 / 3, -5 / 6, 2 / 3, -1 / 6], [0, 0, 0, 0], [-1, 0, 1, 0], [0, 6, 0, 0]]) / 6
EQ8 = np.array([[-1 / 2, 3 / 2, -3 / 2, 1 / 2], [1, -5 / 2, 2, -1 / 2], [0, -5 / 2, 3, -1 / 2],
                [-2 / 3, 31 / 6, 5 / 3, -1 / 6]]) / 6
EQ9 = np.array([[1 / 6, -2 / 3, 5 / 6, -1 / 3], [-1 / 2, 2, -5 / 2, 1], [1 / 2, -3, 5 / 2, 0],
                [-1 / 6, 1 / 6, 31 / 6, -2 / 3]]) / 6


@st.composite
def loops(draw):
    """A closed loop of N waypoints (a perturbed ellipse in x, y; constant z; C winding)."""
    n = draw(st.integers(5, 60))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 31)))
    th = 2 * np.pi * np.arange(n) / n
    rad = draw(st.floats(50, 800)) * (1 + 0.1 * rng.uniform(-1, 1, n))
    q = np.column_stack([rad * np.cos(th) + 1000, 0.7 * rad * np.sin(th), np.full(n, 123.0),
                         -180 + np.rad2deg(th)])
    sign = draw(st.sampled_from([1.0, -1.0]))
    if sign < 0:
        q = q[::-1].copy()
        q[:, 3] = 180 - (q[:, 3] + 180)
    return q, np.array([0, 0, 0, 360.0 * sign])


def _pieces(path):
    """One scalar PPoly per dof (the exact piecewise polynomials of the path)."""
    c = path._curve
    if isinstance(c, BSpline):
        return [PPoly.from_spline((c.t, c.c[:, j], c.k)) for j in range(c.c.shape[1])]
    return [PPoly(c.c[..., j], c.x) for j in range(c.c.shape[2])]


def _joint_jumps(path, order):
    """|left − right| of d^order q/ds^order at every interior breakpoint, each piece evaluated
    at its own end (no evaluation across the joint)."""
    out = []
    for pp in _pieces(path):
        dpp = pp.derivative(order) if order else pp
        x = dpp.x
        inner = np.arange(1.0, path.s_end)
        i = np.searchsorted(x, inner) - 1                 # piece to the left of the joint
        k = dpp.c.shape[0]
        h = inner - x[i]
        left = sum(dpp.c[j, i] * h ** (k - 1 - j) for j in range(k))
        j = np.searchsorted(x, inner)                     # piece starting at the joint
        right = dpp.c[-1, j]
        out.append(np.abs(left - right))
    return np.max(out, axis=0)


@FAST
@given(loops(), st.sampled_from(["improved_bspline", "linear", "c2_spline"]))
def test_interpolating_methods_pass_through_waypoints(loop, method):
    q, drift = loop
    path = make_path(method, q, drift)
    assert isinstance(path, Path)
    assert np.max(np.abs(path(path.waypoint_s) - q)) < 1e-12 * (1 + np.abs(q).max())


@FAST
@given(loops(), st.sampled_from(METHODS))
def test_closure_with_drift(loop, method):
    q, drift = loop
    path = make_path(method, q, drift)
    scale = 1 + np.abs(q).max()
    assert np.allclose(path([path.s_end]) - path([0.0]), drift, atol=1e-11 * scale)
    orders = (1,) if method == "linear" else (1, 2)
    for k in orders:      # C1 (C2) across the seam of the loop too (linear: seam is a corner)
        if method != "linear":
            assert np.allclose(path([path.s_end], k), path([0.0], k), atol=1e-10 * scale)
    s = np.linspace(0, path.s_end, 50)
    assert np.allclose(path(s + path.s_end) - path(s), drift, atol=1e-9 * scale)


@FAST
@given(loops(), st.sampled_from(["improved_bspline", "bspline", "c2_spline"]))
def test_c2_continuity_at_every_segment_joint(loop, method):
    q, drift = loop
    path = make_path(method, q, drift)
    scale = 1 + np.abs(q).max()
    for k in (0, 1, 2):
        assert np.max(_joint_jumps(path, k)) < 1e-9 * scale
    assert path.rest_points.size == 0
    assert np.array_equal(path.breakpoints, np.arange(path.s_end + 1))


@FAST
@given(loops())
def test_linear_has_rest_at_every_interior_waypoint(loop):
    q, drift = loop
    path = make_path("linear", q, drift)
    assert np.array_equal(path.rest_points, np.arange(1.0, q.shape[0]))
    assert np.max(_joint_jumps(path, 0)) < 1e-9 * (1 + np.abs(q).max())
    assert np.max(_joint_jumps(path, 1)) > 1e-6     # q' jumps at the corners


@FAST
@given(loops())
def test_improved_structure(loop):
    q, drift = loop
    n = q.shape[0]
    path = make_path("improved_bspline", q, drift)
    assert path.s_end == 3 * n
    scale = 1 + np.abs(q).max()
    assert np.max(np.abs(path(3.0 * np.arange(n), 2))) < 1e-10 * scale    # q''(waypoint) = 0
    # velocity at a waypoint: (P_ib − P_ia)/2 = (P_{i+1} − P_{i−1})/6 per unit s
    qq = np.vstack([q[-1] - drift, q, q[0] + drift])
    assert np.allclose(path(3.0 * np.arange(n), 1), (qq[2:] - qq[:-2]) / 6, atol=1e-10 * scale)


@FAST
@given(loops())
def test_traditional_bspline_points(loop):
    q, drift = loop
    path = make_path("bspline", q, drift)
    qq = np.vstack([q[-1] - drift, q, q[0] + drift])
    assert np.allclose(path(np.arange(q.shape[0], dtype=float)), (qq[:-2] + 4 * qq[1:-1] + qq[2:]) / 6,
                       atol=1e-10 * (1 + np.abs(q).max()))


def test_unknown_method_and_too_few_points():
    q = np.zeros((5, 4))
    with pytest.raises(InvalidRequest) as e:
        make_path("nurbs", q)
    assert e.value.field == "cleaning.interpolation"
    with pytest.raises(InvalidRequest):
        make_path("linear", q[:2])


# ------------------------------------------------------------------ paper's closed forms

def _segments(q, drift):
    """Evaluate r_{3i+k}(t) from the construction for all i, k, t on a grid."""
    path = make_path("improved_bspline", q, drift)
    t = np.linspace(0, 1, 11)
    return path, t


@FAST
@given(loops())
def test_derived_closed_forms_reproduce_the_construction(loop):
    q, drift = loop
    n = q.shape[0]
    path, t = _segments(q, drift)
    T = np.column_stack([t ** 3, t ** 2, t, np.ones_like(t)])
    qq = np.vstack([q[-1] - drift, q, q[0] + drift, q[1] + drift])   # P_{-1} … P_{N+1}
    mats = closed_form_matrices()
    for i in range(n):
        window = qq[i:i + 4]                                          # P_{i−1}, P_i, P_{i+1}, P_{i+2}
        for k, m in enumerate(mats):
            got = path(3 * i + k + t)
            assert np.allclose(T @ m @ window, got, atol=1e-9 * (1 + np.abs(q).max()))


def test_eq4_to_6_control_sequence():
    # the construction's control points are exactly (P_ia, P_i, P_ib) per waypoint, eq. 3
    q = np.random.default_rng(5).normal(size=(7, 2))
    c = improved_control_points(q, np.zeros(2), np.arange(3, 6))      # waypoint 1
    assert np.allclose(c, [q[1] - (q[2] - q[0]) / 6, q[1], q[1] + (q[2] - q[0]) / 6])


def test_paper_eq7_and_eq8_agree_with_the_construction_with_shifted_labels():
    # eq. 7–9 multiply [P_i, P_{i+1}, P_{i+2}, P_{i+3}]; the construction's segment r_{3i+k} uses
    # the waypoints P_{i−1}, P_i, P_{i+1}, P_{i+2}: the printed labels are shifted by one
    # (r_{3i+1}(0) = the SECOND vector entry: row "1" of eq. 7 is [0, 6, 0, 0]/6).
    m1, m2, m3 = closed_form_matrices()
    assert np.allclose(EQ7, m1, atol=1e-15)
    assert np.allclose(EQ8, m2, atol=1e-15)
    assert np.allclose(m1[3], [0, 1, 0, 0])


def test_paper_eq9_as_printed_does_not_reproduce_the_construction():
    m3 = closed_form_matrices()[2]
    diff = np.abs(EQ9 - m3) > 1e-12
    assert diff.sum() == 1 and diff[3, 1]                 # exactly one entry: row t⁰, column 2
    assert m3[3, 1] * 6 == pytest.approx(5 / 3)           # correct value 5/3, printed 1/6
    # partition of unity: the constant row must sum to 1; the printed one sums to 27/36
    assert m3[3].sum() == pytest.approx(1.0) and EQ9[3].sum() == pytest.approx(27 / 36)
    # so r_{3i+3}(0) as printed is not the curve point (P_ib + 4P_{i+1,a} + P_{i+1})/6
    q = np.random.default_rng(6).normal(size=(8, 2))
    path = make_path("improved_bspline", q, np.zeros(2))
    assert not np.allclose(EQ9[3] @ q[0:4], path([3 * 1 + 2.0])[0])
    assert np.allclose(m3[3] @ q[0:4], path([3 * 1 + 2.0])[0])


def test_paper_eq11_is_the_derivative_of_eq7_only():
    t = np.linspace(0, 1, 7)
    eq11 = np.column_stack([(t ** 2 - 1) / 6, -5 * t ** 2 / 12, (2 * t ** 2 + 1) / 6, -t ** 2 / 12])
    dT = np.column_stack([3 * t ** 2, 2 * t, np.ones_like(t), np.zeros_like(t)])
    m1, m2, m3 = closed_form_matrices()
    assert np.allclose(dT @ m1, eq11, atol=1e-15)        # weights of x_i … x_{i+3}
    assert not np.allclose(dT @ m2, eq11) and not np.allclose(dT @ m3, eq11)


def test_eq2_as_printed_has_a_wrong_n1_and_eq4_matrix_is_the_correct_basis():
    t = np.linspace(0, 1, 5)
    T = np.column_stack([t ** 3, t ** 2, t, np.ones_like(t)])
    printed = np.column_stack([(1 - t) ** 3, 3 * t ** 3 - 6 * t ** 2 + 3 * t + 1,
                               -3 * t ** 3 + 3 * t ** 2 + 3 * t + 1, t ** 3]) / 6
    correct = printed.copy()
    correct[:, 1] = (3 * t ** 3 - 6 * t ** 2 + 4) / 6
    assert not np.allclose(printed.sum(axis=1), 1)        # no partition of unity: (3 + 3t)/6
    assert np.allclose(printed.sum(axis=1), (3 + 3 * t) / 6)
    assert np.allclose(T @ BASIS, correct) and np.allclose(correct.sum(axis=1), 1)
    assert np.allclose(np.delete(T @ BASIS, 1, axis=1), np.delete(printed, 1, axis=1))
