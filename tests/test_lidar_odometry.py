"""LIDAR odometry and the tracked robot's fusion (issue 12): registration of simulated sweeps in
a hand-built room against the known poses, the fusion's closed forms, and the `lidar` /
`odometry` sources on the kinematic station."""

import math
from dataclasses import replace

import numpy as np
import pytest

from hexdrake.localization import quaternion as qt
from hexdrake.localization.lidar import LidarParams, LidarSweep, simulate_scan, sweep_points_W
from hexdrake.localization.lidar_odometry import LidarOdometry, LidarOdometryParams
from hexdrake.localization.tracked_fusion import TrackOdometryParams
from hexdrake.terrain.heightfield import Heightfield
from hexdrake.terrain.raycast import cast_rays

RES = 0.05
P_BS = np.array([0.25, 0.0, 0.30])


def room() -> Heightfield:
    """8 x 6 m, 2 m walls, three blocks on the floor (z = 0)."""
    h = np.zeros((162, 122))
    h[0, :] = h[-1, :] = h[:, 0] = h[:, -1] = 2.0
    h[40:50, 30:40] = 0.5
    h[100:104, 80:110] = 1.0
    h[120:140, 20:25] = 0.3
    return Heightfield(h, RES, origin=np.array([-RES, -RES]))


def pose(x, y, yaw, z=0.09) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    X = np.eye(4)
    X[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    X[:3, 3] = [x, y, z]
    return X


def yaw_of(X) -> float:
    return math.atan2(X[1, 0], X[0, 0])


def arc(t):
    """The true path: 0.4 m/s on an arc turning at 0.15 rad/s from (1.5, 1.0)."""
    return pose(1.5 + 0.4 * t * math.cos(0.15 * t), 1.0 + 0.4 * t * math.sin(0.15 * t), 0.15 * t)


def sweeps(n: int, seed: int = 0):
    """n consecutive 1 s sweeps along the arc (noise and bias on), each deskewed with the true
    poses into the body frame at its last scan, with that pose."""
    hf = room()
    p = LidarParams(seed=seed)
    rng = np.random.default_rng(seed)
    cast = lambda o, d, m: cast_rays(hf, o, d, m)  # noqa: E731
    out = []
    for k in range(n):
        times = k + np.arange(50) * 0.02
        X = [arc(t) for t in times]
        r = [simulate_scan(p, cast, X[i], P_BS, p.servo_angle(times[i]), 5.0, rng, 0.01)
             for i in range(50)]  # fmt: skip
        sw = LidarSweep(times, p.servo_angle(times), np.array(r), p.beam_angles(), P_BS)
        X_K = X[-1]
        out.append((sweep_points_W(sw, np.array([np.linalg.inv(X_K) @ x for x in X])), X_K))
    return out


def _errors(method: str, data) -> tuple[np.ndarray, np.ndarray]:
    """Position and yaw errors of each registered sweep's motion since the first, from guesses
    10 cm and 3 deg off the truth."""
    lo = LidarOdometry(LidarOdometryParams(method=method), 5.0)
    dp, dy = [], []
    X0 = None
    for k, (pts, X_true) in enumerate(data):
        guess = X_true.copy()
        if k:
            guess = guess @ pose(0.08, -0.06, math.radians(3.0), 0.0)
        X = lo.register(pts, guess)
        assert X is not None
        if k == 0:
            X0 = X
            continue
        rel_est, rel_true = np.linalg.inv(X0) @ X, np.linalg.inv(data[0][1]) @ X_true
        dp.append(np.linalg.norm(rel_est[:3, 3] - rel_true[:3, 3]))
        dy.append(abs(yaw_of(rel_est) - yaw_of(rel_true)))
    return np.array(dp), np.array(dy)


@pytest.fixture(scope="module")
def room_sweeps():
    return sweeps(7)


@pytest.mark.timeout(120)
def test_gicp_registers_each_sweep_at_its_true_pose_from_a_guess_10_cm_and_3_deg_off(room_sweeps):
    dp, dy = _errors("small_gicp", room_sweeps)
    print(f"small_gicp: position {dp.round(4)} m, yaw {dy.round(5)} rad")
    assert dp.max() < 0.015 and dy.max() < 0.002


@pytest.mark.timeout(120)
def test_kiss_icp_is_pulled_back_by_the_floor_rings_and_gicp_is_not(room_sweeps):
    dp_g, dy_g = _errors("small_gicp", room_sweeps)
    dp_k, dy_k = _errors("kiss_icp", room_sweeps)
    print(f"kiss_icp: position {dp_k.round(4)} m, yaw {dy_k.round(5)} rad")
    assert dp_k.mean() > 2 * dp_g.mean() and dy_k.mean() > 2 * dy_g.mean()


@pytest.mark.timeout(60)
def test_a_sweep_with_too_few_returns_is_skipped_and_counted():
    lo = LidarOdometry(LidarOdometryParams(min_points=200), 5.0)
    assert lo.register(np.full((150, 3), 1.0), np.eye(4)) is None
    assert lo.register(np.full((300, 3), np.nan), np.eye(4)) is None  # no valid beam
    assert lo.skipped == 2 and lo.sweeps == 0
    with pytest.raises(ValueError, match="lidar_odometry.method must be one of .*got 'icp'"):
        LidarOdometry(LidarOdometryParams(method="icp"), 5.0)


def _fusion():
    from hexdrake.localization.params import FusionParams, ImuParams
    from hexdrake.localization.tracked_fusion import (
        TrackedFusion,
        TrackOdometryParams,
        tracked_fusion_params,
    )

    prm = tracked_fusion_params(FusionParams(), 0.02, 30.0, 1.0)
    q0 = np.array([0.0, 0.0, math.sin(0.15), math.cos(0.15)])  # yaw 0.3
    return TrackedFusion(prm, ImuParams(), TrackOdometryParams(), np.zeros(3), q0)


@pytest.mark.timeout(60)
def test_fused_tracks_and_gyro_integrate_the_closed_form_straight_line():
    fz = _fusion()
    for k in range(501):  # 10 s of 0.5 m/s readings at 50 Hz, the gyro at rest
        t = 0.02 * k
        fz.on_imu(t, np.zeros(3), np.array([0.0, 0.0, 9.81]))
        fz.on_tracks(t, 0.5)
    p, _, _ = fz.estimate(10.0)
    assert p == pytest.approx([5.0 * math.cos(0.3), 5.0 * math.sin(0.3), 0.0], abs=0.01)


@pytest.mark.timeout(60)
def test_lidar_poses_hold_the_fusion_on_track_while_the_tracks_over_report_by_10_percent():
    fz, odo = _fusion(), _fusion()
    u = np.array([math.cos(0.3), math.sin(0.3), 0.0])
    for k in range(501):
        t = 0.02 * k
        for f in (fz, odo):
            f.on_imu(t, np.zeros(3), np.array([0.0, 0.0, 9.81]))
            f.on_tracks(t, 0.55)  # true 0.5 m/s
        if k and k % 50 == 0:  # a registered sweep each second, at the true pose
            X = pose(*(0.5 * t * u[:2]), 0.3, 0.0)
            fz.on_lidar(t, X, 0.02, 0.005)
    true = 5.0 * u
    err_odo = np.linalg.norm(odo.estimate(10.0)[0] - true)
    err = np.linalg.norm(fz.estimate(10.0)[0] - true)
    assert err_odo == pytest.approx(0.5, abs=0.02)  # 10 % of 5 m
    print(f"odometry {err_odo:.3f} m, fused {err:.3f} m")
    assert err < 0.03


@pytest.mark.timeout(60)
def test_the_fusion_learns_the_tracks_scale_where_the_lidar_sees_little_along_the_way():
    # a tunnel: each second's registration is sure across the way (1 cm) and unsure along it
    # (30 cm); the tracks over-report by 10 %. Learning the scale, the fused position along the
    # way stays within a few cm; the odometry taken as it reads drifts most of its 10 %.
    u = np.array([math.cos(0.3), math.sin(0.3), 0.0])
    n = np.array([-u[1], u[0], 0.0])
    C = 0.3**2 * np.outer(u, u) + 0.01**2 * (np.outer(n, n) + np.diag([0.0, 0.0, 1.0]))

    def run(learn_sigma):
        fz = _fusion()
        fz.odo = replace(fz.odo, learn_scale_sigma=learn_sigma)
        fz.scale_var = learn_sigma**2
        for k in range(1, 3001):  # 60 s at 0.5 m/s
            t = 0.02 * k
            fz.on_imu(t, np.zeros(3), np.array([0.0, 0.0, 9.81]))
            fz.on_tracks(t, 0.55)
            if k % 50 == 0:
                fz.on_lidar(t, pose(*(0.5 * t * u[:2]), 0.3, 0.0), C, 0.005)
        return fz, float((fz.estimate(60.0)[0] - 30.0 * u) @ u)

    learnt, along = run(0.05)
    fixed, along_fixed = run(0.0)
    print(f"scale {learnt.scale:.4f} (true {1 / 1.1:.4f}); along the way {along:.3f} m, "
          f"not learnt {along_fixed:.3f} m")  # fmt: skip
    assert learnt.scale == pytest.approx(1 / 1.1, abs=0.005)
    assert abs(along) < 0.05 and along_fixed > 0.3
    assert fixed.scale == 1.0


@pytest.mark.timeout(60)
def test_gravity_with_the_tracks_acceleration_taken_out_keeps_the_tilt_level():
    # level ground, 1 s speeding up at 0.5 m/s^2 then 2 s on a 0.5 rad/s curve at 0.5 m/s: the
    # accelerometer reads the specific force [dv/dt, v w, g] in the body frame. Taken as
    # gravity, the speed-up pulls the estimate towards a pitch of atan(0.5 / g) (51 mrad; 22
    # reached) and the curve towards a roll of v w / g (25 mrad); with the tracks' acceleration
    # out (the speed-up's samples skipped, the low-passed speed change's lag left) it stays
    # within 5 mrad of level (4.3 with the samples between corrections averaged, the default;
    # 3.4 from one sample a correction: the mean takes the lag of every sample in).
    def run(motion):
        fz = _fusion()
        fz.odo = replace(fz.odo, gravity_motion=motion)
        tilt = 0.0
        for k in range(1, 601):  # IMU at 200 Hz, tracks at 50 Hz
            t = 0.005 * k
            v, dv, w = (0.5 * t, 0.5, 0.0) if t <= 1.0 else (0.5, 0.0, 0.5)
            if k % 4 == 0:
                fz.on_tracks(t, v, w)
            fz.on_imu(t, np.array([0.0, 0.0, w]), np.array([dv, v * w, 9.81]))
            R = qt.to_rotation_matrix(fz.ekf.q)
            tilt = max(tilt, math.acos(min(1.0, R[2, 2])))
        return tilt

    raw, compensated = run(False), run(True)
    print(
        f"largest tilt: gravity as read {1e3 * raw:.1f}, compensated {1e3 * compensated:.1f} mrad"
    )
    assert raw > 0.015 and compensated < 0.005


@pytest.mark.timeout(60)
def test_gravity_waits_out_a_turn_about_a_point_behind_the_imu():
    # level, turning in place at 0.6 rad/s for 20 s about a point 0.1 m behind the IMU (where a
    # skid-steer robot's slip puts its centre of turn): the IMU's point circles it, and the
    # accelerometer reads [-w^2 d, 0, g] (3.7 mrad of pitch if taken as gravity). Samples while
    # the body turns faster than gravity_max_turn_rate (0.05 rad/s here) are skipped: the gyro
    # holds the level; with the gate open (the default) the tilt follows the centripetal pull.
    def run(max_turn_rate):
        fz = _fusion()
        fz.odo = replace(fz.odo, gravity_max_turn_rate=max_turn_rate)
        w, d = 0.6, 0.1
        for k in range(1, 200 * 20 + 1):
            t = 0.005 * k
            if k % 4 == 0:
                fz.on_tracks(t, 0.0, w)
            fz.on_imu(t, np.array([0.0, 0.0, w]), np.array([-w * w * d, 0.0, 9.81]))
        R = qt.to_rotation_matrix(fz.ekf.q)
        return math.acos(min(1.0, R[2, 2]))

    gated, open_ = run(0.05), run(TrackOdometryParams().gravity_max_turn_rate)
    print(f"tilt after 20 s of turning: gated {1e3 * gated:.2f}, open {1e3 * open_:.2f} mrad")
    assert gated < 0.5e-3 and open_ > 1.5e-3


@pytest.mark.timeout(60)
def test_gravity_averaged_between_corrections_tilts_less_with_jolts():
    # the body level and at rest, the hull's jolts white (0.5 m/s^2 on each axis, drawn at the
    # IMU's 200 Hz), the gyro exact: a correction every 1 / gravity_rate_hz (20 Hz) from one
    # sample sees the jolt of that sample; from the mean of the samples since (about 10) the
    # jolts' spread is sqrt(10) times smaller, and so is the tilt error they leave (1 / sqrt(10)
    # of the RMS expected; at most half asserted). Seeded; RMS over the last 40 of 60 s.
    def run(average: bool, seed: int) -> float:
        fz = _fusion()
        fz.odo = replace(fz.odo, gravity_average=average)
        rng = np.random.default_rng(seed)
        err = []
        for k in range(1, 200 * 60 + 1):
            t = 0.005 * k
            if k % 4 == 0:
                fz.on_tracks(t, 0.0, 0.0)
            fz.on_imu(t, np.zeros(3), np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, 0.5, 3))
            if t > 20.0 and k % 20 == 0:
                R = qt.to_rotation_matrix(fz.ekf.q)
                err.append(math.acos(min(1.0, R[2, 2])))
        return float(np.sqrt(np.mean(np.square(err))))

    one = [run(False, seed) for seed in (0, 1)]
    mean = [run(True, seed) for seed in (0, 1)]
    print(
        f"tilt RMS: one sample a correction {np.round(np.array(one) * 1e3, 2)}, averaged "
        f"{np.round(np.array(mean) * 1e3, 2)} mrad"
    )
    assert sum(mean) < 0.5 * sum(one)


