import numpy as np
import pytest

from hexdrake.evaluation.exploration import (
    reachable_cells,
    score_map,
    step_traversable,
    truth_grid,
    untraversable_entries,
)
from hexdrake.mapping.layers import CellClass, DenseLayers


class BoxWorld:
    """4 x 3 m flat floor with a 0.5 m tall wall across x = 2.0 .. 2.2 for y < 2.0."""

    extent = (0.0, 0.0, 4.0, 3.0)

    def height_at(self, x, y):
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        return np.where((x >= 2.0) & (x < 2.2) & (y < 2.0), 0.5, 0.0)


def test_step_traversable_hand_built():
    h = np.zeros((4, 4))
    h[1, 1] = 0.1
    t = step_traversable(h, 0.08)
    expected = np.ones((4, 4), bool)
    expected[1, 1] = expected[0, 1] = expected[2, 1] = expected[1, 0] = expected[1, 2] = False
    assert np.array_equal(t, expected)
    assert step_traversable(h, 0.1).all()


def test_truth_grid_and_reachable_area():
    w = BoxWorld()
    t = truth_grid(w, 0.1, g_max=0.08)
    assert t.heights.shape == (40, 30)
    assert t.heights[20, 5] == pytest.approx(0.5) and t.heights[10, 5] == 0.0
    # The wall cells and their 4-neighbours are untraversable.
    assert not t.traversable[20, 5] and not t.traversable[19, 5] and t.traversable[17, 5]
    r = reachable_cells(t, [1.0, 1.0], robot_radius=0.25)
    # Reachable: everything except cells within 0.25 m of an untraversable cell or of the
    # terrain's edge, beyond which there is no ground (brute force).
    ii, jj = np.meshgrid(np.arange(40), np.arange(30), indexing="ij")
    bad = np.argwhere(~t.traversable)
    d = np.min(np.hypot(ii[..., None] - bad[:, 0], jj[..., None] - bad[:, 1]), axis=-1) * 0.1
    d_edge = np.minimum.reduce([ii + 1, 40 - ii, jj + 1, 30 - jj]) * 0.1
    assert np.array_equal(r, np.minimum(d, d_edge) > 0.25)  # one component: a gap at y >= 2
    assert r[5, 5] and r[35, 5]


def test_score_map_coverage_rmse_misclassification():
    w = BoxWorld()
    t = truth_grid(w, 0.1, g_max=0.08)
    r = reachable_cells(t, [1.0, 1.0], robot_radius=0.25)
    cls = np.full((40, 30), CellClass.UNKNOWN, np.uint8)
    elev = np.full((40, 30), np.nan)
    cls[:20, :] = CellClass.TRAVERSABLE  # the robot mapped x < 2.0 ...
    elev[:20, :] = 0.01  # ... 1 cm too high
    cls[19, :20] = CellClass.TRAVERSABLE  # and missed that cells at x=1.9 are untraversable
    layers = DenseLayers(elev, np.ones((40, 30)), cls, np.zeros((40, 30)), [0.0, 0.0], 0.1)
    s = score_map(layers, t, r)
    assert s.explored_area_m2 == pytest.approx(20 * 30 * 0.01)
    assert s.coverage == pytest.approx((r[:20].sum()) / r.sum())
    assert s.map_rmse_m == pytest.approx(0.01)  # x = 1.9 is truly untraversable: not counted
    assert s.map_rmse_all_m == pytest.approx(0.01)
    elev[19, :20] = 0.5  # a wall-face reading on the untraversable row counts in _all only
    s = score_map(layers, t, r)
    assert s.map_rmse_m == pytest.approx(0.01)
    assert s.map_rmse_all_m == pytest.approx(np.sqrt((580 * 0.01**2 + 20 * 0.5**2) / 600))
    assert s.misclassified_fraction == pytest.approx(20 / 600)


