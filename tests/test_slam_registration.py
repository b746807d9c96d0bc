"""Registration of the SLAM back end (hexdrake.slam.registration) on hand-built scenes with known
answers: ours and small_gicp's."""

import numpy as np
import pytest

from hexdrake.localization.params import LoopClosureParams
from hexdrake.slam.registration import (
    LazyNormals,
    RegistrationJob,
    apply_delta,
    estimate_normals,
    icp_small_gicp,
    icp_yaw_xyz,
    register,
    voxel_downsample,
)

RNG = np.random.default_rng(3)


def _plane(origin, u, v, nu, nv, step=0.02):
    a = np.arange(nu) * step
    b = np.arange(nv) * step
    A, B = np.meshgrid(a, b, indexing="ij")
    return np.asarray(origin) + A.reshape(-1, 1) * np.asarray(u) + B.reshape(-1, 1) * np.asarray(v)


def _box(x, y, sx, sy, h, step=0.02):
    """The four sides and the top of a box standing on z = 0 (surface samples)."""
    ex, ey, ez = np.eye(3)
    nx, ny, nz = int(sx / step), int(sy / step), int(h / step)
    return np.vstack([
        _plane([x, y, 0], ex, ez, nx, nz), _plane([x, y + sy, 0], ex, ez, nx, nz),
        _plane([x, y, 0], ey, ez, ny, nz), _plane([x + sx, y, 0], ey, ez, ny, nz),
        _plane([x, y, h], ex, ey, nx, ny),
    ])  # fmt: skip


def room():
    """A 3 x 3 m floor, two perpendicular walls and two boxes: every direction is pinned."""
    ex, ey, ez = np.eye(3)
    return np.vstack([
        _plane([0, 0, 0], ex, ey, 150, 150, 0.02),
        _plane([0, 3, 0], ex, ez, 150, 25), _plane([3, 0, 0], ey, ez, 150, 25),
        _box(1.0, 1.8, 0.4, 0.3, 0.25), _box(2.2, 0.8, 0.3, 0.5, 0.15),
    ])  # fmt: skip


def corridor():
    """Floor and two parallel walls along x, nothing across: x is unobservable."""
    ex, ey, ez = np.eye(3)
    return np.vstack([
        _plane([0, 0, 0], ex, ey, 200, 50, 0.02),
        _plane([0, 0, 0], ex, ez, 200, 25), _plane([0, 1.0, 0], ex, ez, 200, 25),
    ])  # fmt: skip


def test_normals_are_the_planes_and_agree_with_numpys_eigh():
    from scipy.spatial import cKDTree

    ex, ey, ez = np.eye(3)
    tilted = np.array([0.0, np.sin(0.3), np.cos(0.3)])  # a slope of 0.3 rad about x
    floor = _plane([0, 0, 0], ex, ey, 40, 40)
    slope = _plane([2, 0, 0], ex, np.cross(tilted, ex), 40, 40)
    wall = _plane([0, 3, 0], ex, ez, 40, 20)
    line = np.c_[np.linspace(5, 6, 50), RNG.normal(0, 2e-3, (50, 2))]  # a cable, a rail's edge
    clutter = RNG.uniform(8, 9, (400, 3))
    pts = np.vstack([floor, slope, wall, line, clutter]) + RNG.normal(0, 1e-4, (1, 3))
    n, planar = estimate_normals(pts, cKDTree(pts), 10)
    parts = np.cumsum([0, len(floor), len(slope), len(wall), len(line), len(clutter)])
    for (a, b), want in zip(zip(parts[:3], parts[1:4], strict=True), (ez, tilted, ey), strict=True):
        assert planar[a:b].all()
        np.testing.assert_allclose(np.abs(n[a:b] @ want), 1.0, atol=1e-9)
    assert not planar[parts[3] : parts[4]].any()  # a line has no plane
    # brute force: the same neighbourhoods' covariance through numpy's eigh
    _, idx = cKDTree(pts).query(pts, k=10)
    d = pts[idx] - pts[idx].mean(axis=1, keepdims=True)
    w, v = np.linalg.eigh(np.einsum("nki,nkj->nij", d, d) / 10)
    want_planar = w[:, 0] < 0.1 * np.maximum(w[:, 1], 1e-12)
    sure = (np.abs(w[:, 0] / np.maximum(w[:, 1], 1e-300) - 0.1) > 1e-6) & (w[:, 1] > 1e-12)
    np.testing.assert_array_equal(planar[sure], want_planar[sure])
    both = planar & want_planar & (w[:, 1] > 1e-12)
    assert both.sum() > 3000
    np.testing.assert_allclose(np.abs(np.sum(n[both] * v[both, :, 0], axis=1)), 1.0, atol=1e-7)
    assert not planar[parts[4] :].all()  # clutter is mostly not planar
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)