@pytest.mark.timeout(60)
def test_averaged_gravity_follows_a_rolling_body_and_leaves_spikes_out():
    # the body rolls +-0.3 rad at 0.5 Hz (about its x axis, heading 0.3 rad), the gyro and the
    # accelerometer exact: each sample of the mean must be turned by the orientation at its
    # time (summed in the body frame as read, the mean of 10 samples over 45 ms of a roll at up
    # to 0.94 rad/s would tilt it by milliradians), so the estimate stays on the truth. Then at
    # rest, level, a jolt of 5 m/s^2 along x every 7th sample: each fails the norm gate and
    # stays out of the mean (summed in, 0.7 m/s^2 of them would pull the tilt towards 70 mrad).
    def R_true(roll):
        c, s_ = math.cos(roll), math.sin(roll)
        R_roll = np.array([[1.0, 0.0, 0.0], [0.0, c, -s_], [0.0, s_, c]])
        return qt.to_rotation_matrix(np.array([0.0, 0.0, math.sin(0.15), math.cos(0.15)])) @ R_roll

    fz = _fusion()
    assert fz.odo.gravity_average  # the default
    A, f = 0.3, 0.5
    worst = 0.0
    for k in range(1, 200 * 20 + 1):
        t = 0.005 * k
        Rt = R_true(A * math.sin(2 * math.pi * f * t))
        w_mid = A * 2 * math.pi * f * math.cos(2 * math.pi * f * (t - 0.0025))  # over the step
        if k % 4 == 0:
            fz.on_tracks(t, 0.0, 0.0)
        fz.on_imu(t, np.array([w_mid, 0.0, 0.0]), Rt.T @ np.array([0.0, 0.0, 9.81]))
        if t > 5.0:
            e = qt.to_rotation_matrix(fz.ekf.q).T @ Rt
            worst = max(worst, math.acos(min(1.0, (np.trace(e) - 1.0) / 2.0)))
    print(f"rolling: worst orientation error {1e3 * worst:.3f} mrad")
    assert worst < 1e-3

    fz = _fusion()
    for k in range(1, 200 * 30 + 1):
        t = 0.005 * k
        if k % 4 == 0:
            fz.on_tracks(t, 0.0, 0.0)
        a = np.array([5.0 if k % 7 == 0 else 0.0, 0.0, 9.81])
        fz.on_imu(t, np.zeros(3), a)
    tilt = math.acos(min(1.0, qt.to_rotation_matrix(fz.ekf.q)[2, 2]))
    print(f"spikes: tilt {1e3 * tilt:.3f} mrad")
    assert tilt < 1e-3


