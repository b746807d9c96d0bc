"""Insertion into the elevation map: filtering, highest point per cell, eq. (22)-(23) fusion with
the ERRATA 3 noise model, unknown cells and bad inputs."""

import numpy as np
import pytest

from hexdrake.mapping import CellClass, ElevationMap, MapParams
from hexdrake.mapping.fusion import fuse, height_sigma, highest_per_cell, place_cloud

P = MapParams(resolution=0.1, body_radius=0.0)
DOWN = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # camera looking straight down


def sigma(depth, p=P):
    return p.noise_a + p.noise_b * (depth - p.noise_c) ** 2 + p.noise_lateral * depth


def cell(m, x, y):
    L = m.dense(x - 0.01, y - 0.01, x + 0.01, y + 0.01)
    assert L.shape == (1, 1)
    return L.elevation[0, 0], L.variance[0, 0], L.cell_class[0, 0]


def test_noise_model_is_errata_3():
    d = np.array([0.3515, 1.0, 2.5])
    expect = 0.000611 + 0.003587 * (d - 0.3515) ** 2 + 0.01576 * d
    np.testing.assert_allclose(height_sigma(d, 0.000611, 0.003587, 0.3515, 0.01576), expect)


def test_fuse_closed_form_and_unknown_prior():
    h, v = fuse(np.array([np.nan, 1.0]), np.array([np.inf, 0.04]), np.array([2.0, 2.0]), 0.01)
    np.testing.assert_allclose(h, [2.0, (0.01 * 1.0 + 0.04 * 2.0) / 0.05])  # eq. (22)
    np.testing.assert_allclose(v, [0.01, 0.01 * 0.04 / 0.05])  # eq. (23)


def test_conflict_gate_keeps_the_better_view():
    far, near = 0.074**2, 0.017**2  # D435 height variance at about 3 m and 1 m
    # a far view put a wall's top (0.5 m) in the cell; a near view sees the ground: not averaged,
    # the near view wins
    h, v = fuse(np.array([0.5]), np.array([far]), np.array([0.0]), np.array([near]), 3.0)
    assert h[0] == 0.0 and v[0] == near
    # the other order: the far reading is not averaged into the near one
    h, v = fuse(np.array([0.0]), np.array([near]), np.array([0.5]), np.array([far]), 3.0)
    assert h[0] == 0.0 and v[0] == near
    # inside the gate (and with the gate off) it is eq. (22)-(23)
    for gate in (3.0, 0.0):
        h, v = fuse(np.array([0.0]), np.array([near]), np.array([0.05]), np.array([far]), gate)
        assert h[0] == pytest.approx(0.05 * near / (near + far))
        assert v[0] == pytest.approx(near * far / (near + far))
    h, v = fuse(np.array([0.5]), np.array([far]), np.array([0.0]), np.array([near]), 0.0)
    assert 0.0 < h[0] < 0.5  # the thesis's rule averages the two
    # unknown priors still take the measurement
    h, v = fuse(np.array([np.nan]), np.array([np.inf]), np.array([0.3]), np.array([near]), 3.0)
    assert h[0] == 0.3 and v[0] == near


@pytest.mark.parametrize("with_rotation", [True, False])
def test_repeated_measurements_match_inverse_variance_mean(with_rotation):
    m = ElevationMap(P)
    rng = np.random.default_rng(1)
    zs, ws = [], []
    for k in range(6):
        o = np.array([0.0, 0.0, 1.0 + 0.3 * k])
        z = 0.05 * rng.standard_normal()
        p = np.array([[0.55, 0.25, z]])
        m.insert(p, o, DOWN if with_rotation else None)
        depth = (o[2] - z) if with_rotation else np.linalg.norm(p[0] - o)
        zs.append(z)
        ws.append(1.0 / sigma(depth) ** 2)
    h, var, _ = cell(m, 0.55, 0.25)
    zs, ws = np.array(zs), np.array(ws)
    assert h == pytest.approx((ws * zs).sum() / ws.sum(), rel=1e-5, abs=1e-7)
    assert var == pytest.approx(1.0 / ws.sum(), rel=1e-5)


