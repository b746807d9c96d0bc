"""ImuNoise (over Drake's Gyroscope/Accelerometer or MeanImuTruth) through its ports: noise vs
densities; MeanImuTruth's means against closed forms."""

import numpy as np
import pytest
from sensor_rig import DURATION, V, W, _within

from hexdrake.localization.params import ImuParams
from hexdrake.localization.sensor_models import imu_step


def test_imu_noise_matches_density(run):
    logs, prm = run
    imu = logs["imu"]
    assert len(imu) == pytest.approx(DURATION * 200, abs=2)
    w, a = imu[:, :3], imu[:, 3:]
    np.testing.assert_allclose(w.mean(0), W, atol=2e-4)  # Drake's gyroscope: the true rate
    np.testing.assert_allclose(a.mean(0), 0.0, atol=3e-3)  # no gravity, constant velocity...
    sg = prm["imu"].gyro_noise_density * np.sqrt(200)
    sa = prm["imu"].accel_noise_density * np.sqrt(200)
    assert all(_within(s, sg, 0.08) for s in w.std(0))
    # ...but the spin makes the accelerometer at the centre read zero too: pure noise
    assert all(_within(s, sa, 0.08) for s in a.std(0))


def test_imu_bias_random_walk_grows_as_density_sqrt_t():
    p = ImuParams(gyro_noise_density=0.0, accel_noise_density=0.0, gyro_bias_walk=1e-3,
                  accel_bias_walk=1e-2, rate_hz=100.0)  # fmt: skip
    finals = []
    for seed in range(200):
        p.seed = seed
        b = np.zeros(6)
        for k in range(100):  # 1 s
            _, _, b = imu_step(p, b, np.zeros(3), np.zeros(3), k)
        finals.append(b)
    finals = np.array(finals)
    assert _within(finals[:, :3].std(), 1e-3, 0.15)
    assert _within(finals[:, 3:].std(), 1e-2, 0.15)


def _steps(n: int, h: float, w_of_step):
    """A discrete plant's held states: R_j, w_j (body frame, held over step j), R_{j+1} =
    R_j exp(w_j h), and v_j (world) of a body accelerating along a curve."""
    from scipy.spatial.transform import Rotation

    R = [np.eye(3)]
    W_ = []
    for j in range(n):
        w = np.asarray(w_of_step(j), float)
        W_.append(w)
        R.append(R[-1] @ Rotation.from_rotvec(w * h).as_matrix())
    return np.array(R), np.array(W_)


def test_mean_imu_rates_integrate_to_the_plants_turn_and_instant_samples_do_not():
    """MeanImuTruth.sample on a contact plant's held states (8 ms steps, read every 5 ms as
    ImuNoise does at 200 Hz): a hull rocking at 20-45 Hz while turning. The mean rates,
    integrated over their periods, turn exactly as the plant did (the delta-angles telescope);
    the instantaneous rate read at each sample (Drake's Gyroscope) misses the turn."""
    from pydrake.math import RigidTransform
    from scipy.spatial.transform import Rotation

    from hexdrake.systems.imu import MeanImuTruth

    h, dt, n = 0.008, 0.005, 2500  # 20 s of plant steps
    rng = np.random.default_rng(4)
    f = rng.uniform(20, 45, 3)
    ph = rng.uniform(0, 2 * np.pi, 3)
    amp = np.array([0.1, 0.12, 0.05])

    def w_of(j):
        return amp * np.sin(2 * np.pi * f * j * h + ph) + np.array([0.0, 0.0, 0.4])

    R, W_ = _steps(n, h, w_of)
    truth = MeanImuTruth(0, RigidTransform(), 1.0 / dt, [0.0, 0.0, -9.81], RigidTransform())
    x = np.r_[np.zeros(3), 0.0, 0.0, 9.81, np.eye(3).ravel(), np.zeros(3), 0.0]
    Rm, Ri = np.eye(3), np.eye(3)
    t = 0.0
    for k in range(1, int(n * h / dt)):
        t = k * dt - MeanImuTruth.BEFORE_S
        j = int(np.floor(t / h))  # the plant's state held at t: R_j, moved by w_{j-1}
        X = np.eye(4)
        X[:3, :3] = R[j]
        t_prev = x[18]
        x = truth.sample(x, t, X, R[j] @ W_[j - 1], np.zeros(3))
        Rm = Rm @ Rotation.from_rotvec(x[:3] * (t - t_prev)).as_matrix()
        Ri = Ri @ Rotation.from_rotvec(W_[j - 1] * dt).as_matrix()  # the instant's rate
    R_at = R[j]  # the plant's pose held at the last sample
    miss_mean = Rotation.from_matrix(Rm.T @ R_at).magnitude()
    miss_instant = Rotation.from_matrix(Ri.T @ R_at).magnitude()
    assert miss_mean < 1e-9
    assert miss_instant > 1e-3  # mrad over 20 s: what the fusion's gravity has to hold


