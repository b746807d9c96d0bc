"""Loop closure (hexdrake.localization.loop_closure) on hand-built scenes with known answers."""

import numpy as np
import pytest

from hexdrake.localization.loop_closure import (
    LoopClosure,
    PoseGraph,
    apply_delta,
    icp_yaw_xyz,
    voxel_downsample,
)
from hexdrake.localization.params import LoopClosureParams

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


def _chain(n, p=None):
    g = PoseGraph(p or LoopClosureParams())
    for i in range(n):
        g.add_node(float(i), [float(i), 0.0])
    return g


def test_pose_graph_spreads_a_closure_evenly_along_a_straight_chain():
    """Equal drift per metre, start anchored, one exact closure C_4 - C_0 = 0.1 m in y and no
    heading drift: the least-squares answer grows linearly along the chain (a Brownian bridge)."""
    g = _chain(5, LoopClosureParams(drift_yaw=1e-7))
    g.add_closure(4, 0, [4.0, 0.0], [0.0, 0.0, 0.1, 0.0], np.eye(4) * 1e-10)
    g.solve()
    assert np.allclose(g.C[:, 2], 0.1 * np.arange(5) / 4, atol=1e-6)
    assert np.allclose(g.C[:, [0, 1, 3]], 0.0, atol=1e-6)
    # with heading drift, part of a sideways error at the end of a straight leg is a turn along
    # it: the middle moves less than linearly, the end still meets the closure
    g = _chain(5)
    g.add_closure(4, 0, [4.0, 0.0], [0.0, 0.0, 0.1, 0.0], np.eye(4) * 1e-10)
    g.solve()
    assert g.C[4, 2] == pytest.approx(0.1, abs=1e-6) and g.C[4, 0] == pytest.approx(0.0, abs=1e-6)
    assert np.all(g.C[1:4, 2] < 0.1 * np.arange(1, 4) / 4) and np.all(np.diff(g.C[:, 2]) > 0)


def test_pose_graph_turn_about_a_pivot_is_one_rigid_motion():
    g = _chain(3)
    g.add_closure(2, 0, [2.0, 0.0], [0.02, 0.0, 0.0, 0.0], np.eye(4) * 1e-10)
    g.solve()
    T = g.transforms()
    for i in range(3):
        assert np.allclose(T[i], g.transform(i))
    # node i's correction seen about another point is the same motion of that point
    q = np.array([3.0, 1.0])
    Ci = g.at(1, q)
    moved = T[1] @ np.r_[q, 0.0, 1.0]
    assert np.allclose(moved[:2], q + Ci[1:3], atol=1e-12)
    # a loose direction (huge variance) is ignored: the graph stays at zero there
    g2 = _chain(3)
    g2.add_closure(2, 0, [2.0, 0.0], [0.0, 0.5, 0.0, 0.0], np.diag([1e-8, 1e6, 1e-8, 1e-8]))
    g2.solve()
    assert np.allclose(g2.C, 0.0, atol=1e-5)


def _camera_scans(scene, poses_true, X_BC, drift):
    """Clouds in the camera frame seen from each true body pose, and the drifting odometry."""
    out = []
    for X_WB, d in zip(poses_true, drift, strict=True):
        X_WC = X_WB @ X_BC
        p_C = (scene - X_WC[:3, 3]) @ X_WC[:3, :3]
        z = p_C[:, 2]
        vis = (z > 0.2) & (z < 3.0) & (np.abs(p_C[:, 0]) < 0.8 * z) & (np.abs(p_C[:, 1]) < 0.6 * z)
        odo = X_WB.copy()
        odo[:3, 3] += d
        out.append((p_C[vis], odo))
    return out


def _pose(x, y, yaw, z=0.25):
    c, s = np.cos(yaw), np.sin(yaw)
    X = np.eye(4)
    X[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    X[:3, 3] = [x, y, z]
    return X


def test_loop_closure_pulls_a_drifted_return_back_and_moves_the_old_scans_too():
    """Out along y and back to the start looking the same way; the odometry drifts 5 cm in x
    per metre. On the way back the closures must take most of the drift out of the poses
    (x is pinned only by the far wall and two box faces, a few % of the points)."""
    scene = room()
    # camera: optical axis along body +x, pitched 30 deg down, 0.35 m up
    R_BC = np.array([[0, -0.5, 0.866], [-1, 0, 0], [0, -0.866, -0.5]])
    X_BC = np.eye(4)
    X_BC[:3, :3] = R_BC
    X_BC[:3, 3] = [0.08, 0, 0.1]
    ys = np.r_[np.arange(0.4, 2.2, 0.1), np.arange(2.2, 0.35, -0.1)]
    poses = [_pose(0.4, y, 0.0) for y in ys]
    path = np.r_[0, np.cumsum(np.abs(np.diff(ys)))]
    drift = [np.array([0.05 * s_, 0.0, 0.0]) for s_ in path]
    p = LoopClosureParams(min_age=2.0, attempt_period_s=0.0)
    lc = LoopClosure(p, X_BC)
    closed = False
    for k, (p_C, odo) in enumerate(_camera_scans(scene, poses, X_BC, drift)):
        lc.add_scan(float(k), odo, p_C)
        closed |= lc.try_close(float(k))
    assert lc.accepted >= 1 and closed
    err_odo = np.linalg.norm(np.array(drift)[:, :2], axis=1)
    P = lc.scan_poses()
    err = np.linalg.norm(P[:, :2, 3] - np.array(poses)[:, :2, 3], axis=1)
    back = path > 2.0  # the return leg, where the start area is in view again
    assert err_odo[-1] > 0.15 and err[-1] < 0.5 * err_odo[-1]
    assert err[back].mean() < 0.4 * err_odo[back].mean()
    final = P[-1]
    # the correction output applies to the odometry pose
    assert np.allclose(lc.correction() @ lc.scans[-1].X_WB_odom, final)


def test_loop_closure_never_closes_without_an_earlier_visit():
    lc = LoopClosure(LoopClosureParams(attempt_period_s=0.0), np.eye(4))
    for k in range(30):  # a straight line: nothing is seen twice
        lc.add_scan(float(k), _pose(0.1 * k, 0.0, 0.0), room()[::50] + [0.1 * k, 0, 0])
        assert not lc.try_close(float(k))
    assert lc.accepted == 0
    with pytest.raises(ValueError, match="4x4"):
        lc.add_scan(31.0, np.full((4, 4), np.nan), room()[:10])