def _tilt_error(tilt_sigma: float, bias_sigma: float, seed: int) -> float:
    """RMS pitch error [rad] of the fusion over 150 s (after the first 50) at 0.3 m/s on level
    ground: sweeps at 1 Hz whose tilt is that of a local map wandering as a random walk (6 mrad
    per 100 s), accelerometer samples with jolts (white 0.5 m/s^2 and a part correlated over
    5 s, 0.04 m/s^2: the dynamic mine's accelerometer tilt scattered 3.1 / 1.1 / 0.65 mrad over
    10 / 30 / 60 s windows), the IMU's own gyro noise."""
    from hexdrake.localization.params import FusionParams, ImuParams
    from hexdrake.localization.tracked_fusion import TrackedFusion, tracked_fusion_params

    prm = replace(
        tracked_fusion_params(FusionParams(), 0.02, 30.0, 1.0), gyro_bias_sigma=bias_sigma
    )
    imu = ImuParams()
    fz = TrackedFusion(prm, imu, TrackOdometryParams(), np.zeros(3), np.array([0, 0, 0, 1.0]))
    rng = np.random.default_rng(seed)
    map_pitch, slow, err = 0.0, np.zeros(3), []
    for k in range(1, 200 * 200 + 1):
        t = 0.005 * k
        if k % 4 == 0:
            fz.on_tracks(t, 0.3, 0.0)
        slow += -slow * 0.001 + rng.normal(0.0, 0.04 * math.sqrt(0.002), 3)
        a = np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, 0.5, 3) + slow
        w = rng.normal(0.0, imu.gyro_noise_density * math.sqrt(imu.rate_hz), 3)
        fz.on_imu(t, w, a)
        if k % 200 == 0:  # a sweep: registered on the wandering map
            map_pitch += rng.normal(0.0, 0.0006)
            X = np.eye(4)
            X[:3, :3] = [[math.cos(map_pitch), 0, math.sin(map_pitch)], [0, 1, 0],
                         [-math.sin(map_pitch), 0, math.cos(map_pitch)]]  # fmt: skip
            X[:3, 3] = fz.kf.p
            fz.on_lidar(t, X, 0.01, np.array([tilt_sigma, tilt_sigma, 0.005]))
            if t > 50.0:
                err.append(math.asin(-qt.to_rotation_matrix(fz.ekf.q)[2, 0]))
    return float(np.sqrt(np.mean(np.square(err))))