def test_mean_imu_specific_force_is_the_mean_acceleration_less_gravity():
    """A body on a circle at a speed that grows, its held velocities read every 5 ms: each
    sample's specific force is R_mid^T ((v_now - v_prev) / dt - g) (closed form), and at rest it
    is g up in the body."""
    from pydrake.math import RigidTransform, RollPitchYaw

    from hexdrake.systems.imu import MeanImuTruth

    dt = 0.005
    g = np.array([0.0, 0.0, -9.81])
    R0 = RollPitchYaw(0.1, -0.2, 0.3).ToRotationMatrix()
    X0 = RigidTransform(R0, [0.0, 0.0, 0.0])
    truth = MeanImuTruth(0, RigidTransform(), 1.0 / dt, g, X0)
    x0 = np.r_[np.zeros(3), R0.matrix().T @ -g, R0.matrix().ravel(), np.zeros(3), 0.0]
    X = X0.GetAsMatrix4()
    x = truth.sample(x0, dt, X, np.zeros(3), np.zeros(3))  # at rest, tilted
    np.testing.assert_allclose(x[:3], 0.0, atol=1e-15)
    np.testing.assert_allclose(x[3:6], R0.matrix().T @ [0, 0, 9.81], atol=1e-12)
    # a yaw rate 0.5 rad/s, the velocity turning with it and growing 0.2 m/s^2
    v_prev, R_prev = x[15:18], x[6:15].reshape(3, 3)
    v = np.array([0.3, 0.1, 0.0])
    Rz = RollPitchYaw(0.0, 0.0, 0.5 * dt).ToRotationMatrix().matrix()
    X2 = np.eye(4)
    X2[:3, :3] = Rz @ R0.matrix()
    w_W = np.array([0.0, 0.0, 0.5])
    y = truth.sample(x, 2 * dt, X2, w_W, v)
    R_mid = RollPitchYaw(0.0, 0.0, 0.25 * dt).ToRotationMatrix().matrix() @ R0.matrix()
    np.testing.assert_allclose(y[3:6], R_mid.T @ ((v - v_prev) / dt - g), atol=1e-9)
    np.testing.assert_allclose(y[:3], R0.matrix().T @ w_W, atol=1e-9)  # the body-frame rate
    assert not np.allclose(R_prev, X2[:3, :3])


def _ball_with_mean_imu(builder, time_step: float, X0):
    """A free 1 kg ball without gravity on a plant of `time_step`, MeanImuTruth on it feeding a
    noiseless ImuNoise: (plant, body, imu, its ImuParams). The caller sets X0 in the context."""
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
    from pydrake.multibody.tree import SpatialInertia, UnitInertia

    from hexdrake.diagrams.sensors import add_mean_imu_truth
    from hexdrake.systems.imu import ImuNoise

    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=time_step), builder)
    inertia = SpatialInertia(1.0, np.zeros(3), UnitInertia.SolidSphere(0.1))
    body = plant.AddRigidBody("ball", inertia)
    plant.mutable_gravity_field().set_gravity_vector(np.zeros(3))
    plant.Finalize()
    w_true, a_true = add_mean_imu_truth(builder, plant, body, RigidTransform(), 200.0, X0)
    p = ImuParams(gyro_noise_density=0.0, accel_noise_density=0.0, gyro_bias_walk=0.0,
                  accel_bias_walk=0.0)  # fmt: skip
    imu = builder.AddSystem(ImuNoise(p))
    builder.Connect(w_true, imu.GetInputPort("angular_velocity_true"))
    builder.Connect(a_true, imu.GetInputPort("acceleration_true"))
    return plant, body, imu, p


