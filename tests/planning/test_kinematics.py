"""MD-H kinematics: Table 1 verified through the matrix chain, FK/IK round trips, refusals."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from app.planning.errors import InvalidRequest
from app.planning.kinematics import PAPER_TABLE1, MDHRow, make_kinematics

FAST = settings(max_examples=50, deadline=None)
joint_q = arrays(np.float64, (7, 4), elements=st.floats(-3000, 3000))


def _wrap(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def test_table1_tool_position_from_the_chain():
    kin = make_kinematics()
    rng = np.random.default_rng(0)
    q = np.column_stack([rng.uniform(0, 2000, 50), rng.uniform(0, 1800, 50),
                         rng.uniform(0, 2500, 50), rng.uniform(-180, 180, 50)])
    t = kin.transforms(q)
    # machine axes = z of frames 1..3, from the chain itself (not from kin.axes)
    axes = np.stack([t[0, i, :3, 2] for i in range(3)])
    p = t[:, -1, :3, 3] @ axes.T
    assert np.allclose(p, q[:, :3] + [300, 200, 400], atol=1e-9)
    assert np.allclose(np.linalg.det(axes), 1.0)              # right-handed X, Y, Z
    x4 = t[:, -1, :3, 0] @ axes.T
    facing = np.rad2deg(np.arctan2(x4[:, 1], x4[:, 0]))
    assert np.allclose(_wrap(facing - q[:, 3]), 0, atol=1e-9)  # facing = θ4 with Table 1
    assert kin.facing_offset_deg == 0.0 and kin.facing_sign == 1.0


@FAST
@given(joint_q)
def test_fk_matches_chain(q):
    kin = make_kinematics()
    p, f = kin.fk(q)
    pc, fc = kin.fk_chain(q)
    assert np.allclose(p, pc, atol=1e-8 * (1 + np.abs(q).max()))
    assert np.allclose(_wrap(f - fc), 0, atol=1e-7)


@FAST
@given(joint_q)
def test_ik_of_fk_is_identity(q):
    kin = make_kinematics()
    assert np.allclose(kin.ik(*kin.fk(q)), q, rtol=0, atol=1e-12 * (1 + np.abs(q).max()))


@FAST
@given(arrays(np.float64, (7, 3), elements=st.floats(-3000, 3000)),
       arrays(np.float64, (7,), elements=st.floats(-720, 720)))
def test_fk_of_ik_is_identity(p, facing):
    kin = make_kinematics()
    p2, f2 = kin.fk(kin.ik(p, facing))
    assert np.allclose(p2, p, rtol=0, atol=1e-9) and np.allclose(f2, facing, rtol=0, atol=1e-9)


@pytest.mark.parametrize("row4, offset, sign", [
    (MDHRow(0, 0, 0, 30, "revolute"), 30.0, 1.0),
    (MDHRow(180, 0, 50, 0, "revolute"), 0.0, -1.0),
    (MDHRow(0, 25, 120, -90, "revolute"), -90.0, 1.0),
])
def test_other_brush_rows_give_offset_and_sign(row4, offset, sign):
    kin = make_kinematics(PAPER_TABLE1[:3] + (row4,))
    assert kin.facing_offset_deg == pytest.approx(offset) and kin.facing_sign == sign
    q = np.random.default_rng(1).uniform(-500, 500, (20, 4))
    p, f = kin.fk(q)
    pc, fc = kin.fk_chain(q)
    assert np.allclose(p, pc, atol=1e-9) and np.allclose(_wrap(f - fc), 0, atol=1e-9)
    assert np.allclose(kin.ik(p, f), q, atol=1e-9)


def test_rows_as_mappings_and_tuples():
    rows = [dict(alpha_deg=r.alpha_deg, a_mm=r.a_mm, d_mm=r.d_mm, theta_deg=r.theta_deg,
                 joint=r.joint) for r in PAPER_TABLE1]
    a, b = make_kinematics(rows), make_kinematics([tuple(r.values()) for r in rows])
    assert np.allclose(a.p0_mm, [300, 200, 400]) and np.allclose(b.p0_mm, a.p0_mm)


@pytest.mark.parametrize("rows", [
    PAPER_TABLE1[:3],
    (PAPER_TABLE1[0], MDHRow(-45, 0, 200, 90, "prismatic")) + PAPER_TABLE1[2:],
    PAPER_TABLE1[:3] + (MDHRow(90, 0, 0, 0, "revolute"),),
    (MDHRow(0, 0, 0, 0, "revolute"),) + PAPER_TABLE1[1:],
    [{"alpha_deg": 0}],
])
def test_bad_tables_are_refused(rows):
    with pytest.raises(InvalidRequest) as e:
        make_kinematics(rows)
    assert e.value.field == "kinematics.rows"
