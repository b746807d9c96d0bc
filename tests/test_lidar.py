"""The rotating LMS151 (issue 12): exact ray casting against the heightfield (and a roof), beam
angles and ranges in a known box room, and deskewing a sweep taken while driving and turning."""

import math

import numpy as np
import pytest

from hexdrake.localization.lidar import (
    LidarParams,
    LidarSweep,
    interpolate_poses,
    simulate_scan,
    sweep_points_W,
)
from hexdrake.terrain.heightfield import Heightfield
from hexdrake.terrain.raycast import cast_rays

RES = 0.05
ROOM = (6.0, 4.0)  # m, inner size; walls one sample thick, 2 m high, floor at 0


def box_room(roof: float | None = None):
    ni, nj = int(ROOM[0] / RES) + 2, int(ROOM[1] / RES) + 2
    h = np.zeros((ni, nj))
    h[0, :] = h[-1, :] = h[:, 0] = h[:, -1] = 2.0
    hf = Heightfield(h, RES, origin=np.array([-RES, -RES]))  # inner room [0, 6] x [0, 4]
    ceiling = None if roof is None else np.full(h.shape, roof)
    return hf, ceiling


def pose(x, y, z, yaw) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    X = np.eye(4)
    X[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    X[:3, 3] = [x, y, z]
    return X


@pytest.mark.timeout(60)
def test_rays_hit_walls_floor_and_roof_where_the_geometry_says():
    hf, _ = box_room()
    o = np.array([[2.0, 1.5, 0.5]] * 5)
    th = math.radians(20.0)
    d = np.array(
        [
            [1, 0, 0],  # to the wall at x = 6
            [-1, 0, 0],  # to the wall at x = 0
            [0, 1, 0],  # to the wall at y = 4
            [math.cos(th), 0, -math.sin(th)],  # to the floor
            [0, 0, 1],  # up into the open sky
        ],
        dtype=float,
    )
    r = cast_rays(hf, o, d, 50.0)
    assert r[:4] == pytest.approx([4.0, 2.0, 2.5, 0.5 / math.sin(th)], abs=1e-9)
    assert np.isinf(r[4])
    assert np.isinf(cast_rays(hf, o[:1], d[:1], 3.0))[0]  # beyond max_range: no return
    hf, roof = box_room(roof=1.8)
    r = cast_rays(hf, o, d, 50.0, ceiling=roof)
    assert r[4] == pytest.approx(1.3, abs=1e-9)
    up = np.array([[math.cos(th), 0, math.sin(th)]])
    assert cast_rays(hf, o[:1], up, 50.0, ceiling=roof)[0] == pytest.approx(1.3 / math.sin(th))


@pytest.mark.timeout(60)
def test_a_level_scan_in_the_box_room_has_the_closed_form_ranges():
    p = LidarParams(range_sigma=0.0, systematic_error=0.0)
    a = p.beam_angles()
    assert a.size == 541 and a[0] == pytest.approx(-0.75 * math.pi) and a[-1] == -a[0]
    assert np.diff(a) == pytest.approx(np.radians(0.5))
    hf, _ = box_room()
    cx, cy, yaw = 2.0, 1.5, 0.3
    r = simulate_scan(p, lambda o, d, m: cast_rays(hf, o, d, m), pose(cx, cy, 0.4, yaw),
                      np.zeros(3), 0.0, 50.0)  # fmt: skip
    # a level beam at world angle b meets the nearest of the four walls
    b = a + yaw
    c, s = np.cos(b), np.sin(b)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (6 - cx) / c, np.where(c < 0, -cx / c, np.inf))
        ty = np.where(s > 0, (4 - cy) / s, np.where(s < 0, -cy / s, np.inf))
    assert r == pytest.approx(np.minimum(tx, ty), abs=1e-9)
    # servo at 90 deg: the scan plane is vertical; the beam at +90 deg looks up (sky), -90 down
    r = simulate_scan(p, lambda o, d, m: cast_rays(hf, o, d, m), pose(cx, cy, 0.4, yaw),
                      np.zeros(3), math.pi / 2, 50.0)  # fmt: skip
    assert np.isnan(r[np.argmin(abs(a - math.pi / 2))])
    assert np.isnan(r[np.argmin(abs(a + math.pi / 2))])  # 0.4 m: under min_range 0.5
    r = simulate_scan(p, lambda o, d, m: cast_rays(hf, o, d, m), pose(cx, cy, 0.8, yaw),
                      np.zeros(3), math.pi / 2, 50.0)  # fmt: skip
    assert r[np.argmin(abs(a + math.pi / 2))] == pytest.approx(0.8)
    # sensor_range caps the scan
    r = simulate_scan(p, lambda o, d, m: cast_rays(hf, o, d, m), pose(cx, cy, 0.4, yaw),
                      np.zeros(3), 0.0, 2.2)  # fmt: skip
    assert np.nanmax(r) <= 2.2 and np.isnan(r).any()


