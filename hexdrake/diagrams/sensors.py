"""Builders that mount hexdrake's simulated sensors on the station (thesis 5.3.1, 5.4).

The RGB-D camera is Drake's RgbdSensor (VTK renderer "vtk") on the robot's `rgbd_optical` frame;
IMU, GNSS, tracking camera and reference localization are hexdrake systems fed by the plant.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    RenderCameraCore,
)
from pydrake.math import RigidTransform
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from hexdrake.localization.params import SensorsConfig, check_sampling

RENDERER = "vtk"


def rgbd_range(params: SensorsConfig) -> tuple[float, float]:
    rng = params.rgbd_range or [0.2, 10.0]  # D435 (5.3.1)
    if len(rng) != 2 or not (0 < rng[0] < rng[1]):
        raise ValueError(f"sensors.rgbd_range must be [near, far] with 0 < near < far m, got {rng}")
    return float(rng[0]), float(rng[1])


def rgbd_cameras(params: SensorsConfig) -> tuple[ColorRenderCamera, DepthRenderCamera]:
    """The D435-class colour and depth cameras (same intrinsics, pixel-aligned)."""
    if params.rgbd_width <= 0 or params.rgbd_height <= 0:
        raise ValueError(
            f"sensors.rgbd_width/height must be positive pixels, got "
            f"{params.rgbd_width} x {params.rgbd_height}"
        )
    near, far = rgbd_range(params)
    info = CameraInfo(params.rgbd_width, params.rgbd_height, np.radians(params.rgbd_fov_y_deg))
    core = RenderCameraCore(RENDERER, info, ClippingRange(0.5 * near, 1.2 * far), RigidTransform())
    return ColorRenderCamera(core, False), DepthRenderCamera(core, DepthRange(near, far))


def camera_intrinsics(params: SensorsConfig) -> np.ndarray:
    """3x3 K of the RGB-D camera, as Drake's CameraInfo defines it."""
    return rgbd_cameras(params)[0].core().intrinsics().intrinsic_matrix()


def make_rgbd_sensor(parent_id, X_PC: RigidTransform, params: SensorsConfig) -> RgbdSensor:
    color, depth = rgbd_cameras(params)
    return RgbdSensor(parent_id, X_PC, color, depth)


def frame_pose_in_body(station, frame_name: str) -> RigidTransform:
    """X_BF of an SDF frame of the robot (e.g. rgbd_optical) in its body link."""
    frame = station.plant.GetFrameByName(frame_name, station.model)
    return frame.GetFixedPoseInBodyFrame()


def add_rgbd_camera(builder, station, params: SensorsConfig, rate_hz: float | None = None,
                    name: str = "rgbd"):  # fmt: skip
    """Drake's RgbdSensor on the robot's `rgbd_optical` frame (needs the station's "vtk" renderer).

    With rate_hz None the sensor is the continuous RgbdSensor: it renders whenever an image is
    evaluated, so a consumer with its own periodic update (the visual odometry) gets the image of
    that very instant. With a rate, it is wrapped in RgbdSensorDiscrete, whose images are held
    for a period (one period late for a consumer updating at the same instants).
    """
    from pydrake.systems.sensors import RgbdSensorDiscrete

    body = station.body
    parent_id = station.plant.GetBodyFrameIdOrThrow(body.index())
    sensor = make_rgbd_sensor(parent_id, frame_pose_in_body(station, "rgbd_optical"), params)
    if rate_hz:
        sensor = RgbdSensorDiscrete(sensor, 1.0 / rate_hz, False)
    sensor.set_name(name)
    builder.AddSystem(sensor)
    builder.Connect(station.scene_graph.get_query_output_port(), sensor.query_object_input_port())
    return sensor