def test_untraversable_entries_counts_entries_not_samples():
    t = truth_grid(BoxWorld(), 0.1, g_max=0.08)
    xs = np.concatenate([np.linspace(1.0, 2.1, 50), np.linspace(2.1, 1.0, 50), [2.1, 2.1]])
    p = np.stack([xs, np.full_like(xs, 1.0)], axis=1)
    assert untraversable_entries(t, p) == 2
    assert untraversable_entries(t, p[:10]) == 0


def test_ground_cells_exclude_flat_wall_tops():
    class ThickWall(BoxWorld):
        def height_at(self, x, y):
            x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
            return np.where((x >= 2.0) & (x < 2.6), 0.5, 0.0)  # 6 cells thick, full width

    from hexdrake.evaluation.exploration import ground_cells

    t = truth_grid(ThickWall(), 0.1, g_max=0.08)
    assert t.traversable[23, 5]  # eq. (24) calls a flat wall top traversable ...
    g = ground_cells(t, reachable_cells(t, [1.0, 1.0], robot_radius=0.25))
    assert not g[21:25].any()  # ... but it is not ground the robot walks on
    assert g[:19].all() and not g[30:].any()  # the far side is cut off by the wall


def test_truth_heights_are_the_exact_cell_maxima_whatever_the_lattice_alignment():
    from hexdrake.terrain.heightfield import Heightfield

    rng = np.random.default_rng(5)
    H = rng.random((37, 29))
    hf = Heightfield(H, 0.03, origin=[0.011, -0.004])  # 3 cm samples, off the 7.5 cm lattice
    t = truth_grid(hf, 0.075, g_max=0.08)
    # brute force: every sample whose square overlaps a cell's square with positive area
    for i in range(t.heights.shape[0]):
        for j in range(t.heights.shape[1]):
            x0, y0 = t.origin + np.array([i, j]) * 0.075
            a = np.arange(37)
            b = np.arange(29)
            sx = (hf.origin[0] + a * 0.03 < x0 + 0.075 - 1e-9) & (
                hf.origin[0] + (a + 1) * 0.03 > x0 + 1e-9
            )
            sy = (hf.origin[1] + b * 0.03 < y0 + 0.075 - 1e-9) & (
                hf.origin[1] + (b + 1) * 0.03 > y0 + 1e-9
            )
            assert t.heights[i, j] == H[np.ix_(sx, sy)].max()
    # A high sample reaching 5.5 mm into a cell: 4 x 4 point samples per cell miss it (what
    # the truth did before), the exact maximum and the map (highest point per cell) do not.
    G = np.zeros((30, 30))
    G[0, :] = 1.0  # x in [0.0555, 0.0805): 5.5 mm of cell 1 = [0.075, 0.15)
    hf2 = Heightfield(G, 0.025, origin=[0.0555, 0.0])

    class Sampled:  # the same surface seen through extent and height_at only
        extent = hf2.extent
        height_at = staticmethod(hf2.height_at)

    assert truth_grid(hf2, 0.075, 0.08).heights[0, 3] == 1.0  # cell 1 is the first inside
    assert truth_grid(Sampled(), 0.075, 0.08).heights[0, 3] == 0.0


