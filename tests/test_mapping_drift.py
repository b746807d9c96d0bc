"""MapParams.variance_growth: pose-drift process noise lets new measurements override old ones."""

import numpy as np
import pytest

from hexdrake.mapping import ElevationMap, MapParams


def _cloud(z, n=400, seed=0):
    rng = np.random.default_rng(seed)
    xy = rng.uniform([1.0, 0.0], [1.3, 0.3], size=(n, 2))  # 4 x 4 cells at 7.5 cm
    return np.column_stack([xy, np.full(n, z)])


def _height(m):
    L = m.dense(1.0, 0.0, 1.3, 0.3)
    return float(np.nanmean(L.elevation)), float(np.nanmean(L.variance))


@pytest.mark.parametrize("q", [0.0, 1e-3])
def test_variance_grows_with_distance_travelled_only(q):
    m = ElevationMap(MapParams(variance_growth=q))
    sensor = np.array([0.0, 0.15, 0.3])
    m.insert(_cloud(0.0), sensor)
    m.process([0.0, 0.15])
    _, v0 = _height(m)
    m.process([0.0, 0.15])  # standing still: no growth
    assert _height(m)[1] == pytest.approx(v0, rel=1e-6)
    m.process([0.5, 0.15])  # 0.5 m further
    assert _height(m)[1] == pytest.approx(v0 + 0.5 * q, rel=1e-4, abs=1e-12)


def test_after_travel_a_new_height_dominates_the_old_one():
    """Eq. (22) with the grown variance: the fused height moves towards the new measurement by
    var_old / (var_old + var_new). After 2 m at 1e-3 m^2/m, var_old is ~2e-3 m^2 against ~4e-4
    for a reading at 1.1 m depth (ERRATA 3 model, lateral term included): ~5/6 of the step."""
    sensor = np.array([0.0, 0.15, 0.3])
    heights = {}
    for q in (0.0, 1e-3):
        m = ElevationMap(MapParams(variance_growth=q))
        for k in range(5):
            m.insert(_cloud(0.0, seed=k), sensor)
        m.process([0.0, 0.15])
        m.process([2.0, 0.15])
        m.insert(_cloud(0.05), sensor)  # the same ground seen 5 cm higher (a drifted pose)
        heights[q] = _height(m)[0]
    assert heights[0.0] < 0.02  # thesis fusion: the five old readings outweigh the new one
    assert 0.037 < heights[1e-3] < 0.047  # with drift noise the new reading wins (~0.042)


def test_negative_growth_is_rejected():
    with pytest.raises(ValueError, match="variance_growth"):
        ElevationMap(MapParams(variance_growth=-1.0))