def add_mean_imu_truth(builder, plant, body, X_BS, rate_hz: float, X_WB0, name: str = "imu_truth"):
    """MeanImuTruth on frame X_BS of `body`, fed by the plant's body poses and velocities:
    (angular_velocity_true, acceleration_true) output ports for ImuNoise."""
    from hexdrake.systems.imu import MeanImuTruth

    g = plant.gravity_field().gravity_vector()
    truth = builder.AddSystem(MeanImuTruth(int(body.index()), X_BS, rate_hz, g, X_WB0))
    truth.set_name(name)
    builder.Connect(plant.get_body_poses_output_port(), truth.GetInputPort("body_poses"))
    builder.Connect(
        plant.get_body_spatial_velocities_output_port(),
        truth.GetInputPort("body_spatial_velocities"),
    )
    return truth.GetOutputPort("angular_velocity_true"), truth.GetOutputPort("acceleration_true")


def add_imu(builder, station, params, name: str = "imu"):
    """The true rate and specific force of the `imu` frame (MeanImuTruth with params.sampling
    "mean", Drake's Gyroscope and Accelerometer with "instant"), sampled with noise by ImuNoise."""
    from pydrake.systems.sensors import Accelerometer, Gyroscope

    from hexdrake.systems.imu import ImuNoise
    from hexdrake.systems.stage_timing import timed

    plant, body = station.plant, station.body
    X_BS = frame_pose_in_body(station, "imu")
    check_sampling(params)
    if params.sampling == "mean":
        w_true, a_true = add_mean_imu_truth(builder, plant, body, X_BS, params.rate_hz,
                                            start_pose(station), f"{name}_truth")  # fmt: skip
        noise = builder.AddSystem(timed(ImuNoise)(params))
        noise.set_name(name)
        builder.Connect(w_true, noise.GetInputPort("angular_velocity_true"))
        builder.Connect(a_true, noise.GetInputPort("acceleration_true"))
        return noise
    g = plant.gravity_field().gravity_vector()
    gyro = builder.AddSystem(Gyroscope(body, X_BS))
    accel = builder.AddSystem(Accelerometer(body, X_BS, g))
    gyro.set_name(f"{name}_gyroscope")
    accel.set_name(f"{name}_accelerometer")
    for s in (gyro, accel):
        builder.Connect(plant.get_body_poses_output_port(), s.get_body_poses_input_port())
        builder.Connect(
            plant.get_body_spatial_velocities_output_port(), s.get_body_velocities_input_port()
        )
    builder.Connect(
        plant.get_body_spatial_accelerations_output_port(),
        accel.get_body_accelerations_input_port(),
    )
    from hexdrake.systems.stage_timing import timed

    noise = builder.AddSystem(timed(ImuNoise)(params))
    noise.set_name(name)
    builder.Connect(gyro.get_measurement_output_port(), noise.GetInputPort("angular_velocity_true"))
    builder.Connect(accel.get_measurement_output_port(), noise.GetInputPort("acceleration_true"))
    return noise


@dataclass
class LocalizationSensors:
    """Handles to the systems add_localization_sensors added."""

    true_pose: object  # TruePose: X_WB_true
    imu: object | None  # ImuNoise, None when left out
    tracking: object  # TrackingCamera
    reference: object  # ReferenceLocalization
    gnss: object | None  # GnssSensor when sensors.gnss.enabled
    camera: object | None  # RgbdSensor for the visual odometry
    vo: object | None  # VisualOdometrySystem
    K: np.ndarray | None = None


def start_pose(station) -> RigidTransform:
    """The body's default (start) pose in the world."""
    ctx = station.plant.CreateDefaultContext()
    return station.plant.EvalBodyPoseInWorld(ctx, station.body)