@pytest.mark.timeout(60)
def test_range_noise_has_the_datasheet_sigma():
    p = LidarParams()
    hf, _ = box_room()
    rng = np.random.default_rng(3)
    X = pose(2.0, 1.5, 0.4, 0.0)
    cast = lambda o, d, m: cast_rays(hf, o, d, m)  # noqa: E731
    exact = simulate_scan(LidarParams(range_sigma=0.0), cast, X, np.zeros(3), 0.0, 50.0)
    err = np.concatenate(
        [simulate_scan(p, cast, X, np.zeros(3), 0.0, 50.0, rng, 0.01) - exact for _ in range(20)]
    )
    assert np.mean(err) == pytest.approx(0.01, abs=0.002)
    assert np.std(err) == pytest.approx(0.012, rel=0.1)


def take_sweep(p: LidarParams, hf, poses: np.ndarray, times) -> LidarSweep:
    p_BS = np.array([0.25, 0.0, 0.30])
    cast = lambda o, d, m: cast_rays(hf, o, d, m)  # noqa: E731
    phis = np.array([p.servo_angle(t) for t in times])
    ranges = np.array(
        [simulate_scan(p, cast, X, p_BS, phi, 50.0) for X, phi in zip(poses, phis, strict=True)]
    )
    return LidarSweep(np.asarray(times), phis, ranges, p.beam_angles(), p_BS)


@pytest.mark.timeout(120)
def test_a_sweep_while_driving_and_turning_deskews_onto_the_one_at_rest():
    p = LidarParams(range_sigma=0.0, systematic_error=0.0)
    hf, _ = box_room()
    times = np.arange(p.scans_per_sweep()) / p.scan_rate_hz
    assert len(times) == 50 and times[-1] == pytest.approx(0.98)
    v, w = 0.8, 0.6  # m/s, rad/s: 0.8 m and 34 deg over the sweep
    moving = np.array([pose(1.5 + v * t * math.cos(w * t / 2), 1.5 + v * t * math.sin(w * t / 2),
                            0.09, w * t) for t in times])  # fmt: skip
    rest = np.array([pose(1.5, 1.5, 0.09, 0.0)] * len(times))
    cloud_rest = sweep_points_W(take_sweep(p, hf, rest, times), rest)
    sweep = take_sweep(p, hf, moving, times)
    deskewed = sweep_points_W(sweep, moving)
    skewed = sweep_points_W(sweep, np.repeat(moving[-1:], len(times), axis=0))  # one pose only

    # the room's surfaces are known: the floor z = 0 and the walls' inner faces x = 0, 6,
    # y = 0, 4 (the walls' tops at 2 m are out of the sensor's reach from the middle)
    def off_surface(c):
        return np.min(np.abs(np.c_[c[:, 2], c[:, 0], c[:, 0] - 6, c[:, 1], c[:, 1] - 4]), axis=1)

    assert np.max(off_surface(cloud_rest)) < 1e-6
    assert len(deskewed) > 0.8 * len(cloud_rest)
    assert np.max(off_surface(deskewed)) < 1e-6  # lands on the surfaces the rest sweep sees
    print("skewed off-surface fraction > 5 cm", np.mean(off_surface(skewed) > 0.05))
    assert np.mean(off_surface(skewed) > 0.05) > 0.3  # without deskewing: off the walls

    # and covers the same walls: the points per surface agree within a fifth
    def per_surface(c):
        return np.bincount(np.argmin(np.abs(np.c_[c[:, 2], c[:, 0], c[:, 0] - 6, c[:, 1],
                                                  c[:, 1] - 4]), axis=1), minlength=5)  # fmt: skip

    share_rest = per_surface(cloud_rest) / len(cloud_rest)
    share_moving = per_surface(deskewed) / len(deskewed)
    assert share_moving == pytest.approx(share_rest, abs=0.2)
    # interpolating a pose history at the scan times gives the same poses
    hist_t = np.arange(0, 1.01, 0.1)
    hist = np.array([pose(1.5 + v * t, 1.5, 0.09, w * t) for t in hist_t])
    X = interpolate_poses(times, hist_t, hist)
    assert X[:, 0, 3] == pytest.approx(1.5 + v * times)
    assert np.arctan2(X[:, 1, 0], X[:, 0, 0]) == pytest.approx(w * times)