@pytest.mark.timeout(120)
def test_the_fused_tilt_holds_to_gravity_not_to_a_wandering_local_map():
    # the tracked defaults (the sweeps' tilt weighed loosely, the gyro-bias prior of its IMU)
    # against the ones before (5 mrad, 2e-3 rad/s), with which the dynamic mine's fused tilt
    # followed its local map 4-6 mrad off and the height drifted by it (docs/tracked.md)
    from hexdrake.locomotion.skid_steer import TrackedParams

    t = TrackedParams()
    new = [_tilt_error(t.lidar_odometry.tilt_sigma, t.gyro_bias_sigma, s) for s in (0, 1)]
    old = [_tilt_error(0.005, 0.002, s) for s in (0, 1)]
    print(f"pitch RMS: defaults {np.round(np.array(new) * 1e3, 2)} mrad, "
          f"before {np.round(np.array(old) * 1e3, 2)} mrad")  # fmt: skip
    assert max(new) < 0.004 and min(old) > 1.8 * max(new)


@pytest.mark.timeout(60)
def test_the_kinematic_imu_reads_the_bodys_acceleration_on_a_curve_and_a_speed_up():
    # the kinematic body on a 2 m circle at 0.5 m/s (0.25 rad/s), then speeding up along x at
    # 0.4 m/s^2: the specific force in B is [0, v w, g] on the circle (0.125 m/s^2 towards its
    # centre, body y) and [0.4, 0, g] while speeding up; the gyro the body's turn rate
    from pydrake.common.value import AbstractValue
    from pydrake.math import RigidTransform, RotationMatrix
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder, LeafSystem

    from hexdrake.systems.kinematic_imu import KinematicImuTruth

    def circle(t):
        th = 0.25 * t
        return RigidTransform(RotationMatrix.MakeZRotation(th + math.pi / 2),
                              [2.0 * math.cos(th), 2.0 * math.sin(th), 0.1])  # fmt: skip

    def speed_up(t):
        return RigidTransform([0.2 * t * t, 0.0, 0.1])

    def rocking(t):  # 0.5 m/s straight on, pitching +-0.1 rad at 3 Hz over rails, the base
        # origin seated 0.09 m above its ground-track point along the tilted body z
        R = RotationMatrix.MakeYRotation(0.1 * math.sin(2 * math.pi * 3.0 * t))
        return RigidTransform(R, np.array([0.5 * t, 0.0, 0.1]) + 0.09 * R.matrix()[:, 2])

    def reading(path, t_end, wheel_radius=0.0):
        class Source(LeafSystem):
            def __init__(self):
                super().__init__()
                self.DeclareAbstractOutputPort(
                    "X", lambda: AbstractValue.Make(RigidTransform()),
                    lambda c, o: o.set_value(path(c.get_time())),
                )  # fmt: skip

        b = DiagramBuilder()
        src = b.AddSystem(Source())
        imu = b.AddSystem(KinematicImuTruth(0.02, path(0.0), wheel_radius))
        b.Connect(src.get_output_port(0), imu.get_input_port(0))
        d = b.Build()
        sim = Simulator(d)
        sim.AdvanceTo(t_end)
        c = imu.GetMyContextFromRoot(sim.get_context())
        return (imu.GetOutputPort("acceleration_true").Eval(c),
                imu.GetOutputPort("angular_velocity_true").Eval(c))  # fmt: skip

    a, w = reading(circle, 3.0)
    # (the second difference is the acceleration one step back, seen in the body turned
    # 5 mrad since: 0.6 mm/s^2 along x)
    np.testing.assert_allclose(a, [0.0, 0.125, 9.81], atol=1e-3)
    np.testing.assert_allclose(w, [0.0, 0.0, 0.25], atol=1e-9)
    a, _ = reading(speed_up, 2.0)
    np.testing.assert_allclose(a, [0.4, 0.0, 9.81], atol=1e-9)
    # rocking over rails at a steady speed: no horizontal acceleration, only gravity in the
    # tilted body (the base origin's own swing, 0.09 m x the tilt's change, is not motion)
    for t_end in (1.01, 1.07, 1.13):
        a, _ = reading(rocking, t_end, 0.09)
        R = rocking(t_end - 0.01 + 1e-6).rotation().matrix()  # the body at the last update
        np.testing.assert_allclose(a, R.T @ [0.0, 0.0, 9.81], atol=1e-6)


