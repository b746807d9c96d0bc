"""Sensor systems driven through their ports on a free body; noise statistics vs parameters."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import SpatialInertia, UnitInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from hexdrake.localization.params import (
    GnssParams,
    ImuParams,
    ReferenceParams,
    TrackingCameraParams,
)
from hexdrake.localization.sensor_models import (
    imu_step,
    reference_initial_error,
    reference_step,
    tracking_constants,
)
from hexdrake.systems.gnss import GnssSensor
from hexdrake.systems.imu import ImuNoise
from hexdrake.systems.reference_localization import ReferenceLocalization, TruePose, pose_to_pq
from hexdrake.systems.tracking_camera import TrackingCamera

V = np.array([0.2, 0.1, 0.0])  # m/s, constant body velocity
W = np.array([0.0, 0.0, 0.3])  # rad/s, constant spin about the principal z axis
DURATION = 20.0  # s


@pytest.fixture(scope="module")
def run():
    """A free sphere without gravity, translating and spinning at constant rates, with sensors."""
    imu_p = ImuParams(gyro_bias_walk=0.0, accel_bias_walk=0.0)
    gnss_p = GnssParams(enabled=True, rate_hz=5.0, noise_sigma=0.5, vertical_noise_sigma=0.8,
                        bias_sigma=0.0, dropout_rate=0.05, dropout_mean_s=2.0,
                        outlier_probability=0.05, outlier_sigma=20.0)  # fmt: skip
    trk_p = TrackingCameraParams(scale_error_sigma=0.05, position_walk=0.0, yaw_drift_sigma=0.0,
                                 yaw_walk=0.0, position_noise_sigma=0.0)  # fmt: skip
    ref_p = ReferenceParams(error_time_constant=0.0)  # white, for a short run
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.005), builder)
    body = plant.AddRigidBody(
        "ball", SpatialInertia(1.0, np.zeros(3), UnitInertia.SolidSphere(0.1))
    )
    plant.mutable_gravity_field().set_gravity_vector(np.zeros(3))
    plant.Finalize()

    from pydrake.systems.sensors import Accelerometer, Gyroscope

    gyro = builder.AddSystem(Gyroscope(body, RigidTransform()))
    accel = builder.AddSystem(Accelerometer(body, RigidTransform(), np.zeros(3)))
    for s in (gyro, accel):
        builder.Connect(plant.get_body_poses_output_port(), s.get_body_poses_input_port())
        builder.Connect(plant.get_body_spatial_velocities_output_port(),
                        s.get_body_velocities_input_port())  # fmt: skip
    builder.Connect(plant.get_body_spatial_accelerations_output_port(),
                    accel.get_body_accelerations_input_port())  # fmt: skip
    imu = builder.AddSystem(ImuNoise(imu_p))
    builder.Connect(gyro.get_measurement_output_port(), imu.GetInputPort("angular_velocity_true"))
    builder.Connect(accel.get_measurement_output_port(), imu.GetInputPort("acceleration_true"))
    truth = builder.AddSystem(TruePose(body.index()))
    builder.Connect(plant.get_body_poses_output_port(), truth.get_input_port(0))
    sensors = {
        "gnss": builder.AddSystem(GnssSensor(gnss_p)),
        "tracking": builder.AddSystem(TrackingCamera(trk_p)),
        "reference": builder.AddSystem(ReferenceLocalization(ref_p)),
    }
    for s in sensors.values():
        builder.Connect(truth.GetOutputPort("X_WB_true"), s.GetInputPort("X_WB_true"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    pctx = plant.GetMyMutableContextFromRoot(ctx)
    plant.SetFreeBodyPose(pctx, body, RigidTransform([1.0, 2.0, 0.5]))
    from pydrake.multibody.math import SpatialVelocity

    plant.SetFreeBodySpatialVelocity(pctx, body, SpatialVelocity(W, V))
    sim.Initialize()
    logs = {k: [] for k in ("imu", "gnss", "tracking", "reference", "truth")}
    stamps = {k: -1.0 for k in ("imu", "gnss", "tracking", "reference")}
    port = {"imu": "imu_stamp", "gnss": "gnss_stamp", "tracking": "tracking_stamp",
            "reference": "reference_stamp"}  # fmt: skip
    dt = 1 / 200
    for k in range(1, int(DURATION / dt) + 1):
        sim.AdvanceTo(k * dt)
        for name in stamps:
            sys = imu if name == "imu" else sensors[name]
            sc = sys.GetMyContextFromRoot(ctx)
            st = sys.GetOutputPort(port[name]).Eval(sc)[0]
            if st <= stamps[name]:
                continue
            stamps[name] = st
            X_true = truth.GetOutputPort("X_WB_true").Eval(truth.GetMyContextFromRoot(ctx))
            if name == "imu":
                logs[name].append(np.r_[sys.GetOutputPort("angular_velocity").Eval(sc),
                                        sys.GetOutputPort("linear_acceleration").Eval(sc)])  # fmt: skip
            elif name == "gnss":
                logs[name].append(np.r_[st, sys.GetOutputPort("gnss_valid").Eval(sc),
                                        sys.GetOutputPort("gnss_position").Eval(sc),
                                        X_true.translation()])  # fmt: skip
            else:
                p, q = pose_to_pq(sys.GetOutputPort(f"X_WB_{name}").Eval(sc))
                pt, qt_ = pose_to_pq(X_true)
                logs[name].append(np.r_[st, p, q, pt, qt_])
    params = dict(imu=imu_p, gnss=gnss_p, tracking=trk_p, reference=ref_p)
    return {k: np.array(v) for k, v in logs.items() if v}, params


def _within(value, expect, rel):
    return abs(value - expect) <= rel * expect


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


def test_gnss_noise_dropouts_and_outliers(run):
    logs, prm = run
    g = prm["gnss"]
    fixes = logs["gnss"]
    assert len(fixes) == pytest.approx(DURATION * g.rate_hz, abs=2)
    valid = fixes[fixes[:, 1] > 0.5]
    err = valid[:, 2:5] - valid[:, 5:8]
    inl = np.linalg.norm(err, axis=1) < 5.0
    frac_out = 1 - inl.mean()
    assert frac_out == pytest.approx(g.outlier_probability, abs=0.05)
    assert _within(err[inl, :2].std(), g.noise_sigma, 0.2)
    assert _within(err[inl, 2].std(), g.vertical_noise_sigma, 0.25)
    assert 0.0 < 1 - len(valid) / len(fixes) < 0.4  # some fixes lost in dropouts


def test_tracking_camera_drift_proportional_to_distance(run):
    logs, prm = run
    trk = logs["tracking"]
    assert len(trk) == pytest.approx(DURATION * 200, abs=2)
    scale, _ = tracking_constants(prm["tracking"])
    travelled = np.linalg.norm(trk[:, 8:11] - trk[0, 8:11], axis=1)
    err = np.linalg.norm(trk[:, 1:4] - trk[:, 8:11], axis=1)
    np.testing.assert_allclose(err[1:], abs(scale) * travelled[1:], rtol=1e-6, atol=1e-9)
    ang = [RotationMatrix(pose_to_quat(r[4:8])).inverse().multiply(
        RotationMatrix(pose_to_quat(r[11:15]))).ToAngleAxis().angle() for r in trk[::200]]  # fmt: skip
    assert np.std(ang) < 0.01 and np.mean(ang) < 0.01


def pose_to_quat(q_xyzw):
    from pydrake.common.eigen_geometry import Quaternion

    return Quaternion(np.r_[q_xyzw[3], q_xyzw[:3]])


def test_reference_noise_about_1cm(run):
    logs, prm = run
    ref = logs["reference"]
    assert len(ref) == pytest.approx(DURATION * 20, abs=2)
    err = ref[:, 1:4] - ref[:, 8:11]
    p = prm["reference"]
    assert _within(err.std(), np.hypot(p.position_error_sigma, p.position_noise_sigma), 0.12)
    assert np.abs(err.mean(0)).max() < 0.003


def test_reference_error_is_slowly_varying():
    p = ReferenceParams()
    e = reference_initial_error(p)
    errs = []
    for k in range(20000):
        _, _, e = reference_step(p, e, np.zeros(3), np.array([0, 0, 0, 1.0]), k)
        errs.append(e)
    errs = np.array(errs)
    assert _within(errs.std(), p.position_error_sigma, 0.15)
    phi = np.exp(-1 / (p.rate_hz * p.error_time_constant))
    lag1 = np.mean([np.corrcoef(errs[:-1, i], errs[1:, i])[0, 1] for i in range(3)])
    assert lag1 == pytest.approx(phi, abs=0.02)