def test_lazy_normals_are_the_eager_ones_and_only_where_asked():
    from scipy.spatial import cKDTree

    pts = room()[::3] + RNG.normal(0, 2e-3, (1, 3))
    tree = cKDTree(pts)
    n_all, planar_all = estimate_normals(pts, tree, 10)
    lazy = LazyNormals(pts, tree, 10)
    seen = np.zeros(len(pts), bool)
    for _ in range(4):  # repeated and overlapping requests, in any order
        j = RNG.integers(0, len(pts), 500)
        n, planar = lazy.take(j)
        seen[j] = True
        np.testing.assert_array_equal(n, n_all[j])  # bit for bit
        np.testing.assert_array_equal(planar, planar_all[j])
        assert lazy.computed == seen.sum() < len(pts)
    n, planar = lazy.take(np.zeros(0, dtype=np.int64))
    assert n.shape == (0, 3) and planar.shape == (0,)


def test_a_registration_computes_the_normals_of_the_target_points_it_reaches_only():
    """A target much larger than what the source overlaps: the fit is the same and most normals
    are never computed (a LIDAR submap's target: 25-50 k points, a few thousand reached)."""
    p = LoopClosureParams()
    tgt = room()
    far = tgt + [20.0, 0.0, 0.0]  # the same room again, out of the source's reach
    src = apply_delta(tgt[::7], [0.02, 0.05, -0.03, 0.01], [1.5, 1.5])
    near_fit = icp_yaw_xyz(src, tgt, [1.5, 1.5], p)
    job = RegistrationJob(src, np.vstack([tgt, far]), [1.5, 1.5], p)
    while not job.step():
        pass
    assert job.result.ok and near_fit.ok
    np.testing.assert_allclose(job.result.delta, near_fit.delta, atol=1e-12)
    assert job._cache.computed < len(tgt)  # not even all of the near room


def test_voxel_downsample_keeps_the_highest_real_point_per_voxel():
    pts = np.array([[0.01, 0.01, 0.00], [0.02, 0.02, 0.03], [0.04, 0.01, 0.01], [np.nan, 0, 0]])
    out = voxel_downsample(pts, 0.025)
    # voxels: [0, 0.025)^3 holds the first point only (z = 0.03 is in the next voxel up)
    assert len(out) == 3 and np.all(np.isfinite(out))
    assert {tuple(p) for p in out} == {tuple(p) for p in pts[:3]}
    col = np.array([[0.01, 0.01, 0.001], [0.012, 0.013, 0.02], [0.02, 0.02, 0.01]])
    assert np.allclose(voxel_downsample(col, 0.025), [[0.012, 0.013, 0.02]])
    with pytest.raises(ValueError, match="voxel"):
        voxel_downsample(pts, 0.0)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        voxel_downsample(np.zeros((4, 2)), 0.1)
    assert voxel_downsample(np.zeros((0, 3)), 0.1).shape == (0, 3)


@pytest.mark.parametrize("delta", [[0.03, 0.12, -0.08, 0.02], [-0.02, -0.05, 0.15, -0.01]])
def test_icp_recovers_a_known_shift_in_a_room(delta):
    target = room()
    pivot = np.array([1.5, 1.5])
    # the source is the scene displaced by the inverse: ICP must find `delta`
    src = target[RNG.choice(len(target), 4000, replace=False)]
    inv = _inverse(np.asarray(delta), pivot)
    src = apply_delta(src, inv, pivot) + RNG.normal(0, 0.002, (len(src), 3))
    res = icp_yaw_xyz(src, target, pivot, LoopClosureParams())
    assert res.ok, res.reason
    assert np.allclose(res.delta, delta, atol=[0.002, 0.005, 0.005, 0.003])
    assert np.all(res.support >= LoopClosureParams().min_support) and np.all(res.basin)
    assert res.rms < 0.005


def _inverse(delta, pivot):
    """delta^-1 about the same pivot: R^T (p - c - t) + c."""
    c, s = np.cos(delta[0]), np.sin(delta[0])
    R = np.array([[c, s], [-s, c]])  # R^T
    t = -(R @ delta[1:3])
    return np.r_[-delta[0], t, -delta[3]]


def test_icp_leaves_a_corridors_axis_unconstrained():
    target = corridor()
    pivot = np.array([2.0, 0.5])
    src = target[RNG.choice(len(target), 4000, replace=False)]
    src = apply_delta(src, [0.0, 0.0, 0.04, 0.01], pivot)  # a sideways and a vertical offset
    p = LoopClosureParams()
    res = icp_yaw_xyz(src, target, pivot, p)
    assert res.ok, res.reason
    informed = (res.support >= p.min_support) & np.r_[res.basin, True]
    along = np.argmax(np.abs(res.axes[1, 1:3])) + 1  # the principal axis closest to x
    assert not informed[along]  # no face across the corridor: x says nothing
    across = 3 - along
    assert informed[across] and informed[3]
    assert res.axes[:, across] @ res.delta == pytest.approx(
        res.axes[:, across] @ np.array([0, 0, -0.04, -0.01]), abs=0.005
    )
    assert res.delta[3] == pytest.approx(-0.01, abs=0.003)