@pytest.mark.timeout(60)
def test_bad_track_readings_slides_and_copies_leave_the_learnt_scale_sound():
    import copy

    u = np.array([math.cos(0.3), math.sin(0.3), 0.0])
    fz = _fusion()
    for k in range(1, 501):  # 10 s at 0.5 m/s, the tracks exact, a sweep a second
        t = 0.02 * k
        fz.on_imu(t, np.zeros(3), np.array([0.0, 0.0, 9.81]))
        fz.on_tracks(t, float("nan") if k == 120 else 0.5)  # one broken reading: skipped
        if k % 50 == 0:
            fz.on_lidar(t, pose(*(0.5 * t * u[:2]), 0.3, 0.0), 0.02, 0.005)
    assert np.all(np.isfinite(fz.ekf.q)) and np.isfinite(fz._accel)
    assert fz.scale == pytest.approx(1.0, abs=0.01)
    # a copy (Drake's, around every update) and the original go on independently
    twin = copy.deepcopy(fz)
    for f, v in ((fz, 0.6), (twin, 0.4)):
        for k in range(501, 526):
            f.on_tracks(0.02 * k, v)
    assert not np.allclose(fz._D_since, twin._D_since)
    assert fz.kf.p @ u > twin.kf.p @ u + 0.09  # 0.2 m/s apart for 0.5 s
    # (the gravity samples summed between corrections too: the twin's sum is its own)
    g = _fusion()
    for t in (0.005, 0.01):  # the first is a correction, the second is summed (not yet due)
        g.on_imu(t, np.zeros(3), np.array([0.0, 0.0, 9.81]))
    g_twin = copy.deepcopy(g)
    g.on_imu(0.015, np.zeros(3), np.array([0.3, 0.0, 9.8]))
    assert (g._g_n, g_twin._g_n) == (2, 1)
    np.testing.assert_allclose(g_twin._g_sum, [0.0, 0.0, 9.81])
    # a slide of 1 m the gate first refuses, then admits by consensus (re-anchoring): the
    # position jumps, the scale learns nothing from it
    slid = _fusion()
    for k in range(1, 1001):
        t = 0.02 * k
        slid.on_imu(t, np.zeros(3), np.array([0.0, 0.0, 9.81]))
        slid.on_tracks(t, 0.5)
        if k % 50 == 0:
            along = 0.5 * t + (1.0 if t > 10.0 else 0.0)
            slid.on_lidar(t, pose(*(along * u[:2]), 0.3, 0.0), 0.02, 0.005)
    assert (slid.estimate(20.0)[0] - 11.0 * u) @ u == pytest.approx(0.0, abs=0.05)
    assert slid.scale == pytest.approx(1.0, abs=0.003)


@pytest.mark.timeout(60)
def test_one_scale_update_is_the_scalar_kalman_update_in_information_form():
    # dk = P D^T S_p^-1 nu / (1 + P D^T S_p^-1 D) (Sherman-Morrison of the code's covariance
    # form); the variance P / (1 + P D^T S_p^-1 D)
    fz = _fusion()
    fz.scale, fz.scale_var = 1.02, 0.03**2
    fz._D_since = np.array([0.4, 0.1, 0.0])
    S_p = np.array([[0.0101, 0.002, 0.0], [0.002, 0.0005, 0.0], [0.0, 0.0, 0.0002]])
    nu = np.array([-0.01, 0.004, 0.001])
    Si = np.linalg.inv(S_p)
    D, P = fz._D_since, fz.scale_var
    den = 1.0 + P * D @ Si @ D
    fz._learn_scale(nu, S_p)
    assert fz.scale == pytest.approx(1.02 + P * (D @ Si @ nu) / den, rel=1e-12)
    assert fz.scale_var == pytest.approx(P / den, rel=1e-9)
    # no travel since the last correction (a turn in place): nothing learnt
    fz._D_since = np.zeros(3)
    k, v = fz.scale, fz.scale_var
    fz._learn_scale(nu, S_p)
    assert (fz.scale, fz.scale_var) == (k, v)


@pytest.mark.timeout(60)
def test_a_turn_in_place_grows_the_position_sigma_by_the_tracks_travel_in_closed_form():
    # 1 s of readings at 50 Hz turning in place at 0.8 rad/s: no body displacement, each track
    # travels 0.8 * 0.24 m; per step the sigma is floor + turn_drift sqrt(w g/2 dt)
    fz = _fusion()
    o = fz.odo
    P0 = fz.kf.P[0, 0]
    for k in range(51):
        fz.on_tracks(0.02 * k, 0.0, 0.8)
    step = o.track_sigma_floor + o.turn_drift * math.sqrt(0.8 * 0.5 * fz.gauge * 0.02)
    assert fz.kf.P[0, 0] - P0 == pytest.approx(50 * step**2, rel=1e-9)
    assert fz.gauge == pytest.approx(0.48)
    # 0.5 m/s on a 0.3 rad/s curve: both terms, the same in both turn directions
    a, b = _fusion(), _fusion()
    for k in range(51):
        a.on_tracks(0.02 * k, 0.5, 0.3)
        b.on_tracks(0.02 * k, 0.5, -0.3)
    var = o.track_drift**2 * 0.5 * 0.02 + o.turn_drift**2 * 0.3 * 0.24 * 0.02
    assert a.kf.P[0, 0] - P0 == pytest.approx(50 * (o.track_sigma_floor + math.sqrt(var)) ** 2)
    assert b.kf.P[0, 0] == pytest.approx(a.kf.P[0, 0])


