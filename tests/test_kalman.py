"""Position KF (eq. 16-18), quaternion EKF (eq. 19-21) and the Mahalanobis gate (thesis 4.2.2)."""

import copy

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hexdrake.localization import quaternion as qt
from hexdrake.localization.fusion import PoseFusion
from hexdrake.localization.kalman import MahalanobisGate, OrientationEKF, PositionKF, skew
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
    assert p.shape == (3,) and P.shape == (3, 3)
    later = copy.deepcopy(kf)
    later.predict(0.25)
    np.testing.assert_array_equal(p, later.p)
    np.testing.assert_array_equal(P, later.P[:3, :3])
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
    # the 4th is admitted with the prior widened by nu nu^T: it lands within a fix's sigma
    kf = PositionKF(prm, [0.0, 0.0, 0.0])
    for k in range(1, 5):
        res = kf.correct_position(0.1 * k, truth, 0.05)
    assert res.reanchored and np.linalg.norm(kf.p - truth) < 0.01


def test_skew_is_the_cross_product_matrix():
    v, u = np.array([0.3, -1.2, 2.0]), np.array([-0.7, 0.4, 1.1])
    np.testing.assert_allclose(skew(v) @ u, np.cross(v, u), rtol=1e-15)
    np.testing.assert_array_equal(skew(v), -skew(v).T)


@pytest.mark.timeout(30)
def test_gate_caps_the_prior_spread_at_max_sigma():
    """d2 = nu^T (min(H P H^T, max_sigma^2) + Q)^-1 nu, by hand on a diagonal prior with one
    axis above the cap (0.5 m^2 -> 0.3^2) and one below: 0.5 + 0.4 + 1.8 = 2.7."""
    gate = MahalanobisGate(chi2=16.27, max_sigma=0.3, consensus=3, radius=1.0)
    HPHt = np.diag([0.01, 0.5, 0.04])
    res = gate.test(np.array([0.1, 0.2, 0.3]), HPHt, 0.01 * np.eye(3))
    assert res.accepted and res.d2 == pytest.approx(2.7, rel=1e-12)
    # a rotated prior: the cap acts on its eigenvalues, not on its diagonal
    R = Rotation.from_euler("z", 0.6).as_matrix()
    res = gate.test(R @ np.array([0.1, 0.2, 0.3]), R @ HPHt @ R.T, 0.01 * np.eye(3))
    assert res.d2 == pytest.approx(2.7, rel=1e-12)


@pytest.mark.timeout(30)
def test_gate_consensus_zero_never_reanchors_and_one_admits_the_first():
    outlier, HPHt, Q = np.array([5.0, 0.0, 0.0]), 0.01 * np.eye(3), 0.01 * np.eye(3)
    off = MahalanobisGate(chi2=16.27, max_sigma=0.3, consensus=0, radius=1.0)
    assert not any(off.test(outlier, HPHt, Q).accepted for _ in range(10))
    one = MahalanobisGate(chi2=16.27, max_sigma=0.3, consensus=1, radius=1.0)
    res = one.test(outlier, HPHt, Q)
    assert res.accepted and res.reanchored


@pytest.mark.timeout(30)
def test_ekf_covariance_step_is_F_P_Ft_plus_Qd():
    """Eq. (20)'s error-state step: F = [[exp(-[w] dt), -dt I], [0, I]], Qd = diag(sigma_g^2 dt,
    sigma_b^2 dt), on an anisotropic prior (a 0.6 rad step about z mixes the x and y spreads)."""
    ekf = OrientationEKF(_params(), [0, 0, 0, 1.0], 3e-3, 2e-4)
    P0 = np.diag([4e-4, 1e-4, 9e-4, 1e-6, 4e-6, 2e-6])
    P0[0, 3] = P0[3, 0] = 5e-7
    ekf.P = P0.copy()
    w, dt = np.array([0.1, -0.2, 3.0]), 0.2
    ekf.predict(w, dt)
    F = np.eye(6)
    F[:3, :3] = Rotation.from_rotvec(-w * dt).as_matrix()
    F[:3, 3:] = -dt * np.eye(3)
    Qd = np.diag([3e-3**2 * dt] * 3 + [2e-4**2 * dt] * 3)
    np.testing.assert_allclose(ekf.P, F @ P0 @ F.T + Qd, rtol=1e-12, atol=1e-20)