def test_mean_imu_through_its_ports_on_a_spinning_body():
    """MeanImuTruth wired to a discrete plant (8 ms steps; a free body without gravity
    translating and spinning at constant rates) and ImuNoise without noise: each sample holds
    the turn of the plant steps within its 5 ms (none or one: 0 or 1.6 times the spin, the
    plant's state is held between its steps), the samples add up to the plant's turn exactly,
    and the accelerometer at the centre reads nothing."""
    from pydrake.math import RigidTransform
    from pydrake.multibody.math import SpatialVelocity
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import VectorLogSink

    h = 0.008
    builder = DiagramBuilder()
    X0 = RigidTransform([1.0, 2.0, 0.5])
    plant, body, imu, p = _ball_with_mean_imu(builder, h, X0)
    logs = [builder.AddSystem(VectorLogSink(3, 1.0 / p.rate_hz)) for _ in range(2)]
    builder.Connect(imu.GetOutputPort("angular_velocity"), logs[0].get_input_port())
    builder.Connect(imu.GetOutputPort("linear_acceleration"), logs[1].get_input_port())
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    pctx = plant.GetMyMutableContextFromRoot(ctx)
    plant.SetFreeBodyPose(pctx, body, X0)
    plant.SetFreeBodySpatialVelocity(pctx, body, SpatialVelocity(W, V))
    sim.AdvanceTo(2.0)
    log = logs[0].FindLog(ctx)
    keep = slice(3, None)  # (the log reads a sample late; the first spans 1 us less)
    t, w = log.sample_times()[keep], log.data().T[keep]
    step = W[2] * h / (1.0 / p.rate_hz)  # one plant step's turn in one sample's period
    k = np.rint(w[:, 2] / step)
    np.testing.assert_allclose(w[:, 2], k * step, atol=1e-6)  # none or whole steps
    assert set(np.unique(k)) <= {0.0, 1.0} and 0 < k.mean() < 1
    # the samples add up to the plant's turn: the spin over the time, within one plant step
    # (the held poses at the two ends)
    assert np.sum(w[1:, 2]) / p.rate_hz == pytest.approx(W[2] * (t[-1] - t[0]), abs=W[2] * h)
    np.testing.assert_allclose(w[:, :2], 0.0, atol=1e-9)
    a = logs[1].FindLog(ctx).data().T[keep]
    np.testing.assert_allclose(a[1:], 0.0, atol=1e-6)


def test_imu_sampling_is_checked():
    from hexdrake.scenarios import ScenarioError, load_scenario_text

    with pytest.raises(ScenarioError, match="sensors.imu.sampling"):
        load_scenario_text("sensors: {imu: {sampling: averaged}}\n")


def test_mean_imu_on_an_offset_and_turned_sensor_frame():
    """A sensor frame S turned 90 deg about x and 0.1 m / 0.05 m off the body's origin, the
    body spinning about the vertical: its rate is R_BS^T w_B and its specific force the mean
    acceleration of its point over the period less g, in S halfway through the turn (closed
    forms)."""
    from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

    from hexdrake.systems.imu import MeanImuTruth

    dt, wz = 0.005, 0.7
    g = np.array([0.0, 0.0, -9.81])
    R_BS = RotationMatrix(RollPitchYaw(np.pi / 2, 0.0, 0.0)).matrix()
    p_BS = np.array([0.1, 0.0, 0.05])
    truth = MeanImuTruth(0, RigidTransform(RotationMatrix(R_BS), p_BS), 1.0 / dt, g,
                         RigidTransform())  # fmt: skip

    def Rz(a):
        return RollPitchYaw(0.0, 0.0, a).ToRotationMatrix().matrix()

    w_W = np.array([0.0, 0.0, wz])

    def at(t):  # the body's pose and origin velocity (it spins in place)
        X = np.eye(4)
        X[:3, :3] = Rz(wz * t)
        return X

    def v_S(t):
        return np.cross(w_W, Rz(wz * t) @ p_BS)

    t0, t1 = 0.3, 0.3 + dt
    R0 = Rz(wz * t0) @ R_BS
    x = np.r_[np.zeros(6), R0.ravel(), v_S(t0), t0]
    y = truth.sample(x, t1, at(t1), w_W, np.zeros(3))
    np.testing.assert_allclose(y[:3], R_BS.T @ [0.0, 0.0, wz], atol=1e-12)
    R_mid = Rz(wz * (t0 + t1) / 2) @ R_BS
    f = R_mid.T @ ((v_S(t1) - v_S(t0)) / dt - g)
    np.testing.assert_allclose(y[3:6], f, atol=1e-12)
    # the centripetal acceleration of the point 0.1 m out, and g, in the turned frame
    assert np.linalg.norm((v_S(t1) - v_S(t0)) / dt) == pytest.approx(wz**2 * 0.1, rel=1e-4)