@pytest.mark.timeout(60)
def test_lidar_poses_follow_a_robot_that_slides_while_turning_in_place():
    # the dynamic small mine: turning in place at 0.8 rad/s the robot slid 2-7 cm a second while
    # the tracks read no motion. Registered sweeps at the true pose each second must be taken
    # (not refused by the gate as the tracks' confidence had it) and hold the fused position.
    def run(turn_drift):
        fz = _fusion()
        fz.odo = replace(fz.odo, turn_drift=turn_drift)
        refused = 0
        for k in range(1, 501):
            t = 0.02 * k
            fz.on_tracks(t, 0.0, 0.8)
            if k % 50 == 0:  # the true position slides 5 cm a second along y
                refused += not fz.on_lidar(t, pose(0.0, 0.05 * t, 0.3, 0.0), 0.01, 0.005)
        return refused, abs(fz.estimate(10.0)[0][1] - 0.5)

    refused, err = run(TrackOdometryParams().turn_drift)
    assert refused == 0 and err < 0.03
    refused_old, err_old = run(0.0)  # the old model: the distance only
    print(f"turn_drift default: refused {refused}, error {err:.3f} m; 0: {refused_old}, "
          f"{err_old:.3f} m")  # fmt: skip
    assert refused_old > 0 and err_old > 2 * err


@pytest.mark.timeout(60)
def test_a_discarded_sweep_does_not_join_the_local_map():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-3, 3, (2000, 3))
    lo = LidarOdometry(LidarOdometryParams(), 5.0)
    assert lo.register(pts, np.eye(4), commit=False) is not None
    lo.discard()
    lo.add_to_map(np.eye(4))  # nothing left to add
    assert lo.sweeps == 0 and lo.discarded == 1 and lo._local == []
    assert lo.register(pts, np.eye(4), commit=False) is not None
    lo.add_to_map(np.eye(4))
    assert lo.sweeps == 1 and len(lo._local) == 1


@pytest.mark.timeout(120)
def test_only_keyframes_join_the_local_map_and_its_preprocessing_is_kept_between(room_sweeps):
    # sweeps 0.4 m apart along the arc; with keyframes every 1 m, sweeps 0, 3 and 6 join
    # (1.2 m apart; the others 0.4 or 0.8 m from the last that joined)
    lo = LidarOdometry(LidarOdometryParams(keyframe_distance=1.0), 5.0)
    targets = []
    for k, (pts, X_true) in enumerate(room_sweeps):  # the first guess defines the frame
        X = lo.register(pts, X_true @ pose(0.03, -0.02, 0.01, 0.0) if k else X_true)
        assert X is not None and np.linalg.norm(X[:3, 3] - X_true[:3, 3]) < 0.015
        targets.append(lo._target)
    assert lo.sweeps == 7 and lo.keyframes == 3 and len(lo._local) == 3
    # the local map preprocessed once per keyframe: the same object until one joins
    assert targets[0] is None  # the first sweep had no map to register on
    assert targets[1] is targets[2] and targets[3] is None  # sweep 3 joined: rebuilt at 4
    assert targets[4] is targets[5] and targets[4] is not targets[1] and targets[6] is None
    # without keyframes every sweep joins, the last local_sweeps kept
    lo = LidarOdometry(LidarOdometryParams(local_sweeps=4, keyframe_distance=0.0), 5.0)
    for pts, X_true in room_sweeps:
        assert lo.register(pts, X_true) is not None
    assert lo.keyframes == lo.sweeps == 7 and len(lo._local) == 4
    with pytest.raises(ValueError, match="keyframe_distance"):
        LidarOdometryParams(keyframe_distance=-1.0).validate()


TRACKED_CORRIDOR = """
name: tracked-lidar-odometry
terrain:
  kind: corridor
  size: [9.0, 7.5]
  seed: 0
  corridor: {width: 2.0, pitch: 2.8, obstacles_per_m: 0.0}
robot:
  platform: tracked
  start: [1.7, 2.35, 0.0]
  tracked: {odometry: {scale_error_sigma: 0.1, seed: 15}}
mapping: {sensor_range: 5.0}
"""


def _drive(source: str, seconds: float):
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    from hexdrake.diagrams.platforms import add_station
    from hexdrake.scenarios import load_scenario_text

    s = load_scenario_text(TRACKED_CORRIDOR)
    builder = DiagramBuilder()
    station = add_station(builder, s, "kinematic", source)
    # at rest during the first sweep (it anchors the LIDAR odometry), then [0.3 m/s, 0.1 rad/s]
    cmd = PiecewisePolynomial.ZeroOrderHold([0.0, 1.0, 100.0], [[0.0, 0.3, 0.3], [0.0, 0.1, 0.1]])
    src = builder.AddSystem(TrajectorySource(cmd))
    builder.Connect(src.get_output_port(), station.velocity_command)
    builder.ExportOutput(station.X_WB_true, "X")
    builder.ExportOutput(station.localization.GetOutputPort("pose_estimate"), "E")
    d = builder.Build()
    sim = Simulator(d)
    sim.AdvanceTo(seconds)
    ctx = sim.get_context()
    X = d.GetOutputPort("X").Eval(ctx).GetAsMatrix4()
    E = d.GetOutputPort("E").Eval(ctx).GetAsMatrix4()
    odometry = next(s for s in station.stages["localization"] if s.get_name() == "track_odometry")
    return station, X, E, odometry


