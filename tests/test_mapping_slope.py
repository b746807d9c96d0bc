"""The slope and roughness filters (footprint plane fit) of the map and of the metrics' truth."""

import math

import numpy as np
import pytest

from hexdrake.mapping import CellClass, ElevationMap, MapParams
from hexdrake.mapping.traversability import (
    SlopeRule,
    classify,
    plane_fit,
    slope_rule,
    slope_untraversable,
    untraversable,
)


def test_plane_fit_matches_least_squares_per_window():
    rng = np.random.default_rng(3)
    h = rng.normal(0.0, 0.05, (14, 11)) + 0.02 * np.arange(14)[:, None]
    h[rng.random(h.shape) < 0.3] = np.nan  # unknown cells are left out of the fit
    k = 2
    grad, resid, frac = plane_fit(h, k)
    for i in range(h.shape[0]):
        for j in range(h.shape[1]):
            ii, jj = np.meshgrid(
                np.arange(max(i - k, 0), min(i + k + 1, h.shape[0])),
                np.arange(max(j - k, 0), min(j + k + 1, h.shape[1])),
                indexing="ij",
            )
            z = h[ii, jj]
            ok = np.isfinite(z)
            assert frac[i, j] == pytest.approx(ok.sum() / 25)
            if ok.sum() < 4:
                continue
            A = np.column_stack([np.ones(ok.sum()), ii[ok], jj[ok]])
            coef, *_ = np.linalg.lstsq(A, z[ok], rcond=None)
            rms = np.sqrt(np.mean((A @ coef - z[ok]) ** 2))
            np.testing.assert_allclose(grad[i, j], coef[1:], atol=1e-9)
            assert resid[i, j] == pytest.approx(rms, abs=1e-9)


def test_plane_fit_of_a_plane_is_exact():
    i, j = np.meshgrid(np.arange(30), np.arange(20), indexing="ij")
    h = 3.0 + 0.04 * i - 0.07 * j
    grad, resid, frac = plane_fit(h, 3)
    np.testing.assert_allclose(grad[..., 0], 0.04, atol=1e-9)
    np.testing.assert_allclose(grad[..., 1], -0.07, atol=1e-9)
    np.testing.assert_allclose(resid, 0.0, atol=1e-7)
    assert frac[15, 10] == 1.0 and frac[0, 0] == pytest.approx(16 / 49)


def ramp_heights(slope_deg: float, res: float = 0.075, n: int = 60) -> np.ndarray:
    """Cell heights of a smooth ramp rising along i at slope_deg, flat before and after."""
    x = (np.arange(n) + 0.5) * res
    z = np.clip((x - 1.0) * math.tan(math.radians(slope_deg)), 0.0, 0.8)
    return np.repeat(z[:, None], n, axis=1)


@pytest.mark.parametrize(
    "slope_deg, steep", [(10.0, False), (12.0, False), (15.0, True), (30.0, True)]
)
def test_a_steep_ramp_is_untraversable_a_gentle_one_is_not(slope_deg, steep):
    p = MapParams()  # the hexapod's defaults: 7.5 cm cells, g_max 80 mm, max_slope_deg 13
    h = ramp_heights(slope_deg)
    ramp = slice(int(1.25 / p.resolution), int(1.6 / p.resolution))  # the ramp's middle
    # eq. (24) alone admits all three: 7.5 cm * tan(30 deg) = 4.3 cm per cell < 80 mm
    assert not untraversable(h, p.max_step).any()
    cls = classify(h, p.max_step, p.robot_radius / p.resolution, slope_rule(p))
    assert np.all((cls[ramp, 10:-10] == CellClass.UNTRAVERSABLE) == steep)
    assert np.all(cls[:8, 10:-10] == CellClass.TRAVERSABLE)  # the approach stays traversable
    off = MapParams(slope_filter=False)
    assert slope_rule(off) is None
    assert slope_rule(MapParams(max_slope_deg=90.0, max_roughness=math.inf)) is None
    assert np.all(classify(h, p.max_step, 3.3, slope_rule(off))[ramp] == CellClass.TRAVERSABLE)


def test_a_smooth_30_deg_ramp_in_the_map_from_point_clouds():
    rng = np.random.default_rng(0)
    m = ElevationMap(MapParams())
    for slope_deg, y0 in ((30.0, 0.0), (10.0, 3.0)):  # two ramps side by side
        xy = rng.uniform([0.0, y0], [3.0, y0 + 2.0], size=(200_000, 2))
        z = np.clip((xy[:, 0] - 1.0) * math.tan(math.radians(slope_deg)), 0.0, 0.6)
        z += rng.normal(0.0, 0.002, z.size)
        sensor = np.array([0.5, y0 + 1.0, 1.5])
        m.insert(np.column_stack([xy, z]), sensor)
    m.process([1.5, 2.5, 0.3], full=True, visit=False)
    L = m.dense(1.2, 0.5, 1.9, 1.5)  # the middle of the 30 deg ramp
    assert np.mean(L.cell_class == CellClass.UNTRAVERSABLE) > 0.95
    L = m.dense(1.5, 3.5, 2.8, 4.5)  # the middle of the 10 deg ramp
    assert np.all(L.cell_class == CellClass.TRAVERSABLE)