@pytest.mark.timeout(60)
def test_a_sweep_with_no_valid_beam_is_an_empty_counted_cloud():
    from pydrake.math import RigidTransform

    from hexdrake.systems.sweep_deskewer import SweepDeskewer

    p = LidarParams()
    times = np.arange(p.scans_per_sweep()) / p.scan_rate_hz
    n = p.beam_angles().size
    sweep = LidarSweep(times, times * 0.0, np.full((len(times), n), np.nan), p.beam_angles(),
                       np.zeros(3))  # fmt: skip
    d = SweepDeskewer(p, np.zeros(3))
    ctx = d.CreateDefaultContext()
    d.GetInputPort("lidar_sweep").FixValue(ctx, sweep)
    d.GetInputPort("pose_estimate").FixValue(ctx, RigidTransform())
    # no pose recorded yet: nothing to deskew with
    assert len(d.GetOutputPort("point_cloud").Eval(ctx).points_W) == 0
    ctx.SetAbstractState(0, (times, np.repeat(np.eye(4)[None], len(times), axis=0)))
    cloud = d.GetOutputPort("point_cloud").Eval(ctx)
    assert len(cloud.points_W) == 0 and cloud.stamp == pytest.approx(times[-1])
    assert d.empty_sweeps == 1


@pytest.mark.timeout(60)
def test_interpolated_poses_are_scipys_slerp_and_clamp_at_the_ends():
    from scipy.spatial.transform import Rotation, Slerp

    from hexdrake.localization.lidar import interpolate_poses

    rng = np.random.default_rng(4)
    times = np.array([0.0, 0.1, 0.2, 0.2, 0.5, 0.9])  # a repeated time: no interpolation there
    R = Rotation.from_rotvec(rng.normal(0.0, 0.8, (6, 3)))
    X = np.tile(np.eye(4), (6, 1, 1))
    X[:, :3, :3], X[:, :3, 3] = R.as_matrix(), rng.normal(size=(6, 3))
    q = np.array([-1.0, 0.0, 0.03, 0.1, 0.14, 0.2, 0.3, 0.5, 0.77, 0.9, 2.0])
    out = interpolate_poses(q, times, X)
    for t, Y in zip(q, out, strict=True):
        k = int(np.searchsorted(times, t, side="right")) - 1
        if k < 0 or k >= len(times) - 1 or times[k + 1] == times[k]:
            want = X[max(min(k, len(times) - 1), 0)]
        else:
            a = (t - times[k]) / (times[k + 1] - times[k])
            want = np.eye(4)
            want[:3, :3] = Slerp(times[k : k + 2], R[k : k + 2])([t]).as_matrix()[0]
            want[:3, 3] = (1 - a) * X[k, :3, 3] + a * X[k + 1, :3, 3]
        np.testing.assert_allclose(Y, want, atol=1e-12)
    # one pose: every query is it; a turn just short of a half turn keeps its sense
    np.testing.assert_allclose(interpolate_poses([0.5, 3.0], times[:1], X[:1]), X[[0, 0]])
    for sense in (1.0, -1.0):
        Z = np.tile(np.eye(4), (2, 1, 1))
        Z[1, :3, :3] = Rotation.from_rotvec([0.0, 0.0, sense * (np.pi - 3e-7)]).as_matrix()
        mid = interpolate_poses([0.5], np.array([0.0, 1.0]), Z)[0]
        assert np.arctan2(mid[1, 0], mid[0, 0]) == pytest.approx(sense * np.pi / 2, abs=1e-6)