@pytest.mark.timeout(30)
def test_ekf_orientation_fix_closed_form_gate_and_reanchoring():
    prm = _params(initial_angle_sigma=0.01, gate_consensus=3)
    ekf = OrientationEKF(prm, [0, 0, 0, 1.0], 1e-4, 1e-6)
    P0, s = ekf.P[0, 0], 0.02
    res = ekf.correct_orientation(Rotation.from_euler("z", 0.03).as_quat(), s)
    assert res.accepted
    # a scalar Kalman update about z: the heading moves by K = P0 / (P0 + s^2), and the
    # posterior variance is P0 s^2 / (P0 + s^2) (Joseph form)
    assert float(qt.yaw_of(ekf.q)) == pytest.approx(P0 / (P0 + s**2) * 0.03, rel=1e-9)
    assert ekf.P[2, 2] == pytest.approx(P0 * s**2 / (P0 + s**2), rel=1e-9)
    # a heading 1 rad off is an outlier for the gate: nothing moves
    q_before = ekf.q.copy()
    far = Rotation.from_euler("z", 1.0).as_quat()
    assert not ekf.correct_orientation(far, s).accepted
    np.testing.assert_array_equal(ekf.q, q_before)
    # ... unless it is ungated, or three in a row agree (then it is the prior that is wrong)
    assert not ekf.correct_orientation(far, s).accepted
    res = ekf.correct_orientation(far, s)
    assert res.accepted and res.reanchored
    assert abs(float(qt.yaw_of(ekf.q)) - 1.0) < 0.05


@pytest.mark.timeout(30)
def test_ahrs_gravity_is_not_gated():
    """Gravity is the AHRS's only tilt reference: a body believed tilted 0.5 rad (far outside
    the orientation gate) is levelled from the first accelerometer sample on."""
    ekf = OrientationEKF(_params(initial_angle_sigma=0.01), Rotation.from_euler("x", 0.5).as_quat(),
                         1e-4, 1e-6)  # fmt: skip
    for _ in range(4):
        ekf.correct_gravity(np.array([0.0, 0.0, 9.81]), 0.05)
    assert Rotation.from_quat(ekf.q).magnitude() < 0.47


@pytest.mark.timeout(30)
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


def _level_imu(fusion, t_end, w_B=(0.0, 0.0, 0.0), rate=200):
    for k in range(1, int(round(t_end * rate)) + 1):
        fusion.on_imu(k / rate, np.asarray(w_B, float), np.array([0.0, 0.0, 9.81]))


@pytest.mark.timeout(30)
def test_fusion_ahrs_heading_is_the_integrated_gyro():
    fusion = PoseFusion(FusionParams(orientation="ahrs"), ImuParams(), VisualOdometryParams(),
                        [0, 0, 0], [0, 0, 0, 1.0])  # fmt: skip
    _level_imu(fusion, 5.0, w_B=(0.0, 0.0, 0.2))  # level, turning at 0.2 rad/s for 5 s
    _, q, _ = fusion.estimate(5.0)
    assert float(qt.yaw_of(q)) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("use_accelerometer", [True, False])
def test_fusion_ahrs_gravity_levels_the_tilt_at_gravity_rate_hz(use_accelerometer):
    """A level body believed rolled by 0.1 rad: each gravity correction is a scalar Kalman
    update of the tilt, so after n of them (no gyro motion) the error is
    0.1 / (1 + n P0 / s^2) (P0 = initial_angle_sigma^2, s = gravity_sigma): n = 20 in one second
    at 20 Hz (about 1 % more from the gyro-bias states). Without the accelerometer, no update."""
    prm = FusionParams(orientation="ahrs", use_accelerometer=use_accelerometer)
    fusion = PoseFusion(prm, ImuParams(), VisualOdometryParams(), [0, 0, 0],
                        Rotation.from_euler("x", 0.1).as_quat())  # fmt: skip
    _level_imu(fusion, 1.0)
    _, q, _ = fusion.estimate(1.0)
    tilt = Rotation.from_quat(q).magnitude()
    if use_accelerometer:
        n = 1.0 * prm.gravity_rate_hz
        expect = 0.1 / (1 + n * prm.initial_angle_sigma**2 / prm.gravity_sigma**2)
        assert tilt == pytest.approx(expect, rel=0.03)
    else:
        assert tilt == pytest.approx(0.1, abs=1e-12)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("use_accelerometer", [True, False])