def test_highest_point_per_cell_against_brute_force():
    rng = np.random.default_rng(2)
    pts = np.column_stack([rng.uniform(-1, 1, (4000, 2)), rng.uniform(0, 0.3, 4000)])
    m = ElevationMap(P)
    m.insert(pts, [0.0, 0.0, 1.5], DOWN)
    L = m.dense(-1.0, -1.0, 1.0, 1.0)
    ij = np.floor(pts[:, :2] / 0.1).astype(int) + 10
    best = np.full((20, 20), np.nan)
    for (i, j), z in zip(ij, pts[:, 2], strict=True):
        best[i, j] = z if np.isnan(best[i, j]) else max(best[i, j], z)
    np.testing.assert_allclose(L.elevation, best, rtol=1e-6)
    assert np.array_equal(np.isfinite(L.variance), np.isfinite(best))


def test_unknown_cells_stay_unknown_and_lattice_is_anchored():
    m = ElevationMap(P)
    m.insert(np.array([[0.33, 0.47, 0.1]]), [0.0, 0.0, 1.0])
    m.process([0.0, 0.0])
    L = m.dense(0.0, 0.0, 1.0, 1.0)
    assert np.allclose(L.origin, [0.0, 0.0])
    measured = np.zeros(L.shape, bool)
    measured[3, 4] = True
    assert np.all(np.isnan(L.elevation[~measured]))
    assert np.all(np.isinf(L.variance[~measured]))
    assert np.all(L.cell_class[~measured] == CellClass.UNKNOWN)
    assert L.elevation[3, 4] == pytest.approx(0.1)
    # origins of dense windows are multiples of the resolution
    L2 = m.dense(0.234, -0.151, 0.5, 0.2)
    np.testing.assert_allclose(L2.origin, [0.2, -0.2])


def test_filters_non_finite_far_and_body_points():
    m = ElevationMap(MapParams(resolution=0.1, sensor_range=2.0, body_radius=0.3))
    o = np.array([0.0, 0.0, 0.5])
    pts = np.array(
        [
            [np.nan, 0.5, 0.0],
            [0.55, np.inf, 0.0],
            [2.5, 0.05, 0.0],  # beyond the 2 m range
            [0.05, 0.05, 0.4],  # on the body: within 0.3 m and above 0.5 - 0.25
            [0.05, 0.15, 0.0],  # ground under the robot: kept
            [1.05, 1.05, 0.1],  # kept
        ]
    )
    assert m.insert(pts, o) == 2
    L = m.dense(-1.0, -1.0, 3.0, 2.0)
    assert np.isfinite(L.elevation).sum() == 2
    assert np.all(np.isfinite(L.elevation) == np.isfinite(L.variance))
    assert cell(m, 0.05, 0.15)[0] == pytest.approx(0.0)
    assert cell(m, 1.05, 1.05)[0] == pytest.approx(0.1)


def test_all_nan_and_empty_clouds_are_no_ops():
    m = ElevationMap(P)
    before = m.memory_bytes()
    assert m.insert(np.zeros((0, 3)), [0, 0, 1]) == 0
    assert m.insert(np.full((10, 3), np.nan), [0, 0, 1]) == 0
    assert m.tile_count == 0 and m.memory_bytes() == before


def test_float32_and_transposed_clouds():
    pts = np.array([[0.15, 0.25, 0.2], [0.35, 0.25, 0.1]], dtype=np.float32)
    m = ElevationMap(P)
    m.insert(np.asfortranarray(pts), [0, 0, 1])
    assert cell(m, 0.15, 0.25)[0] == pytest.approx(0.2)


@pytest.mark.parametrize(
    "points, origin, R, match",
    [
        (np.zeros((5, 2)), [0, 0, 1], None, r"\(N, 3\)"),
        (np.zeros(3), [0, 0, 1], None, r"\(N, 3\)"),
        (np.zeros((2, 3, 1)), [0, 0, 1], None, r"\(N, 3\)"),
        (np.array([["a", "b", "c"]]), [0, 0, 1], None, "numeric"),
        (np.zeros((5, 3)), [0, 0], None, r"sensor_origin_W.*\(3,\)"),
        (np.zeros((5, 3)), [0, np.nan, 1], None, "finite"),
        (np.zeros((5, 3)), [0, 0, 1], np.eye(2), r"\(3, 3\)"),
        (np.zeros((5, 3)), [0, 0, 1], 2 * np.eye(3), "rotation"),
    ],
)
def test_bad_insert_inputs(points, origin, R, match):
    with pytest.raises(ValueError, match=match):
        ElevationMap(P).insert(points, origin, R)