@pytest.mark.timeout(120)
@pytest.mark.parametrize("name", ["chimney", "chimney-small"])
def test_reachable_area_matches_an_independent_scoring_from_the_readme_definition(name):
    """Issue 16: a run's coverage was 0.06 below an independent scoring. With eq. (24) alone
    (the independent scorer has no slope filter), the truth and reachable cells of the full and
    the small chimney equal, cell for cell, those of tests/independent_coverage.py, which shares
    no code with hexdrake.evaluation; and a map knowing a hand-picked part of them scores the
    same coverage under both."""
    import sys
    from pathlib import Path

    from hexdrake.evaluation.bounds import bounded_truth
    from hexdrake.mapping.bounds import rectangle
    from hexdrake.scenarios import load_scenario
    from hexdrake.terrain.generators import make_terrain

    sys.path.insert(0, str(Path(__file__).parent))
    import independent_coverage as ind

    s = load_scenario(name)
    hf = make_terrain(s.terrain)
    m = s.mapping
    h, origin = ind.cell_max_heights(hf.heights, hf.resolution, hf.origin, hf.extent, m.resolution)
    theirs = ind.reachable(h, origin, m.resolution, m.max_step, m.robot_radius, s.robot.start)
    truth = bounded_truth(truth_grid(hf, m.resolution, m.max_step), rectangle(hf.extent))
    ours = reachable_cells(truth, s.robot.start[:2], m.robot_radius)
    k = int(round((origin[0] - truth.origin[0]) / m.resolution))  # the bounds' padding
    assert k >= 0 and ours.sum() == theirs.sum() > 1000
    inner = ours[k : k + h.shape[0], k : k + h.shape[1]]
    assert np.array_equal(inner, theirs)
    assert np.allclose(truth.heights[k : k + h.shape[0], k : k + h.shape[1]], h)
    # a map that knows the left half of the terrain
    cls = np.zeros(h.shape, np.uint8)
    cls[: h.shape[0] // 2] = CellClass.TRAVERSABLE
    z = np.zeros(h.shape)
    layers = DenseLayers(z, z, cls, z, origin, m.resolution)
    expected = (ind.known_on_lattice(cls, origin, origin, h.shape, m.resolution) & theirs).sum()
    assert score_map(layers, truth, ours).coverage == pytest.approx(expected / theirs.sum())


def test_geodesic_distance_is_the_octile_distance_in_the_open_and_goes_around_a_wall():
    from hexdrake.evaluation.exploration import geodesic_distance

    open_ = np.ones((6, 9), bool)
    g = geodesic_distance(open_, (0, 0), 0.5)
    i, j = np.mgrid[0:6, 0:9]
    octile = 0.5 * (np.maximum(i, j) - np.minimum(i, j) + np.sqrt(2.0) * np.minimum(i, j))
    np.testing.assert_allclose(g, octile, atol=1e-12)
    wall = np.ones((5, 5), bool)
    wall[0:4, 2] = False  # a wall with a gap in the last row
    g = geodesic_distance(wall, (0, 0), 1.0)
    assert np.isinf(g[0, 2]) and np.isinf(g[3, 2])
    # (0, 0) -> (4, 2) -> (0, 4): a diagonal, down 3 beside the wall, into the gap (the
    # diagonal past the wall's end would cut its corner), and back up the other side
    np.testing.assert_allclose(g[4, 2], 4 + np.sqrt(2.0))
    np.testing.assert_allclose(g[0, 4], 2 * (4 + np.sqrt(2.0)))
    assert np.all(np.isinf(geodesic_distance(wall, (0, 2), 1.0)))  # starting in the wall


def test_coverage_time_bound_of_a_corridor_from_one_end_and_from_both():
    """A 20 m x 1 m corridor: from one end at 0.1 m/s with a 2.5 m range (grown by a cell
    diagonal, 7 cm) the cell x m along it is first seen once the robot made x - 2.57 m, charged
    at 1 / 1.0275 of its length (the 16-connected grid's most over a straight line), so 95 %
    of it (the cell at 18.975 m) at (18.95 - 2.57) / 1.0275 / 0.1 = 159.4 s; a second robot at
    the other end halves the distance; twice the speed halves the time; all of it at the far
    cell's; a sensor 0.3 m off the centre sees 0.3 m farther."""
    from hexdrake.evaluation.exploration import GRID_OVER_EUCLIDEAN, coverage_time_bound

    res, k = 0.05, GRID_OVER_EUCLIDEAN[16]
    reach = np.ones((400, 20), bool)
    one = [((0.025, 0.5), reach, 0.1, 2.5)]
    both = one + [((19.975, 0.5), reach, 0.1, 2.5)]
    margin = 2.5 + np.sqrt(2.0) * res

    def t(x, r=margin, v=0.1):
        return (x - 0.025 - r) / k / v

    # (the disc holds whole cells: the robot's place is up to a cell nearer, 0.5 s later)
    assert coverage_time_bound(reach, res, (0, 0), one) == pytest.approx(t(18.975) + 0.4, abs=0.5)
    assert coverage_time_bound(reach, res, (0, 0), both) == pytest.approx(
        t(9.475 + 0.025) + 0.4, abs=0.5
    )
    fast = [((0.025, 0.5), reach, 0.2, 2.5)]
    assert coverage_time_bound(reach, res, (0, 0), fast) == pytest.approx(
        t(18.975, v=0.2) + 0.2, abs=0.3
    )
    assert coverage_time_bound(reach, res, (0, 0), one, 1.0) == pytest.approx(
        t(19.975) + 0.4, abs=0.5
    )
    offset = [((0.025, 0.5), reach, 0.1, 2.5, 0.3)]
    assert coverage_time_bound(reach, res, (0, 0), offset) == pytest.approx(
        t(18.975, margin + 0.3) + 0.4, abs=0.5
    )
    # a range past 60 cells takes the block minima: still a bound (never later than exact)
    far = [((0.025, 0.5), reach, 0.1, 6.0)]
    exact = t(18.975, 6.0 + np.sqrt(2.0) * res)
    assert exact - 2.5 <= coverage_time_bound(reach, res, (0, 0), far) <= exact + 0.5
    with pytest.raises(ValueError, match="top speed"):
        coverage_time_bound(reach, res, (0, 0), [((0.025, 0.5), reach, 0.0, 2.5)])
    with pytest.raises(ValueError, match="sensor range"):
        coverage_time_bound(reach, res, (0, 0), [((0.025, 0.5), reach, 0.1, -1.0)])


def test_geodesic_distance_with_knight_moves_and_its_most_over_the_straight_line():
    """16-connected: to (i, j) with i >= 2 j, i - 2 j steps and j knight's moves; the path over
    an open grid is never shorter than the straight line and at most GRID_OVER_EUCLIDEAN[16]
    longer (the 8-connected one at most [8])."""
    from hexdrake.evaluation.exploration import GRID_OVER_EUCLIDEAN, geodesic_distance

    open_ = np.ones((70, 90), bool)
    g = geodesic_distance(open_, (0, 0), 0.5, 16)
    i, j = 40, 13
    assert g[i, j] == pytest.approx(0.5 * ((i - 2 * j) + np.sqrt(5.0) * j))
    ii, jj = np.mgrid[0:70, 0:90]
    e = 0.5 * np.hypot(ii, jj)
    for conn in (8, 16):
        g = geodesic_distance(open_, (0, 0), 0.5, conn)
        ratio = g[e > 0] / e[e > 0]
        assert ratio.min() >= 1.0 - 1e-12
        assert ratio.max() <= GRID_OVER_EUCLIDEAN[conn] + 1e-12
        assert ratio.max() >= GRID_OVER_EUCLIDEAN[conn] - 0.005  # and that is how far it goes
    # a knight's move needs the cells its line crosses: a wall beside the start blocks it
    wall = np.ones((3, 3), bool)
    wall[0, 1] = False
    g = geodesic_distance(wall, (0, 0), 1.0, 16)
    assert g[1, 2] == pytest.approx(3.0)  # down, then along: no diagonal past the wall either
    assert geodesic_distance(np.ones((3, 3), bool), (0, 0), 1.0, 16)[1, 2] == pytest.approx(
        np.sqrt(5.0)
    )
    # from the middle every knight's move is there (each of the eight)
    g = geodesic_distance(np.ones((7, 7), bool), (3, 3), 1.0, 16)
    for di, dj in ((1, 2), (2, 1), (1, -2), (2, -1), (-1, 2), (-2, 1), (-1, -2), (-2, -1)):
        assert g[3 + di, 3 + dj] == pytest.approx(np.sqrt(5.0))
    # (2, 2) -> (3, 4) crosses (2, 3) and (3, 3): with (3, 3) out, along the row and down
    m = np.ones((5, 5), bool)
    m[3, 3] = False
    assert geodesic_distance(m, (2, 2), 1.0, 16)[3, 4] == pytest.approx(3.0)
    with pytest.raises(ValueError, match="connectivity"):
        geodesic_distance(open_, (0, 0), 0.5, 4)


def test_coverage_time_bound_is_never_later_than_driving_straight_in_the_open():
    """In an open field every cell can be seen once the robot drove straight to within its
    range of it: the bound for any share is no later than that share of the straight-line
    times (brute force; the 8-connected grid would charge up to 8 % more at 22.5 deg)."""
    from hexdrake.evaluation.exploration import coverage_time_bound

    res, v, rng = 0.1, 0.5, 1.0
    reach = np.ones((120, 90), bool)
    start = (3.05, 2.05)  # a cell centre
    ii, jj = np.mgrid[0:120, 0:90]
    d = np.hypot((ii + 0.5) * res - start[0], (jj + 0.5) * res - start[1])
    straight = np.maximum(d - rng, 0.0) / v
    for f in (0.3, 0.5, 0.8, 0.95, 1.0):
        b = coverage_time_bound(reach, res, (0, 0), [(start, reach, v, rng)], f)
        assert b <= np.quantile(straight, f, method="inverted_cdf") + 1e-9
        assert b >= 0.9 * np.quantile(straight, f, method="inverted_cdf")


def test_coverage_time_bound_is_the_k_th_time_and_walks_a_start_off_its_reach_in():
    """A 10 x 1 corridor of 1 m cells, range 0 (grown by a cell diagonal: the next cell), from
    the first cell's centre: cell c is seen at (c - 1) / 1.0275 s; 95 % of 10 cells is all 10,
    so the last one's 8 / 1.0275 s, not an interpolation between the 9th and the 10th. A start
    1.5 m outside the reach walks in first; one off its cell's centre is that much nearer."""
    from hexdrake.evaluation.exploration import GRID_OVER_EUCLIDEAN, coverage_time_bound

    reach = np.ones((10, 1), bool)
    k = GRID_OVER_EUCLIDEAN[16]
    assert coverage_time_bound(reach, 1.0, (0, 0), [((0.5, 0.5), reach, 1.0, 0.0)]) == (
        pytest.approx(8.0 / k)
    )
    big = np.zeros((12, 1), bool)
    big[2:, 0] = True  # the start's cell and the one after it are off the reach
    b = coverage_time_bound(big, 1.0, (0, 0), [((0.5, 0.5), big, 1.0, 0.0)])
    lead = 2.0 - 1.0 / np.sqrt(2.0)  # to the first reached cell's centre, less half a diagonal
    assert b == pytest.approx(lead + 8.0 / k)
    off = coverage_time_bound(reach, 1.0, (0, 0), [((0.8, 0.5), reach, 1.0, 0.0)])
    assert off == pytest.approx(8.0 / k - 0.3)


def test_disc_min_past_60_cells_never_exceeds_the_exact_disc_minimum():
    from scipy import ndimage

    from hexdrake.evaluation.exploration import _disc_min

    rng = np.random.default_rng(4)
    v = rng.uniform(0.0, 100.0, (160, 150))
    for r in (20.0, 70.0, 130.0):
        k = int(np.ceil(r))
        yy, xx = np.mgrid[-k : k + 1, -k : k + 1]
        exact = ndimage.minimum_filter(v, footprint=xx * xx + yy * yy <= r * r + 1e-9,
                                       mode="constant", cval=np.inf)  # fmt: skip
        got = _disc_min(v, r)
        assert np.all(got <= exact)
        if r <= 60:
            np.testing.assert_array_equal(got, exact)
        else:
            assert np.mean(got < exact) < 0.9  # a bound, not the field's minimum everywhere