def test_fusion_odometry_tilt_is_weighted_loosely_when_gravity_levels_it(use_accelerometer):
    """One odometry orientation rolled 0.05 rad on a fresh EKF (prior sigma 0.01 rad): the roll
    moves by K = P0 / (P0 + s^2) of it, s = max(angle_sigma, vo_tilt_sigma) = 0.1 rad when the
    accelerometer levels the body, angle_sigma = 0.01 rad when it does not."""
    prm = FusionParams(orientation="ekf", use_accelerometer=use_accelerometer)
    vo = VisualOdometryParams()
    fusion = PoseFusion(prm, ImuParams(), vo, [0, 0, 0], [0, 0, 0, 1.0])
    fusion.on_vo(0.0, [0, 0, 0], Rotation.from_euler("x", 0.05).as_quat())
    s = max(vo.angle_sigma, prm.vo_tilt_sigma) if use_accelerometer else vo.angle_sigma
    P0 = prm.initial_angle_sigma**2
    _, q, _ = fusion.estimate(0.0)
    roll = Rotation.from_quat(q).as_rotvec()[0]
    assert roll == pytest.approx(P0 / (P0 + s**2) * 0.05, rel=1e-9)


@pytest.mark.timeout(30)
def test_fusion_each_odometry_frame_is_one_kalman_correction():
    """Eq. (18) with ERRATA 8, frame by frame, against the PositionKF driven by hand: a frame
    t_s after the last corrects dr with the displacement (rescaled to one step) and the spread
    of a difference of two positions, sqrt(2) sigma; a frame after two lost ones corrects p
    with the last fused position plus the displacement, sigma sqrt(2) + 2 % of it, and in
    between the gait command (forward speed v_cmd[0]) drives the motion model (eq. 16)."""
    prm = FusionParams(motion_model="command")
    vo = VisualOdometryParams()
    fusion = PoseFusion(prm, ImuParams(), vo, [0, 0, 0], [0, 0, 0, 1.0])
    fusion.set_command([0.1, 0.02])  # forward 0.1 m/s; the yaw rate is not a speed
    ts, sig = prm.step_s, vo.position_sigma * np.sqrt(2)
    q_I = [0, 0, 0, 1.0]  # the odometry's heading is the fused one: the EKF stays put
    fusion.on_vo(ts, [0.0, 0.0, 0.0], q_I)
    # the next frame: a dr correction, no command force while tracking
    kf, p_last = copy.deepcopy(fusion.kf), fusion.kf.p
    fusion.on_vo(2 * ts, [0.007, 0.001, 0.0], q_I)
    kf.correct_displacement(2 * ts, np.array([0.007, 0.001, 0.0]), sig)
    np.testing.assert_allclose(fusion.kf.x, kf.x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(fusion.kf.P, kf.P, rtol=1e-12, atol=1e-18)
    # the same frame again (a repeated stamp) changes nothing and divides by no zero dt
    fusion.on_vo(2 * ts, [0.007, 0.001, 0.0], q_I)
    np.testing.assert_allclose(fusion.kf.x, kf.x, rtol=1e-12, atol=1e-15)
    # two frames lost, then one 3 t_s later: a position correction, under the command force
    kf, p_last = copy.deepcopy(fusion.kf), fusion.kf.p
    D = np.array([0.03, -0.002, 0.0])
    fusion.on_vo(5 * ts, np.array([0.007, 0.001, 0.0]) + D, q_I)
    f = kf.force_from_command([0.1, 0.0, 0.0])
    kf.correct_position(5 * ts, p_last + D, sig + 0.02 * np.linalg.norm(D), f=f)
    np.testing.assert_allclose(fusion.kf.x, kf.x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(fusion.kf.P, kf.P, rtol=1e-12, atol=1e-18)


def test_ekf_rotation_matrix_is_the_quaternion_s_bit_for_bit():
    """R_WB's scalar form (at the IMU's rate) is quaternion.to_rotation_matrix's arithmetic:
    equal to the last bit, also for quaternions of other norms, and a rotation about z by a
    known angle gives its closed form."""
    ekf = OrientationEKF(FusionParams(), [0, 0, 0, 1], 1e-3, 1e-4)
    rng = np.random.default_rng(3)
    for _ in range(500):
        ekf.q = rng.normal(size=4) * rng.uniform(0.5, 2.0)
        assert np.array_equal(ekf.R_WB, qt.to_rotation_matrix(ekf.q))
    a = 0.7
    ekf.q = np.array([0.0, 0.0, np.sin(a / 2), np.cos(a / 2)]) * 3.0
    c, s = np.cos(a), np.sin(a)
    np.testing.assert_allclose(ekf.R_WB, [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-15)