def test_roughness_limit_and_walls_do_not_widen_obstacles():
    res, k = 0.075, 2
    rule = SlopeRule(k, res, max_slope_deg=16.0, max_roughness=0.02)
    h = np.zeros((30, 30))
    h[::2, :] = 0.05  # a 5 cm corrugation: eq. (24) passes it, its RMS residual is 2.5 cm
    step = untraversable(h, 0.08)
    assert not step.any() and slope_untraversable(h, step, rule)[5:25, 5:25].all()
    # A wall: the cells beside it are eq. (24) cells and grown; the floor beyond the grown
    # circle is not judged against the wall top (no plane spans the two levels).
    h = np.zeros((40, 40))
    h[20:, :] = 0.8
    cls = classify(h, 0.08, 0.25 / res, rule)
    ref = classify(h, 0.08, 0.25 / res, None)
    assert np.array_equal(cls, ref)


def test_scenario_yaml_sets_the_slope_filter():
    from hexdrake.scenarios import ScenarioError, load_scenario_text

    s = load_scenario_text("mapping:\n  slope_filter: false\n  max_slope_deg: 12\n")
    assert s.mapping.slope_filter is False and s.mapping.max_slope_deg == 12.0
    assert load_scenario_text("name: x\n").mapping.slope_filter is True
    with pytest.raises(ScenarioError, match="max_slope_deg"):
        load_scenario_text("mapping:\n  max_slope_deg: 120\n")


def test_truth_applies_the_map_rule():
    from hexdrake.evaluation.exploration import reachable_cells, truth_grid
    from hexdrake.terrain.config import TerrainConfig
    from hexdrake.terrain.generators import make_terrain

    p = MapParams()
    for slope_deg, steep in ((10.0, False), (30.0, True)):
        cfg = TerrainConfig(kind="ramp", size=[5.0, 3.0])
        cfg.ramp.slope_deg, cfg.ramp.height = slope_deg, 0.4
        hf = make_terrain(cfg)
        t = truth_grid(hf, p.resolution, p.max_step, rule=slope_rule(p))
        mid = int((1.5 + 0.2 / math.tan(math.radians(slope_deg))) / p.resolution)
        assert (not t.traversable[mid, 15:25].any()) == steep
        assert t.traversable[mid, 15:25].all() == (not steep)
        r = reachable_cells(t, hf.start_hint[:2], p.robot_radius)
        top = int(4.2 / p.resolution)  # the plateau
        assert r[top, 20] == (not steep)
        t24 = truth_grid(hf, p.resolution, p.max_step)  # eq. (24) alone: the ramp is fine
        assert t24.traversable[mid, 15:25].all()


def test_steep_cells_grow_by_the_slope_margin_only():
    p = MapParams()  # slope_margin 0.1 m: the 4-neighbours at 7.5 cm, not the diagonals
    h = np.zeros((40, 40))
    h[:, :] = np.clip((np.arange(40) - 15) * 0.035, 0.0, 0.21)[None, :]  # a 25 deg band
    cls = classify(h, p.max_step, p.robot_radius / p.resolution, slope_rule(p))
    bad = cls == CellClass.UNTRAVERSABLE
    assert bad.any() and not untraversable(h, p.max_step).any()
    from scipy import ndimage

    d = ndimage.distance_transform_edt(~bad) * p.resolution
    grown = cls == CellClass.GROWN
    np.testing.assert_array_equal(grown, ~bad & (d <= p.slope_margin + 1e-9))
    # the truth keeps the robot centre the same distance away
    from hexdrake.evaluation.exploration import TruthGrid, reachable_cells

    t = TruthGrid(h, ~bad, np.zeros(2), p.resolution, np.zeros_like(bad), p.slope_margin)
    r = reachable_cells(t, [0.5, 0.5], p.robot_radius)
    ii, jj = np.indices(h.shape)
    inner = np.minimum.reduce([ii + 1, 40 - ii, jj + 1, 40 - jj]) * p.resolution > p.robot_radius
    near_side = (jj < 15) & inner  # the start's side of the band
    assert not r[grown].any() and r[near_side & (d > 0.12)].all()