def _rot_z(yaw):
    return pose(0.0, 0.0, 0.0, yaw)[:3, :3]


@pytest.mark.timeout(60)
def test_rays_hit_other_robots_as_boxes():
    hf, _ = box_room()
    X = pose(4.0, 1.5, 0.2, math.pi / 2)  # 0.8 x 0.6 x 0.4 m, turned a quarter: 0.6 along x
    boxes = (X[None], np.array([[0.4, 0.3, 0.2]]))
    o = np.array([[2.0, 1.5, 0.2], [2.0, 1.5, 0.5], [4.0, 1.5, 0.1], [2.0, 1.9, 0.2],
                  [2.0, 1.5, 0.2]])  # fmt: skip
    d = np.array([[1, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [-1, 0, 0]], dtype=float)
    r = cast_rays(hf, o, d, 50.0, boxes=boxes)
    # its face at x 3.7 (its 0.3 m half-side along x); over its top (0.4 m) the wall at x 6;
    # from inside it: 0; at y 1.9, its side's edge (0.4 m half-side along y): the face again;
    # away from it: the wall at x 0
    assert r == pytest.approx([1.7, 4.0, 0.0, 1.7, 2.0], abs=1e-9)
    o2 = np.array([[2.0, 1.95, 0.2]])
    assert cast_rays(hf, o2, d[:1], 50.0, boxes=boxes)[0] == pytest.approx(4.0)  # misses it
    # a box behind the wall is not seen through it; none within max_range: no return
    far = (pose(6.5, 1.5, 0.2, 0.0)[None], np.array([[0.2, 0.2, 0.2]]))
    assert cast_rays(hf, o[:1], d[:1], 50.0, boxes=far)[0] == pytest.approx(4.0)
    assert np.isinf(cast_rays(hf, o[:1], d[:1], 1.5, boxes=boxes)[0])
    with pytest.raises(ValueError, match="half-sides"):
        cast_rays(hf, o, d, 50.0, boxes=(X[None], np.array([[0.4, -0.3, 0.2]])))


@pytest.mark.timeout(120)
def test_box_ranges_match_marching_along_the_ray():
    """Random rays against random turned and tilted boxes in the open: the first point inside
    a box found by marching in 1 mm steps is the cast range (brute force)."""
    hf = Heightfield(np.full((4, 4), -10.0), 10.0, origin=np.array([-20.0, -20.0]))
    rng = np.random.default_rng(4)
    K = 3
    X = np.stack([pose(*rng.uniform(-2, 2, 3), rng.uniform(-3, 3)) for _ in range(K)])
    for k in range(K):  # tilt them too
        a = rng.uniform(-0.4, 0.4)
        X[k, :3, :3] = X[k, :3, :3] @ np.array(
            [[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]]
        )
    half = rng.uniform(0.2, 0.6, (K, 3))
    o = rng.uniform(-4, 4, (200, 3))
    aim = X[rng.integers(K, size=200), :3, 3] + rng.normal(0, 0.5, (200, 3))
    d = aim - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = cast_rays(hf, o, d, 12.0, boxes=(X, half))
    t = np.arange(0.0, 12.0, 1e-3)
    for n in range(len(o)):
        P = o[n] + t[:, None] * d[n]
        inside = np.zeros(len(t), bool)
        for k in range(K):
            q = (P - X[k, :3, 3]) @ X[k, :3, :3]
            inside |= np.all(np.abs(q) <= half[k], axis=1)
        if inside.any():
            assert r[n] == pytest.approx(t[np.argmax(inside)], abs=1.5e-3), n
        else:
            assert np.isinf(r[n]) or r[n] > 11.99, n


@pytest.mark.timeout(120)
def test_the_sensor_sees_the_robots_on_its_other_robots_input():
    from pydrake.common.value import AbstractValue
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantValueSource

    from hexdrake.systems.lidar_sensor import LidarSensor, OtherRobots

    hf, _ = box_room()
    p = LidarParams(range_sigma=0.0, systematic_error=0.0)
    X_WB = pose(2.0, 1.5, 0.4, 0.0)
    # a robot 2 m ahead, its box 0.3 m above its body origin: 0.8 long (along x), 0.6 wide
    other = OtherRobots(pose(4.4, 1.5, 0.1, 0.0)[None], np.array([[0.0, 0.0, 0.3]]),
                        np.array([[0.4, 0.3, 0.25]]))  # fmt: skip

    def sweep_of(others):
        b = DiagramBuilder()
        s = b.AddSystem(LidarSensor(p, hf, np.zeros(3), 50.0))
        src = b.AddSystem(ConstantValueSource(AbstractValue.Make(RigidTransform(X_WB))))
        b.Connect(src.get_output_port(), s.GetInputPort("X_WB"))
        if others is not None:
            o = b.AddSystem(ConstantValueSource(AbstractValue.Make(others)))
            b.Connect(o.get_output_port(), s.GetInputPort("other_robots"))
        b.ExportOutput(s.GetOutputPort("lidar_sweep"), "sweep")
        d = b.Build()
        sim = Simulator(d)
        sim.AdvanceTo(p.scans_per_sweep() / p.scan_rate_hz + 1e-3)  # one whole sweep
        return d.GetOutputPort("sweep").Eval(sim.get_context()), s

    sweep, s = sweep_of(other)
    sweep0, _ = sweep_of(None)
    assert len(sweep.times) == p.scans_per_sweep() == len(sweep0.times)
    ahead = np.argmin(abs(p.beam_angles()))
    hits = 0
    for phi, r, r0 in zip(sweep.servo, sweep.ranges, sweep0.ranges, strict=True):
        # every scan is the one cast against the room and the box at its servo angle
        want = simulate_scan(p, lambda o, d, m: s.cast(o, d, m, other.boxes()), X_WB,
                             np.zeros(3), phi, 50.0)  # fmt: skip
        np.testing.assert_allclose(r, want, atol=1e-9)
        np.testing.assert_allclose(
            r0,
            simulate_scan(p, lambda o, d, m: s.cast(o, d, m), X_WB, np.zeros(3), phi, 50.0),
            atol=1e-9,
        )
        if abs(math.sin(phi)) < 0.05:  # the scan plane level: the beam ahead meets its back
            assert r[ahead] == pytest.approx(2.0, abs=1e-9)
            assert r0[ahead] == pytest.approx(4.0, abs=1e-9)  # the wall, without it
            hits += 1
    assert hits >= 1


@pytest.mark.timeout(60)
def test_a_ray_with_a_nan_origin_or_direction_has_no_return():
    hf, roof = box_room(roof=1.8)
    o = np.array([[np.nan, 1.5, 0.5], [2.0, 1.5, 0.5], [2.0, np.inf, 0.5]])
    d = np.array([[1.0, 0.0, 0.0], [np.nan, 0.0, 0.0], [1.0, 0.0, 0.0]])
    boxes = (pose(3.0, 1.5, 0.5, 0.0)[None], np.array([[0.2, 0.2, 0.2]]))
    for kw in ({}, {"ceiling": roof}, {"ceiling": roof, "boxes": boxes}):
        r = cast_rays(hf, o, d, 50.0, **kw)
        assert np.all(np.isinf(r)), (kw, r)
    # the good rays beside them are untouched
    r = cast_rays(hf, np.vstack([o, [[2.0, 1.5, 0.5]]]), np.vstack([d, [[1.0, 0, 0]]]), 50.0)
    assert np.isinf(r[:3]).all() and r[3] == pytest.approx(4.0)
