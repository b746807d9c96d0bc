"""Position KF (eq. 16-18), quaternion EKF (eq. 19-21) and the Mahalanobis gate (thesis 4.2.2)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hexdrake.localization import quaternion as qt
from hexdrake.localization.fusion import PoseFusion
from hexdrake.localization.kalman import MahalanobisGate, OrientationEKF, PositionKF
from hexdrake.localization.params import FusionParams, ImuParams, VisualOdometryParams


def _params(**kw) -> FusionParams:
    base = dict(step_s=0.1, position_process_sigma=0.01, dr_process_sigma=0.02, dr_max_speed=10.0)
    base.update(kw)
    return FusionParams(**base)


def test_kf_step_matches_hand_computation():
    prm = _params(initial_position_sigma=0.1)
    kf = PositionKF(prm, [1.0, 2.0, 0.0], dr0=[0.05, 0.0, 0.0])
    kf.P = np.diag([0.01, 0.01, 0.01, 0.0004, 0.0004, 0.0004])
    # one step t_s = 0.1 s of eq. (18), f = 0: p = 1.05; per axis, with the dr noise
    # q_d = 0.02^2 * 0.1 entering p and dr alike and q_p = 0.01^2 * 0.1 on p alone:
    # Ppp = 0.01 + 0.0004 + q_d + q_p = 0.01045, Ppd = 0.0004 + q_d = 0.00044, Pdd = 0.00044
    kf.predict(0.1)
    assert kf.p == pytest.approx([1.05, 2.0, 0.0])
    assert kf.P[0, 0] == pytest.approx(0.01045)
    assert kf.P[0, 3] == pytest.approx(0.00044)
    assert kf.P[3, 3] == pytest.approx(0.00044)
    # position fix z = 1.15 with sigma 0.1: K_p = 0.01045 / 0.02045, K_d = 0.00044 / 0.02045
    kf.correct_position(0.1, [1.15, 2.0, 0.0], 0.1, gate=False)
    assert kf.p[0] == pytest.approx(1.05 + 0.01045 / 0.02045 * 0.1)
    assert kf.dr[0] == pytest.approx(0.05 + 0.00044 / 0.02045 * 0.1)
    assert kf.P[0, 0] == pytest.approx(0.01045 * 0.01 / 0.02045)
    # a displacement correction uses H = [0 I]: dr moves by K_d nu, p by its correlation
    P = kf.P.copy()
    dr_before, p_before = kf.dr[0], kf.p[0]
    kf.correct_displacement(0.1, [0.0, 0.0, 0.0], 0.01)
    s = P[3, 3] + 0.01**2
    assert kf.dr[0] == pytest.approx(dr_before - P[3, 3] / s * dr_before)
    assert kf.p[0] == pytest.approx(p_before - P[0, 3] / s * dr_before)


def test_force_input_follows_eq_18():
    prm = _params(robot_mass=2.0)
    kf = PositionKF(prm, [0.0, 0.0, 0.0])
    kf.predict(0.1, f=[4.0, 0.0, 0.0])  # a = 2 m/s^2 for t_s = 0.1 s
    assert kf.p[0] == pytest.approx(0.1**2 / (2 * 2.0) * 4.0)
    assert kf.dr[0] == pytest.approx(0.1**2 / 2.0 * 4.0)


def test_dr_spread_is_capped_by_the_top_speed():
    kf = PositionKF(_params(dr_max_speed=0.2), [0.0, 0.0, 0.0])
    kf.predict(60.0)  # a minute without any correction
    assert np.sqrt(kf.P[3, 3]) == pytest.approx(0.2 * 0.1)
    assert np.all(np.linalg.eigvalsh(kf.P) > 0)


def test_prediction_at_any_time_does_not_change_the_filter():
    kf = PositionKF(_params(), [0.0, 0.0, 0.0], dr0=[0.01, 0.0, 0.0])
    p, P = kf.predicted(0.25)
    assert p[0] == pytest.approx(0.025) and kf.t == 0.0 and kf.p[0] == 0.0
    assert P[0, 0] > kf.P[0, 0]


def test_gate_rejects_an_outlier_after_an_outage():
    prm = _params()
    kf = PositionKF(prm, [0.0, 0.0, 0.0])
    t = 0.0
    for _ in range(50):  # converged on 5 cm fixes
        t += 0.1
        kf.correct_position(t, [0.0, 0.0, 0.0], 0.05)
    t += 120.0  # two minutes without any correction
    kf.predict(t)
    outlier = np.array([6.0, -4.0, 0.0])
    # a textbook gate with the grown covariance would take it
    S_full = kf.P[:3, :3] + 0.05**2 * np.eye(3)
    assert outlier @ np.linalg.solve(S_full, outlier) < prm.gate_chi2_p
    res = kf.correct_position(t, outlier, 0.05)
    assert not res.accepted
    assert np.linalg.norm(kf.p) < 1e-6
    # a plausible fix after the outage is still taken
    assert kf.correct_position(t + 0.1, [0.2, 0.1, 0.0], 0.05).accepted


def test_gate_reanchors_on_consistent_fixes():
    prm = _params(gate_consensus=4)
    kf = PositionKF(prm, [0.0, 0.0, 0.0])
    truth = np.array([3.0, 0.0, 0.0])  # the prediction is wrong by 3 m
    results = [kf.correct_position(0.1 * k, truth, 0.05).accepted for k in range(1, 6)]
    assert results[:3] == [False] * 3 and results[3]
    assert np.linalg.norm(kf.p - truth) < 0.5


def test_gate_ignores_alternating_outliers():
    gate = MahalanobisGate(chi2=16.27, max_sigma=0.3, consensus=3, radius=1.0)
    for k in range(10):
        nu = np.array([5.0, 0.0, 0.0]) * (1 if k % 2 else -1)
        assert not gate.test(nu, np.eye(3) * 100.0, np.eye(3) * 0.01).accepted


def test_ekf_gyro_integration_is_exact_and_covariance_grows():
    ekf = OrientationEKF(_params(), [0, 0, 0, 1.0], 1e-4, 1e-6)
    w = np.array([0.1, -0.2, 0.4])
    for _ in range(200):
        ekf.predict(w, 0.005)
    expect = Rotation.from_rotvec(w * 1.0).as_quat()
    assert abs(np.dot(ekf.q, expect)) == pytest.approx(1.0, abs=1e-12)
    assert ekf.P[2, 2] > _params().initial_angle_sigma ** 2


def test_ekf_estimates_gyro_bias_from_orientation_fixes():
    ekf = OrientationEKF(_params(gyro_bias_sigma=0.01), [0, 0, 0, 1.0], 1e-4, 1e-6)
    bias = np.array([0.004, -0.003, 0.005])
    q_true = np.array([0, 0, 0, 1.0])
    w = np.array([0.0, 0.0, 0.3])
    for k in range(4000):  # 20 s at 200 Hz, fixes at 10 Hz
        q_true = qt.propagate(q_true, w, 0.005)
        ekf.predict(w + bias, 0.005)
        if k % 20 == 0:
            ekf.correct_orientation(q_true, 0.005)
    np.testing.assert_allclose(ekf.b, bias, atol=1e-3)


def test_ahrs_gravity_fixes_roll_and_pitch_not_yaw():
    ekf = OrientationEKF(_params(initial_angle_sigma=0.2), [0, 0, 0, 1.0], 1e-4, 1e-6)
    q_true = Rotation.from_euler("xyz", [0.15, -0.1, 0.5]).as_quat()
    a_B = qt.to_rotation_matrix(q_true).T @ np.array([0, 0, 9.81])
    for _ in range(200):
        ekf.predict(np.zeros(3), 0.005)
        ekf.correct_gravity(a_B, 0.05)
    err = Rotation.from_quat(ekf.q).inv() * Rotation.from_quat(q_true)
    up_est = Rotation.from_quat(ekf.q).as_matrix().T[:, 2]  # world z seen in the body
    up_true = Rotation.from_quat(q_true).as_matrix().T[:, 2]
    tilt_err = np.arccos(np.clip(up_est @ up_true, -1, 1))
    assert tilt_err < 2e-3
    assert err.magnitude() > 0.3  # heading stays unobserved
    assert ekf.correct_gravity(a_B * 1.3, 0.05) is None  # accelerating: skipped


def _circle(t):
    """The body walks a circle of 1 m radius at 0.1 m/s, heading along the path."""
    w = 0.1
    p = np.c_[np.sin(w * t), 1 - np.cos(w * t), 0 * t]
    q = Rotation.from_euler("z", w * t[:, None]).as_quat()
    return p, q


def test_fusion_bridges_a_visual_odometry_loss():
    prm = FusionParams(step_s=1 / 15, motion_model="command")
    fusion = PoseFusion(prm, ImuParams(), VisualOdometryParams(), [0, 0, 0], [0, 0, 0, 1.0])
    fusion.set_command([0.1, 0.1])
    rng = np.random.default_rng(0)
    errors_gap, errors_all = [], []
    for k in range(1, 200 * 40):  # 40 s at 200 Hz
        t = k / 200
        fusion.on_imu(t, np.array([0, 0, 0.1]) + rng.normal(0, 1e-4 * np.sqrt(200), 3),
                      np.array([0, 0, 9.81]) + rng.normal(0, 0.02, 3))  # fmt: skip
        if k % 13 == 0 or k % 13 == 7:  # about 15 Hz
            in_gap = 20.0 <= t < 23.0
            if in_gap:
                fusion.on_vo_lost(t)
            else:
                p, q = _circle(np.array([t]))
                fusion.on_vo(t, p[0] + rng.normal(0, 0.002, 3), q[0])
        if k % 20 == 0:
            p_est, q_est, cov = fusion.estimate(t)
            p, _ = _circle(np.array([t]))
            e = np.linalg.norm(p_est - p[0])
            errors_all.append(e)
            if 20.0 <= t < 23.0:
                errors_gap.append(e)
    assert max(errors_gap) < 0.05  # 3 s without odometry, on gyro and the gait command
    assert np.mean(errors_all) < 0.05
    assert fusion.ok()


def test_fusion_with_gnss_bounds_odometry_drift_and_rejects_an_outlier():
    prm = FusionParams(step_s=1 / 15, motion_model="constant_velocity")
    fusion = PoseFusion(prm, ImuParams(), VisualOdometryParams(), [0, 0, 0], [0, 0, 0, 1.0])
    rng = np.random.default_rng(5)
    drift = np.array([0.003, -0.003, 0.0])  # m/s: the odometry drifts 4 % of the distance
    results = []
    for k in range(1, 15 * 120):  # two minutes at 15 Hz, straight line at 0.1 m/s
        t = k / 15
        fusion.on_imu(t, np.zeros(3), np.array([0, 0, 9.81]))
        p_true = np.array([0.1 * t, 0.0, 0.0])
        fusion.on_vo(t, p_true + drift * t, [0, 0, 0, 1.0])
        if k % 30 == 0:  # 0.5 Hz GNSS, one 25 m outlier
            z = p_true + rng.normal(0, 0.3, 3)
            if k == 900:
                z = z + np.array([25.0, 0.0, 0.0])
            results.append((k, fusion.on_position_fix(t, z, 0.3).accepted))
    p_est, _, _ = fusion.estimate(120.0)
    err = np.linalg.norm(p_est - [12.0, 0.0, 0.0])
    assert err < 0.2  # the odometry alone is 0.5 m off
    assert dict(results)[900] is False
    assert sum(ok for _, ok in results) >= len(results) - 3


def test_fusion_modes_are_checked_and_ahrs_ignores_odometry_orientation():
    args = (ImuParams(), VisualOdometryParams(), [0, 0, 0], [0, 0, 0, 1.0])
    with pytest.raises(ValueError, match="fusion.orientation must be one of"):
        PoseFusion(FusionParams(orientation="magic"), *args)
    with pytest.raises(ValueError, match="fusion.motion_model must be one of"):
        PoseFusion(FusionParams(motion_model="teleport"), *args)
    fusion = PoseFusion(FusionParams(orientation="ahrs"), *args)
    q_yawed = Rotation.from_euler("z", 0.5).as_quat()
    for k in range(1, 30):
        fusion.on_imu(k / 15, np.zeros(3), np.array([0, 0, 9.81]))
        fusion.on_vo(k / 15, [0.01 * k, 0, 0], q_yawed)
    _, q, _ = fusion.estimate(2.0)
    assert abs(float(qt.yaw_of(q))) < 1e-3  # heading from the gyro (at rest), not the odometry


@pytest.mark.timeout(60)
@pytest.mark.parametrize("gap", [None, (2.0, 3.0)])
def test_fusion_rotates_odometry_displacement_into_the_fused_heading(gap):
    """ERRATA item 8: the odometry's frame V is yawed 60 deg from the fused world frame W (the
    AHRS heading rules, the odometry's is ignored). The body walks straight ahead at 0.1 m/s for
    4 s: in V along +y (heading 90 deg there), in W along 30 deg. Its odometry displacement must
    land on the 30 deg line in W, through consecutive frames and after a 1 s tracking gap alike
    (neither V's own direction, 90 deg, nor the body-frame one, 0 deg)."""
    yaw_W, yaw_V, speed = np.deg2rad(30.0), np.deg2rad(90.0), 0.1
    q_W0 = Rotation.from_euler("z", yaw_W).as_quat()
    fusion = PoseFusion(
        FusionParams(orientation="ahrs"), ImuParams(), VisualOdometryParams(), [0, 0, 0], q_W0
    )
    q_V = Rotation.from_euler("z", yaw_V).as_quat()
    forward_V = np.array([np.cos(yaw_V), np.sin(yaw_V), 0.0])
    for k in range(1, 4 * 200 + 1):  # 200 Hz IMU at rest in heading, 15 Hz odometry
        t = k / 200
        fusion.on_imu(t, np.zeros(3), np.array([0.0, 0.0, 9.81]))
        if k % 40 in (0, 13, 27):
            if gap is not None and gap[0] <= t < gap[1]:
                fusion.on_vo_lost(t)
            else:
                fusion.on_vo(t, speed * t * forward_V, q_V)
    p, q, _ = fusion.estimate(4.0)
    assert float(qt.yaw_of(q)) == pytest.approx(yaw_W, abs=1e-6)
    expect = speed * 4.0 * np.array([np.cos(yaw_W), np.sin(yaw_W), 0.0])
    # within about one odometry step (6.7 mm) of lag
    np.testing.assert_allclose(p, expect, atol=0.007)
    assert np.arctan2(p[1], p[0]) == pytest.approx(yaw_W, abs=1e-3)