@pytest.mark.parametrize(
    "field, value", [("resolution", 0.0), ("c_min", 0), ("sensor_range", float("nan"))]
)
def test_bad_params_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"MapParams.{field}"):
        ElevationMap(MapParams(**{field: value}))


def test_sparse_cloud_over_a_huge_extent_takes_the_sorting_path():
    from hexdrake.mapping.fusion import highest_per_cell

    rng = np.random.default_rng(7)
    cells = rng.integers(-5000, 5000, size=(300, 2))
    cells = np.repeat(cells, 3, axis=0)  # three points per cell, the highest must win
    z = rng.uniform(0, 1, len(cells))
    pts = np.column_stack([(cells + 0.5) * 0.1, z])
    i, j, zz, _, n = highest_per_cell(pts, np.zeros(3), 0.1, 1e4)
    assert n == len(pts)
    ref = {}
    for (a, b), h in zip(cells.tolist(), z, strict=True):
        ref[(a, b)] = max(ref.get((a, b), -1.0), h)
    keys = sorted(ref)
    assert list(zip(i.tolist(), j.tolist(), strict=True)) == keys
    np.testing.assert_allclose(zz, [ref[k] for k in keys])


def test_depth_back_projection_and_rows_by_hand():
    from hexdrake.mapping.depth import depth_to_points_C

    depth = np.array([[1.0, 0.0, 2.0, np.nan], [np.inf, 3.0, 0.1, 9.0], [4.0, 1.5, 1.0, 2.0]])
    p, rows = depth_to_points_C(depth, 100.0, 50.0, 1.5, 1.0, min_depth=0.2, max_depth=5.0,
                                return_rows=True)  # fmt: skip
    # kept (row, col): (0,0) 1, (0,2) 2, (1,1) 3, (2,0) 4, (2,1) 1.5, (2,2) 1, (2,3) 2
    np.testing.assert_array_equal(rows, [0, 0, 1, 2, 2, 2, 2])
    np.testing.assert_allclose(p[1], [(2 - 1.5) * 2.0 / 100, (0 - 1.0) * 2.0 / 50, 2.0])
    np.testing.assert_allclose(p[2], [(1 - 1.5) * 3.0 / 100, 0.0, 3.0])
    p2, rows2 = depth_to_points_C(depth, 100.0, 50.0, 1.5, 1.0, stride=2, return_rows=True)
    np.testing.assert_array_equal(rows2, [0, 0, 2, 2])  # rows 0 and 2, columns 0 and 2
    assert np.array_equal(p2, depth_to_points_C(depth, 100.0, 50.0, 1.5, 1.0, stride=2))


@pytest.mark.timeout(30)
def test_fuse_unknown_when_either_height_or_variance_is_missing():
    # a prior with a height but no variance, or a variance but no height, is no prior at all
    h, v = fuse(np.array([1.0, np.nan]), np.array([np.inf, 0.04]), np.array([2.0, 2.0]), 0.01)
    np.testing.assert_array_equal(h, [2.0, 2.0])
    np.testing.assert_array_equal(v, [0.01, 0.01])


@pytest.mark.timeout(30)
def test_conflict_gate_threshold_is_gate_combined_sigmas():
    """|z - h| > gate * sqrt(var_z + var_h): with gate 3, var_h = 0.01, var_z = 0.005 the
    threshold is 3 sqrt(0.015) = 0.367 m; 0.35 m off is averaged, 0.38 m off replaces the cell."""
    vp, vz, h0 = np.array([0.01]), np.array([0.005]), np.array([1.0])  # a cell at 1 m
    h, v = fuse(h0, vp, np.array([1.35]), vz, 3.0)
    assert h[0] == pytest.approx(1.0 + 0.35 * 0.01 / 0.015)
    assert v[0] == pytest.approx(0.01 * 0.005 / 0.015)
    h, v = fuse(h0, vp, np.array([1.38]), vz, 3.0)
    assert h[0] == 1.38 and v[0] == 0.005
    h, v = fuse(h0, vp, np.array([0.62]), vz, 3.0)  # below the cell alike
    assert h[0] == 0.62 and v[0] == 0.005
    # a gate of one combined sigma (0.122 m) is a gate too
    h, v = fuse(h0, vp, np.array([1.2]), vz, 1.0)
    assert h[0] == 1.2 and v[0] == 0.005