def test_a_mean_imu_sample_covers_the_period_before_its_stamp():
    """A continuous plant's free body, started tilted and turned, spins at W; at t = 1 s its
    spin is doubled. ImuNoise's sample stamped t holds the mean over [t - dt, t]: W at 1 s, 2 W
    at 1 s + dt (a sample late: W again), and the first sample reads W, not the start pose's
    turn."""
    from pydrake.math import RigidTransform, RollPitchYaw
    from pydrake.multibody.math import SpatialVelocity
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    X0 = RigidTransform(RollPitchYaw(0.2, -0.1, 1.5), [1.0, 2.0, 0.5])
    plant, body, imu, p = _ball_with_mean_imu(builder, 0.0, X0)
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.get_mutable_integrator().set_target_accuracy(1e-10)
    ctx = sim.get_mutable_context()
    pctx = plant.GetMyMutableContextFromRoot(ctx)
    ictx = imu.GetMyContextFromRoot(ctx)
    plant.SetFreeBodyPose(pctx, body, X0)
    w_W = X0.rotation().matrix() @ W  # W in the start frame: the body's rate W throughout
    plant.SetFreeBodySpatialVelocity(pctx, body, SpatialVelocity(w_W, np.zeros(3)))
    dt = 1.0 / p.rate_hz

    def sample_at(t):
        sim.AdvanceTo(t)
        stamp = imu.GetOutputPort("imu_stamp").Eval(ictx)[0]
        return stamp, imu.GetOutputPort("angular_velocity").Eval(ictx)

    stamp, w = sample_at(1.5 * dt)
    assert stamp == pytest.approx(dt)
    np.testing.assert_allclose(w, W, atol=1e-3)  # (the first period is 1 us short)
    sample_at(1.0)
    R = plant.EvalBodyPoseInWorld(pctx, body).rotation().matrix()
    plant.SetFreeBodySpatialVelocity(pctx, body, SpatialVelocity(2 * R @ W, np.zeros(3)))
    stamp, w = sample_at(1.0 + 0.5 * dt)
    assert stamp == pytest.approx(1.0)
    np.testing.assert_allclose(w, W, atol=1e-6)
    stamp, w = sample_at(1.0 + 1.5 * dt)
    assert stamp == pytest.approx(1.0 + dt)
    np.testing.assert_allclose(w, 2 * W, atol=1e-3)


def test_cross_is_numpy_s_bit_for_bit():
    """MeanImuTruth's cross product (np.cross costs 90 us a call at the IMU's rate) gives
    np.cross's floats exactly, and the right-handed basis."""
    from hexdrake.systems.imu import _cross

    rng = np.random.default_rng(5)
    for _ in range(500):
        a, b = rng.normal(size=3) * 10.0, rng.normal(size=3)
        assert np.array_equal(_cross(a, b), np.cross(a, b))
    np.testing.assert_array_equal(_cross(np.array([1.0, 0, 0]), np.array([0, 1.0, 0])), [0, 0, 1])
    np.testing.assert_array_equal(_cross(np.array([0, 1.0, 0]), np.array([1.0, 0, 0])), [0, 0, -1])