@pytest.mark.timeout(120)
def test_lidar_source_holds_the_pose_where_the_tracks_odometry_drifts_by_its_scale_error():
    _, X, E_odo, odometry = _drive("odometry", 5.0)
    scale = odometry._scale
    assert abs(scale - 1) > 0.1  # the seed's draw: the tracks over- or under-report by 14 %
    dist = 0.3 * 4.0
    err_odo = np.linalg.norm(E_odo[:2, 3] - X[:2, 3])
    # along the track by the scale error (plus the one step, 6 mm, the estimate lags the truth)
    assert err_odo == pytest.approx(abs(scale - 1) * dist, abs=0.03)
    station, X2, E_lidar, _ = _drive("lidar", 5.0)
    assert X2 == pytest.approx(X)  # the same true motion
    err = np.linalg.norm(E_lidar[:2, 3] - X[:2, 3])
    print(f"after {dist} m: odometry {err_odo:.3f} m, lidar {err:.3f} m")
    # down the corridor the sweeps constrain x weakly (its end walls only): the fusion weighs
    # the registration by that, so some of the tracks' 14 % stays there
    assert err < 0.04 and err < 0.25 * err_odo and abs(yaw_of(E_lidar) - yaw_of(X)) < 0.01
    loc = station.localization
    assert len(loc.register_ms) == 5  # one registration per sweep (sweeps end at 0.98 ... 4.98 s)


@pytest.mark.timeout(30)
def test_lidar_and_odometry_are_the_tracked_robots_sources_only():
    from hexdrake.scenarios import ScenarioError, load_scenario_text

    for source in ("lidar", "odometry"):
        with pytest.raises(ScenarioError, match=f"'localization.source'.*hexapod.*'{source}'"):
            load_scenario_text(f"localization:\n  source: {source}\n")
        s = load_scenario_text(f"robot:\n  platform: tracked\nlocalization:\n  source: {source}\n")
        assert s.localization.source == source
    with pytest.raises(ScenarioError, match="lidar_odometry.method must be one of.*'icp'"):
        load_scenario_text("robot:\n  platform: tracked\n  tracked:\n    lidar_odometry:\n"
                           "      method: icp\n")  # fmt: skip


@pytest.mark.timeout(30)
def test_dead_reckoning_moves_the_position_and_grows_its_covariance_by_the_closed_form():
    from hexdrake.localization.kalman import PositionKF
    from hexdrake.localization.params import FusionParams

    kf = PositionKF(FusionParams(step_s=0.02), [1.0, 2.0, 0.0])
    P0 = kf.P[0, 0]
    for k in range(1, 4):
        kf.advance_by(0.02 * k, [0.01, -0.005, 0.0], 0.002)
    assert kf.p == pytest.approx([1.03, 1.985, 0.0])
    assert kf.P[0, 0] == pytest.approx(P0 + 3 * 0.002**2)
    assert kf.dr == pytest.approx([0.01, -0.005, 0.0])
    kf.advance_by(0.06, [1.0, 0.0, 0.0], 0.002)  # not after the filter's time: nothing
    assert kf.p == pytest.approx([1.03, 1.985, 0.0])


@pytest.mark.timeout(60)
def test_a_sweep_down_a_long_corridor_weighs_its_position_along_the_corridor_weakly():
    """Walls along x only within range: GICP's information along x is the floor's texture-less
    plane and nothing else, so the position covariance along x is far larger than across."""
    h = np.zeros((600, 42))
    h[:, 0] = h[:, -1] = 2.0  # a 30 m corridor, 2 m wide, no end wall within 5 m
    hf = Heightfield(h, RES, origin=np.array([0.0, -RES]))
    p = LidarParams(seed=0)
    cast = lambda o, d, m: cast_rays(hf, o, d, m)  # noqa: E731
    rng = np.random.default_rng(0)
    lo = LidarOdometry(LidarOdometryParams(), 5.0)
    for k in range(2):
        times = k + np.arange(50) * 0.02
        X = pose(10.0 + 0.3 * k, 1.0, 0.0)
        r = [simulate_scan(p, cast, X, P_BS, p.servo_angle(t), 5.0, rng, 0.0) for t in times]
        sw = LidarSweep(times, p.servo_angle(times), np.array(r), p.beam_angles(), P_BS)
        assert lo.register(sweep_points_W(sw, np.repeat(np.eye(4)[None], 50, 0)), X) is not None
    cov = lo.position_covariance(X)
    print(f"sigma along {math.sqrt(cov[0, 0]):.3f} m, across {math.sqrt(cov[1, 1]):.3f} m")
    assert cov[1, 1] == pytest.approx(0.01**2, rel=0.01)
    assert cov[0, 0] > 25 * cov[1, 1]


