"""The sensor rig shared by the per-sensor test modules: a free body translating and spinning at
constant rates with every localization sensor on it, run once per session (see conftest.py)."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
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
from hexdrake.systems.gnss import GnssSensor
from hexdrake.systems.imu import ImuNoise
from hexdrake.systems.reference_localization import ReferenceLocalization, TruePose, pose_to_pq
from hexdrake.systems.tracking_camera import TrackingCamera

V = np.array([0.2, 0.1, 0.0])  # m/s, constant body velocity
W = np.array([0.0, 0.0, 0.3])  # rad/s, constant spin about the principal z axis
DURATION = 20.0  # s


def add_free_ball_with_imu(builder, imu_params: ImuParams):
    """A free 1 kg sphere without gravity, Drake's gyroscope and accelerometer on it feeding an
    ImuNoise, and its TruePose: returns (plant, body, imu, truth). The caller sets the pose and
    spatial velocity in the context."""
    from pydrake.systems.sensors import Accelerometer, Gyroscope

    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.005), builder)
    body = plant.AddRigidBody(
        "ball", SpatialInertia(1.0, np.zeros(3), UnitInertia.SolidSphere(0.1))
    )
    plant.mutable_gravity_field().set_gravity_vector(np.zeros(3))
    plant.Finalize()
    gyro = builder.AddSystem(Gyroscope(body, RigidTransform()))
    accel = builder.AddSystem(Accelerometer(body, RigidTransform(), np.zeros(3)))
    for s in (gyro, accel):
        builder.Connect(plant.get_body_poses_output_port(), s.get_body_poses_input_port())
        builder.Connect(plant.get_body_spatial_velocities_output_port(),
                        s.get_body_velocities_input_port())  # fmt: skip
    builder.Connect(plant.get_body_spatial_accelerations_output_port(),
                    accel.get_body_accelerations_input_port())  # fmt: skip
    imu = builder.AddSystem(ImuNoise(imu_params))
    builder.Connect(gyro.get_measurement_output_port(), imu.GetInputPort("angular_velocity_true"))
    builder.Connect(accel.get_measurement_output_port(), imu.GetInputPort("acceleration_true"))
    truth = builder.AddSystem(TruePose(body.index()))
    builder.Connect(plant.get_body_poses_output_port(), truth.get_input_port(0))
    return plant, body, imu, truth


@pytest.fixture(scope="session")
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
    plant, body, imu, truth = add_free_ball_with_imu(builder, imu_p)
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


def pose_to_quat(q_xyzw):
    from pydrake.common.eigen_geometry import Quaternion

    return Quaternion(np.r_[q_xyzw[3], q_xyzw[:3]])
