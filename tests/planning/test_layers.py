"""Layer placement rules and directions."""
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from app.planning.errors import InvalidRequest
from app.planning.layers import make_layers

FAST = settings(max_examples=60, deadline=None)


@FAST
@given(st.floats(100, 3000), st.floats(10, 300), st.floats(0.05, 1.0))
def test_pitch_placement(height, brush, pfrac):
    pitch = pfrac * brush
    lay = make_layers(height, brush, layer_pitch_mm=pitch)
    d = lay.depths_mm
    if height <= brush:
        assert d.tolist() == [height / 2] and lay.pitch_mm is None
        return
    assert d[0] == pytest.approx(brush / 2) and d[-1] == pytest.approx(height - brush / 2)
    gaps = np.diff(d)
    assert np.allclose(gaps, gaps[0]) and gaps[0] == pytest.approx(lay.pitch_mm)
    assert lay.pitch_mm <= pitch * (1 + 1e-9)
    m = d.size - 1
    if m > 1:   # the largest such pitch: one interval fewer would exceed the request
        assert (height - brush) / (m - 1) > pitch
    assert np.all((d >= 0) & (d <= height))


def test_paper_example():
    lay = make_layers(1800, 80, layer_pitch_mm=60)
    assert lay.depths_mm[0] == 40 and lay.depths_mm[-1] == 1760
    assert len(lay) == 30 and lay.pitch_mm == pytest.approx(1720 / 29)


@given(st.integers(1, 12))
@settings(max_examples=12, deadline=None)
def test_directions(n):
    depths = np.arange(n) * 50.0 + 10
    alt = make_layers(1000, 80, depths_mm=depths).directions
    assert alt.tolist() == [1 if i % 2 == 0 else -1 for i in range(n)]
    assert set(make_layers(1000, 80, depths_mm=depths, direction="ccw").directions) == {1}
    assert set(make_layers(1000, 80, depths_mm=depths, direction="cw").directions) == {-1}


@FAST
@given(st.lists(st.floats(0, 1000), min_size=1, max_size=15, unique=True))
def test_explicit_depths(ds):
    ds = sorted(ds)
    gaps = np.diff(ds)
    assume(gaps.size == 0 or gaps.min() > 1e-6)
    if gaps.size and gaps.max() > 80:
        with pytest.raises(InvalidRequest) as e:
            make_layers(1000, 80, depths_mm=ds)
        assert e.value.field == "cleaning.depths_mm"
    else:
        lay = make_layers(1000, 80, layer_pitch_mm=1000, depths_mm=ds)   # depths take precedence
        assert np.array_equal(lay.depths_mm, ds)


@pytest.mark.parametrize("kw, field", [
    (dict(layer_pitch_mm=81), "cleaning.layer_pitch_mm"),
    (dict(layer_pitch_mm=0), "cleaning.layer_pitch_mm"),
    (dict(depths_mm=[10, 10]), "cleaning.depths_mm"),
    (dict(depths_mm=[50, 20]), "cleaning.depths_mm"),
    (dict(depths_mm=[-1, 20]), "cleaning.depths_mm"),
    (dict(depths_mm=[20, 1001]), "cleaning.depths_mm"),
    (dict(depths_mm=[]), "cleaning.depths_mm"),
    (dict(layer_pitch_mm=40, direction="up"), "cleaning.direction"),
    (dict(), "cleaning.layer_pitch_mm"),
])
def test_refusals(kw, field):
    with pytest.raises(InvalidRequest) as e:
        make_layers(1000, 80, **kw)
    assert e.value.field == field


def test_absurdly_small_pitch_is_refused_not_crashed():
    # found by the API fuzz: 5e-324 mm made the layer count infinite (OverflowError → 500)
    from app.planning.errors import InvalidRequest
    from app.planning.layers import MAX_LAYERS, make_layers

    with pytest.raises(InvalidRequest) as info:
        make_layers(1.0, 0.5, layer_pitch_mm=5e-324)
    assert info.value.field == "cleaning.layer_pitch_mm" and str(MAX_LAYERS) in str(info.value)
    assert len(make_layers(1000.0, 80.0, layer_pitch_mm=920 / (MAX_LAYERS - 1))) == MAX_LAYERS