@pytest.mark.timeout(120)
def test_the_tracked_localization_keeps_a_refused_sweep_out_of_the_local_map():
    """TrackedLocalizationSystem._on_sweep: a sweep registered where it was taken (the true
    pose) while the fused pose stands 20 cm off with a confident covariance is refused by the
    position gate and discarded, not added to the local map at the wrong fused pose."""
    from types import SimpleNamespace

    from hexdrake.localization.params import FusionParams, ImuParams
    from hexdrake.localization.tracked_fusion import TrackedFusion, tracked_fusion_params
    from hexdrake.locomotion.skid_steer import TrackedParams
    from hexdrake.systems.tracked_localization import TrackedLocalizationSystem, _Filter

    hf, p = room(), LidarParams(seed=0)
    rng = np.random.default_rng(0)
    X_true = pose(2.0, 2.0, 0.0)

    def sweep_at(k):
        times = k + np.arange(50) * 0.02
        r = [simulate_scan(p, lambda o, d, m: cast_rays(hf, o, d, m), X_true, P_BS,
                           p.servo_angle(t), 5.0, rng, 0.01) for t in times]  # fmt: skip
        return LidarSweep(times, p.servo_angle(times), np.array(r), p.beam_angles(), P_BS)

    tp = TrackedParams()
    fake = SimpleNamespace(params=tp, _max_range=5.0, register_ms=[])
    prm = tracked_fusion_params(FusionParams(), 0.02, tp.mass, tp.max_track_speed)
    fz = TrackedFusion(prm, ImuParams(), tp.odometry, X_true[:3, 3], np.array([0, 0, 0, 1.0]))
    holder = _Filter(fz)
    for t in np.arange(0.0, 1.0, 0.02):
        holder.remember(t, X_true[:3, 3], qt.from_rotation_matrix(X_true[:3, :3]))
    TrackedLocalizationSystem._on_sweep(fake, holder, sweep_at(0), 1.0)
    lo = holder.odometry
    assert lo.sweeps == 1 and lo.discarded == 0
    # the fused pose now 20 cm off in x and confident (1 mm): the registration is refused
    fz.kf.x[0] += 0.2
    fz.kf.P[:3, :3] = 1e-6 * np.eye(3)
    wrong = X_true.copy()
    wrong[0, 3] += 0.2
    for t in np.arange(1.0, 2.0, 0.02):
        holder.remember(t, wrong[:3, 3], qt.from_rotation_matrix(wrong[:3, :3]))
    TrackedLocalizationSystem._on_sweep(fake, holder, sweep_at(1), 2.0)
    assert fz.n_rejected >= 1
    assert lo.discarded == 1 and lo.sweeps == 1 and len(lo._local) == 1


@pytest.mark.timeout(30)
@pytest.mark.parametrize("key", ["gravity_motion", "gravity_average"])
def test_the_gravity_switches_must_be_booleans(key):
    # a YAML "yes" or 1 is no switch: refused naming the key (not taken as true by accident)
    with pytest.raises(ValueError, match=f"odometry.{key} must be true or false, got 'yes'"):
        replace(TrackOdometryParams(), **{key: "yes"}).validate()


@pytest.mark.timeout(30)
def test_fusion_low_passes_the_tracks_speed_change_in_closed_form():
    """The tracks' acceleration (taken out of the accelerometer's gravity) is the readings'
    speed change low-passed over accel_filter_s: speeds rising at 0.2 m/s^2 read every 20 ms
    give a_n = 0.2 (1 - (1 - 0.2)^n) after n changes (alpha = dt / 0.1 s); a reading 1 s later
    (dt past the filter's time: alpha = 1) sets it to that interval's change alone."""
    f = _fusion()
    assert f.odo.accel_filter_s == pytest.approx(0.1) and f.scale == 1.0
    f.on_tracks(0.0, 0.0)
    for n in range(1, 51):
        f.on_tracks(0.02 * n, 0.2 * 0.02 * n)
        assert f._accel == pytest.approx(0.2 * (1 - 0.8**n), rel=1e-9)
    v = 0.2 * 0.02 * 50
    f.on_tracks(2.0, v - 0.3)  # 1 s on: -0.3 m/s in 1 s
    assert f._accel == pytest.approx(-0.3, rel=1e-9)


@pytest.mark.timeout(30)
def test_fusion_ok_follows_the_position_sigma_and_copies_keep_their_own_gates():
    """ok(): the position's largest 1-sigma under ok_position_sigma (a fresh filter is; one
    that dead-reckons long enough is not). A deep copy (the Context's) has gates of its own:
    a position the copy's gate refuses is not in the original's refusal history."""
    import copy

    f = _fusion()
    f.prm = replace(f.prm, ok_position_sigma=0.2)
    assert f.ok() is True
    c = copy.deepcopy(f)
    before = (len(f.kf.gate._rejected), len(f.ekf.gate._rejected))
    assert c.kf.correct_position(c.kf.t, c.kf.p + [50.0, 0.0, 0.0], 0.01).accepted is False
    assert len(c.kf.gate._rejected) == before[0] + 1
    assert (len(f.kf.gate._rejected), len(f.ekf.gate._rejected)) == before
    assert c.ekf.gate is not f.ekf.gate and c.ekf.gate._rejected is not f.ekf.gate._rejected
    t = 0.0
    f.on_tracks(t, 0.5)
    while f.ok() and t < 100:
        t += 0.02
        f.on_tracks(t, 0.5)
        sigma = math.sqrt(np.max(np.linalg.eigvalsh(f.kf.P[:3, :3])))
        assert f.ok() == (sigma < 0.2)
    assert not f.ok() and 20 < t < 100  # 0.05 m/sqrt(m) x sqrt(16 m) = 0.2 m: about 32 s


@pytest.mark.timeout(30)
def test_fusion_scale_variance_walks_with_the_distance_and_pose_is_the_estimate():
    """Between LIDAR corrections the learnt scale's variance grows by learn_scale_walk^2 per
    metre the tracks report (its random walk): 10 m at 0.5 m/s from learn_scale_sigma^2. pose()
    is the 4 x 4 of estimate(): the fused position and orientation."""
    from hexdrake.localization import quaternion as qt_

    f = _fusion()
    o = f.odo
    assert f.scale_var == pytest.approx(o.learn_scale_sigma**2)
    f.on_tracks(0.0, 0.5)
    for k in range(1, 1001):
        f.on_tracks(0.02 * k, 0.5)
    dist = 0.5 * 0.02 * 1000
    assert f.scale_var == pytest.approx(o.learn_scale_sigma**2 + o.learn_scale_walk**2 * dist,
                                        rel=1e-9)  # fmt: skip
    X = f.pose(20.0)
    p, q, _ = f.estimate(20.0)
    assert X.shape == (4, 4) and np.allclose(X[3], [0, 0, 0, 1])
    assert np.allclose(X[:3, 3], p) and np.allclose(X[:3, :3], qt_.to_rotation_matrix(q))
    assert np.linalg.norm(p[:2]) == pytest.approx(dist, rel=1e-6)  # along the start's heading