def add_localization_sensors(
    builder, station, scenario, *, vo: bool = True, imu: bool = True
) -> LocalizationSensors:
    """Truth, IMU, tracking camera, reference, GNSS (if enabled), RGB-D camera + visual odometry.

    The visual odometry starts at the body's start pose (the thesis's trials start each
    localization at a known pose); the station must have been built with renderer=True.
    imu=False leaves the IMU out (a source that does not use it: truth, tracking, vo). Every
    sensor system records the wall time of its updates (`stage_times_ms`, thesis Table 4).
    """
    from hexdrake.systems.gnss import GnssSensor
    from hexdrake.systems.reference_localization import ReferenceLocalization, TruePose
    from hexdrake.systems.stage_timing import timed
    from hexdrake.systems.tracking_camera import TrackingCamera
    from hexdrake.systems.visual_odometry_system import VisualOdometrySystem

    s = scenario.sensors
    plant = station.plant
    true_pose = builder.AddSystem(TruePose(station.body.index()))
    true_pose.set_name("true_pose")
    builder.Connect(plant.get_body_poses_output_port(), true_pose.get_input_port(0))
    imu_sys = add_imu(builder, station, s.imu) if imu else None
    tracking = builder.AddSystem(timed(TrackingCamera)(s.tracking))
    tracking.set_name("tracking_camera")
    reference = builder.AddSystem(ReferenceLocalization(s.reference))
    reference.set_name("reference_localization")
    for sys in (tracking, reference):
        builder.Connect(true_pose.GetOutputPort("X_WB_true"), sys.GetInputPort("X_WB_true"))
    gnss = None
    if s.gnss.enabled:
        gnss = builder.AddSystem(GnssSensor(s.gnss))
        gnss.set_name("gnss")
        builder.Connect(true_pose.GetOutputPort("X_WB_true"), gnss.GetInputPort("X_WB_true"))
    camera = vo_sys = K = None
    if vo:
        camera = add_rgbd_camera(builder, station, s, None, "rgbd_vo")
        K = camera_intrinsics(s)
        vo_sys = builder.AddSystem(
            timed(VisualOdometrySystem)(
                scenario.localization.vo, K, frame_pose_in_body(station, "rgbd_optical"),
                start_pose(station), s.vo_rate_hz,
            )
        )  # fmt: skip
        vo_sys.set_name("visual_odometry")
        builder.Connect(camera.color_image_output_port(), vo_sys.GetInputPort("color_image"))
        builder.Connect(camera.depth_image_32F_output_port(), vo_sys.GetInputPort("depth_image"))
    return LocalizationSensors(true_pose, imu_sys, tracking, reference, gnss, camera, vo_sys, K)


def add_localization(builder, station, scenario, sensors: LocalizationSensors,
                     source: str | None = None, name: str | None = None):  # fmt: skip
    """A LocalizationSystem for `source` (default: scenario.localization.source), wired to the
    sensors; its `velocity_command` input is left for the caller (the gait's command)."""
    from hexdrake.systems.localization_system import LocalizationSystem
    from hexdrake.systems.stage_timing import timed

    loc = builder.AddSystem(
        timed(LocalizationSystem)(
            scenario.localization, scenario.sensors, start_pose(station), source
        )
    )
    loc.set_name(name or f"localization_{loc.source}")
    builder.Connect(sensors.true_pose.GetOutputPort("X_WB_true"), loc.GetInputPort("X_WB_true"))
    for port in ("X_WB_tracking", "tracking_stamp"):
        builder.Connect(sensors.tracking.GetOutputPort(port), loc.GetInputPort(port))
    if sensors.imu is not None:
        for port in ("angular_velocity", "linear_acceleration", "imu_stamp"):
            builder.Connect(sensors.imu.GetOutputPort(port), loc.GetInputPort(port))
    if sensors.vo is not None:
        for port in ("X_WB_vo", "vo_tracked", "vo_stamp"):
            builder.Connect(sensors.vo.GetOutputPort(port), loc.GetInputPort(port))
    if sensors.gnss is not None:
        for port in ("gnss_position", "gnss_valid", "gnss_stamp"):
            builder.Connect(sensors.gnss.GetOutputPort(port), loc.GetInputPort(port))
    return loc