@pytest.mark.timeout(30)
@pytest.mark.parametrize("axis", [True, False])
def test_highest_per_cell_filters_and_depths_by_hand(axis):
    """Thesis 4.3 preprocessing on seven hand-placed points: sensor at (1, 2, 0.8), 1 m range,
    robot at (1.3, 2), body radius 0.3 m, body height 0.5 m (points above z = 0.3 inside it are
    the body); the highest point per 10 cm cell, its depth along the optical axis or the range."""
    p_WS = np.array([1.0, 2.0, 0.8])
    pts = np.array(
        [
            [1.25, 2.05, 0.1],  # 0 kept, cell (12, 20)
            [1.0, 2.95, 0.8],  # 1 kept: 0.95 m away along y, cell (10, 29)
            [1.0, 2.0, -0.3],  # 2 beyond the range along z only
            [1.0, 3.2, 0.8],  # 3 beyond the range along y only
            [1.35, 2.05, 0.5],  # 4 the body: 7 cm from the robot, above z = 0.3
            [1.0, 2.4, 0.5],  # 5 kept: 0.5 m from the robot, outside the body, cell (10, 24)
            [1.26, 2.04, 0.05],  # 6 kept but lower than point 0 in the same cell
        ]
    )
    u = np.array([0.48, 0.6, -0.64]) if axis else None
    i, j, z, d, n_kept, idx = highest_per_cell(
        pts, p_WS, 0.1, 1.0, optical_axis_W=u, p_WR=[1.3, 2.0], body_radius=0.3,
        body_height=0.5, return_index=True,
    )  # fmt: skip
    assert n_kept == 4
    np.testing.assert_array_equal(idx, [5, 1, 0])  # row-major order of the cells
    np.testing.assert_array_equal(i, [10, 10, 12])
    np.testing.assert_array_equal(j, [24, 29, 20])
    np.testing.assert_array_equal(z, pts[idx, 2])
    rel = pts[idx] - p_WS
    np.testing.assert_allclose(d, rel @ u if axis else np.linalg.norm(rel, axis=1), rtol=1e-12)
    # without a body (the default radius 0), point 4 is a measurement like the others
    assert highest_per_cell(pts, p_WS, 0.1, 1.0)[4] == 5
    empty = highest_per_cell(np.full((4, 3), np.nan), p_WS, 0.1, 1.0)
    assert [a.size for a in empty[:4]] == [0, 0, 0, 0] and empty[4] == 0


def test_a_placed_cloud_keeps_what_the_map_keeps():
    """place_cloud against numpy: the world points, and the mask of points within range and off
    the robot's body (the hand-built body point and far point are dropped)."""
    rng = np.random.default_rng(2)
    p_C = np.r_[rng.uniform(-2, 2, (500, 3)), [[0.0, 0.0, 5.0]]]
    X = np.eye(4)
    X[:3, :3] = DOWN
    X[:3, 3] = [1.0, 2.0, 0.4]
    p_W, keep = place_cloud(p_C, X, 3.0, [1.0, 2.0], 0.2, 0.25)
    np.testing.assert_allclose(p_W, p_C @ DOWN.T + X[:3, 3], atol=1e-12)
    body = (np.sum((p_W[:, :2] - [1.0, 2.0]) ** 2, axis=1) < 0.04) & (p_W[:, 2] > 0.15)
    assert np.array_equal(keep, (np.linalg.norm(p_C, axis=1) <= 3.0) & ~body)
    assert not keep[-1] and body.any() and not keep[body].any()
    leg = place_cloud(np.array([[0.05, 0.0, 0.1]]), X, 3.0, [1.0, 2.0], 0.2, 0.25)[1]
    assert leg.tolist() == [False]  # 0.1 m below a sensor 0.4 m up, 5 cm from the centre