def test_icp_refuses_too_few_points_and_unrelated_clouds():
    p = LoopClosureParams()
    res = icp_yaw_xyz(room()[:50], room(), [1, 1], p)
    assert not res.ok and "too few" in res.reason
    far = room() + [10.0, 0.0, 0.0]  # nothing within the correspondence distance
    res = icp_yaw_xyz(room()[::10], far, [1, 1], p)
    assert not res.ok


@pytest.mark.parametrize("delta", [[0.03, 0.12, -0.08, 0.02], [-0.02, -0.05, 0.15, -0.01]])
def test_small_gicp_recovers_the_same_shift_in_a_room(delta):
    target = room()
    pivot = np.array([1.5, 1.5])
    src = target[RNG.choice(len(target), 4000, replace=False)]
    src = apply_delta(src, _inverse(np.asarray(delta), pivot), pivot)
    src = src + RNG.normal(0, 0.002, (len(src), 3))
    res = icp_small_gicp(src, target, pivot, LoopClosureParams())
    assert res.ok, res.reason
    assert np.allclose(res.delta, delta, atol=[0.002, 0.005, 0.005, 0.003])
    assert np.all(res.support >= LoopClosureParams().min_support) and res.rms < 0.005
    same = register(src, target, pivot, LoopClosureParams(registration="small_gicp"))
    assert np.allclose(same.delta, res.delta)
    with pytest.raises(ValueError, match="ours or small_gicp"):
        register(src, target, pivot, LoopClosureParams(registration="ndt"))


def test_registration_spread_over_steps_equals_the_one_call():
    """RegistrationJob does icp_yaw_xyz in bounded pieces: the same delta, support and basin
    after its steps (one k-d tree, four stages, three basin directions), and a deep copy made
    half-way goes on to the same answer."""
    import copy

    from hexdrake.slam.registration import RegistrationJob

    target = room()
    pivot = np.array([1.5, 1.5])
    src = target[np.random.default_rng(5).choice(len(target), 3000, replace=False)]
    src = apply_delta(src, _inverse(np.array([0.02, 0.08, -0.05, 0.01]), pivot), pivot)
    p = LoopClosureParams()
    ref = icp_yaw_xyz(src, target, pivot, p)
    job = RegistrationJob(src, target, pivot, p)
    steps = 0
    twin = None
    while not job.step():
        steps += 1
        if steps == 3:
            twin = copy.deepcopy(job)
    assert steps + 1 == 1 + len(p.icp_distances) + 3
    for j in (job, twin):
        while not j.step():
            pass
        assert j.result.ok and np.allclose(j.result.delta, ref.delta, atol=1e-12)
        assert np.allclose(j.result.support, ref.support) and np.array_equal(
            j.result.basin, ref.basin
        )
    few = RegistrationJob(src[:10], target, pivot, p)
    assert few.step() and not few.result.ok and "too few" in few.result.reason


def test_near_points_keeps_every_target_point_a_source_point_can_reach():
    """Brute force: every target point within the margin of a source point is kept, and none
    farther than the cube neighbourhood allows (2 sqrt(3) margins)."""
    from scipy.spatial import cKDTree

    from hexdrake.slam.registration import near_points

    rng = np.random.default_rng(3)
    target = rng.uniform(-3.0, 3.0, (20000, 3))
    source = rng.uniform(0.0, 1.0, (300, 3)) + [0.5, -1.0, 0.0]
    margin = 0.15
    kept = near_points(target, source, margin)
    d_all, _ = cKDTree(source).query(target)
    d_kept, _ = cKDTree(source).query(kept)
    assert {tuple(p) for p in target[d_all <= margin]} <= {tuple(p) for p in kept}
    assert d_kept.max() <= 2 * np.sqrt(3) * margin
    assert len(kept) < 0.2 * len(target)  # the crop is the point of it
    assert len(near_points(target, source[:0], margin)) == 0
    with pytest.raises(ValueError, match="margin"):
        near_points(target, source, 0.0)


def test_the_pipelines_warmup_compiles_the_normals_kernel_for_read_only_targets():
    # a RegistrationJob's target is read-only, a signature of its own for numba: compiled (or
    # loaded from the cache) by the warm-up, not inside the first map update that registers.
    # In a fresh interpreter: this file's other tests compile both signatures.
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from hexdrake.mapping import MapParams\n"
        "from hexdrake.slam.pipeline import MappingPipeline\n"
        "from hexdrake.slam.registration import _pca_normals\n"
        "MappingPipeline(MapParams(), np.eye(4), None, None).warmup()\n"
        "print(sorted({sig[0].mutable for sig in _pca_normals.signatures}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[False, True]"
