"""The tracked platform (issue 12): the tracked robot of models/make_tracked.py on the world, its
rotating LMS151 (LidarSensor, ray cast against the world's grids), the sweeps deskewed with the
pose estimate (SweepDeskewer) into the mapper's `point_cloud` input (CloudMapperSystem).

Fidelity `kinematic` moves it by the command over the floor (KinematicTracked); `dynamic` is
the contact simulation: a discrete MultibodyPlant whose compliant road wheels roll on the rigid
terrain, each driven by a PD actuator with no position gain (a speed controller, torque-limited)
whose targets TrackDrive computes from the same velocity_command. The tracks skid on turns, so
the wheels' odometry drifts from the truth.
"""

from dataclasses import dataclass

from pydrake.geometry import Meshcat, SceneGraph
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.primitives import PassThrough
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from hexdrake.diagrams.platforms import Station
from hexdrake.diagrams.world import add_world
from hexdrake.localization.params import check_sampling
from hexdrake.locomotion.skid_steer import KinematicTracked, TrackedState
from hexdrake.models import TRACKED_SDF
from hexdrake.scenarios import Scenario
from hexdrake.systems.cloud_mapper_system import CloudMapperSystem, mount_frame
from hexdrake.systems.kinematic_tracked import KinematicTrackedSystem
from hexdrake.systems.lidar_sensor import LidarSensor
from hexdrake.systems.localization_system import LocalizationSystem
from hexdrake.systems.stage_timing import timed
from hexdrake.systems.sweep_deskewer import SweepDeskewer
from hexdrake.systems.tracked_localization import TrackedLocalizationSystem

KINEMATIC_PERIOD_S = 0.02  # s, 50 Hz body update (the LIDAR's scan rate)


@dataclass
class TrackedParts:
    plant: MultibodyPlant  # geometry source only at the kinematic fidelity
    scene_graph: SceneGraph
    model: object
    body: object
    robot: object  # KinematicTrackedSystem, or TrackDrive (dynamic)
    lidar: LidarSensor | None
    deskewer: SweepDeskewer | None
    terrain: object
    meshcat: Meshcat | None = None
    body_geometries: tuple = ()  # the hull's collision geometry (dynamic)


def start_pose(robot: KinematicTracked, start) -> RigidTransform:
    R, p = robot.body_pose(TrackedState(*[float(v) for v in start]))
    return RigidTransform(RotationMatrix(R), p)


WHEEL_TORQUE = 12.0  # N m, a road wheel's motor limit (30 kg up 30 deg needs ~1.5 N m a wheel)
WHEEL_DAMPING = 15.0  # N m s / rad, speed gain of the wheel actuators
SERVO_GAINS = (40.0, 2.0)  # N m / rad, N m s / rad, the LIDAR servo's PD
SERVO_TORQUE = 5.0  # N m
DROP_HEIGHT = 0.005  # m, start above the ground so no wheel starts inside it


def add_station(builder, scenario: Scenario, fidelity: str, source: str) -> Station:
    if fidelity == "dynamic":
        return _add_dynamic_station(builder, scenario, source)
    params = scenario.robot.tracked
    scene_graph = builder.AddSystem(SceneGraph())
    scene_graph.set_name("scene_graph")
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    terrain = add_world(plant, scenario)
    model = Parser(plant).AddModels(str(TRACKED_SDF))[0]
    plant.Finalize()
    body = plant.GetBodyByName("body", model)
    _check_start(scenario, terrain)
    kin = KinematicTracked(params, terrain.height_at)
    X_WB0 = start_pose(kin, scenario.robot.start)
    plant.SetDefaultFloatingBaseBodyPose(body, X_WB0)
    robot = builder.AddSystem(
        timed(KinematicTrackedSystem)(
            kin, plant, model, body, scenario.robot.start, KINEMATIC_PERIOD_S
        )
    )
    robot.set_name("kinematic_tracked")
    to_pose = builder.AddSystem(MultibodyPositionToGeometryPose(plant))
    to_pose.set_name("position_to_geometry_pose")
    builder.Connect(robot.GetOutputPort("q"), to_pose.get_input_port())
    builder.Connect(
        to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id())
    )
    X_WB_true = robot.GetOutputPort("X_WB_true")
    parts = TrackedParts(plant, scene_graph, model, body, robot, None, None, terrain)
    # the command reaches the robot, its wheels' odometry and the kinematic IMU
    command = builder.AddSystem(PassThrough(2))
    command.set_name("velocity_command")
    builder.Connect(command.get_output_port(), robot.GetInputPort("velocity_command"))
    return _add_sensors(builder, scenario, fidelity, source, parts, X_WB0, X_WB_true,
                        command.get_input_port(), robot,
                        command=command.get_output_port())  # fmt: skip


def _add_sensors(builder, scenario, fidelity, source, parts, X_WB0, X_WB_true, velocity_input,
                 drive, command=None) -> Station:  # fmt: skip
    """The localization, the LIDAR and its deskewer on a station's true pose; `command`: the
    velocity command's output (kinematic), None for the dynamic plant."""
    params = scenario.robot.tracked
    terrain, scene_graph = parts.terrain, parts.scene_graph
    p_BS = params.lidar_mount
    lidar = builder.AddSystem(
        timed(LidarSensor)(
            params.lidar, terrain, p_BS, scenario.mapping.sensor_range, ceiling=terrain.ceiling
        )  # fmt: skip
    )
    lidar.set_name("lidar")
    builder.Connect(X_WB_true, lidar.GetInputPort("X_WB"))
    loc_stage = [lidar]
    if source == "truth":
        localization = builder.AddSystem(
            timed(LocalizationSystem)(scenario.localization, scenario.sensors, X_WB0, source)
        )
    else:
        max_range = min(params.lidar.max_range, scenario.mapping.sensor_range)
        localization = builder.AddSystem(
            timed(TrackedLocalizationSystem)(
                scenario.localization, scenario.sensors, params, X_WB0, source, max_range
            )  # fmt: skip
        )
        odometry, imu = _add_odometry_and_imu(builder, scenario, parts, X_WB_true, command, X_WB0)
        for port in ("track_twist", "track_stamp"):
            builder.Connect(odometry.GetOutputPort(port), localization.GetInputPort(port))
        for port in ("angular_velocity", "linear_acceleration", "imu_stamp"):
            builder.Connect(imu.GetOutputPort(port), localization.GetInputPort(port))
        if source == "lidar":
            builder.Connect(
                lidar.GetOutputPort("lidar_sweep"), localization.GetInputPort("lidar_sweep")
            )
        loc_stage = [localization, lidar, odometry, imu]
    localization.set_name(f"localization_{source}")
    builder.Connect(X_WB_true, localization.GetInputPort("X_WB_true"))
    deskewer = builder.AddSystem(SweepDeskewer(params.lidar, p_BS))
    deskewer.set_name("sweep_deskewer")
    builder.Connect(lidar.GetOutputPort("lidar_sweep"), deskewer.GetInputPort("lidar_sweep"))
    builder.Connect(
        localization.GetOutputPort("pose_estimate"), deskewer.GetInputPort("pose_estimate")
    )
    parts.lidar, parts.deskewer = lidar, deskewer
    return Station(
        platform="tracked",
        fidelity=fidelity,
        source=source,
        velocity_command=velocity_input,
        X_WB_true=X_WB_true,
        localization=localization,
        map_input=deskewer.GetOutputPort("point_cloud"),
        map_input_name="point_cloud",
        mapper_system=CloudMapperSystem,
        mapper_args=(mount_frame(p_BS),),
        terrain=terrain,
        scene_graph=scene_graph,
        stages={"localization": loc_stage, "following": [drive]},
        parts=parts,
    )


def _add_dynamic_station(builder, scenario: Scenario, source: str) -> Station:
    from pydrake.multibody.plant import AddMultibodyPlant

    from hexdrake.diagrams.world import dynamic_plant_config

    plant, scene_graph = AddMultibodyPlant(dynamic_plant_config(scenario), builder)
    terrain = add_world(plant, scenario)
    model = add_dynamic_model(plant, scenario.robot.tracked)
    plant.Finalize()
    return finish_dynamic(builder, scenario, source, plant, scene_graph, terrain, model)


def add_dynamic_model(plant, params, name: str | None = None):
    """The robot's model instance (named `name`) with its wheel motors and LIDAR servo, on a
    discrete plant before Finalize."""
    from pydrake.multibody.tree import PdControllerGains

    parser = Parser(plant, name) if name else Parser(plant)
    model = parser.AddModels(str(TRACKED_SDF))[0]
    # actuators in TrackDrive's order: wheels left 0..n-1, right 0..n-1, then the LIDAR servo
    for side in ("left", "right"):
        for k in range(params.wheels_per_side):
            joint = plant.GetJointByName(f"wheel_{side}_{k}_axle", model)
            act = plant.AddJointActuator(f"wheel_{side}_{k}_motor", joint, WHEEL_TORQUE)
            act.set_controller_gains(PdControllerGains(p=0.0, d=WHEEL_DAMPING))
    servo = plant.AddJointActuator(
        "lidar_servo_motor", plant.GetJointByName("lidar_servo", model), SERVO_TORQUE
    )
    servo.set_controller_gains(PdControllerGains(p=SERVO_GAINS[0], d=SERVO_GAINS[1]))
    return model


def finish_dynamic(builder, scenario: Scenario, source: str, plant, scene_graph, terrain,
                   model) -> Station:  # fmt: skip
    """The model instance of a finalized discrete plant made a station: its links kept from
    colliding with each other, TrackDrive on its desired-state input, its start pose (dropped
    DROP_HEIGHT), the sensors and localization (a team's plant holds several)."""
    from pydrake.geometry import CollisionFilterDeclaration

    from hexdrake.systems.reference_localization import TruePose
    from hexdrake.systems.track_drive import TrackDrive

    params = scenario.robot.tracked
    bodies = [plant.get_body(i) for i in plant.GetBodyIndices(model)]
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeWithin(plant.CollectRegisteredGeometries(bodies))
    )
    body = plant.GetBodyByName("body", model)
    _check_start(scenario, terrain)
    kin = KinematicTracked(params, terrain.height_at)
    X_WB0 = start_pose(kin, scenario.robot.start)
    X_drop = RigidTransform(X_WB0.rotation(), X_WB0.translation() + [0.0, 0.0, DROP_HEIGHT])
    plant.SetDefaultFloatingBaseBodyPose(body, X_drop)
    drive = builder.AddSystem(timed(TrackDrive)(params))
    drive.set_name("track_drive")
    builder.Connect(drive.GetOutputPort("desired_state"), plant.get_desired_state_input_port(model))
    true_pose = builder.AddSystem(TruePose(body.index()))
    true_pose.set_name("true_pose")
    builder.Connect(plant.get_body_poses_output_port(), true_pose.get_input_port(0))
    parts = TrackedParts(
        plant, scene_graph, model, body, drive, None, None, terrain,
        body_geometries=tuple(plant.GetCollisionGeometriesForBody(body)),
    )  # fmt: skip
    return _add_sensors(builder, scenario, "dynamic", source, parts, X_WB0,
                        true_pose.GetOutputPort("X_WB_true"),
                        drive.GetInputPort("velocity_command"), drive)  # fmt: skip


def _add_odometry_and_imu(builder, scenario: Scenario, parts: TrackedParts, X_WB_true, command,
                          X_WB0):  # fmt: skip
    """The tracks' odometry and the IMU (ImuNoise over the true rate and specific force: at the
    dynamic fidelity MeanImuTruth's means over each sample on the hull, or Drake's Gyroscope and
    Accelerometer with `sensors.imu.sampling: instant`; KinematicImuTruth at the kinematic
    one)."""
    from hexdrake.systems.imu import ImuNoise
    from hexdrake.systems.track_odometry import TrackOdometry

    params = scenario.robot.tracked
    imu = builder.AddSystem(timed(ImuNoise)(scenario.sensors.imu))
    imu.set_name("imu")
    if command is not None:
        from hexdrake.systems.kinematic_imu import KinematicImuTruth

        odometry = builder.AddSystem(TrackOdometry(params))
        builder.Connect(command, odometry.GetInputPort("velocity_command"))
        truth = builder.AddSystem(KinematicImuTruth(KINEMATIC_PERIOD_S, X_WB0, params.wheel_radius))
        truth.set_name("imu_truth")
        builder.Connect(X_WB_true, truth.GetInputPort("X_WB_true"))
        w_true = truth.GetOutputPort("angular_velocity_true")
        a_true = truth.GetOutputPort("acceleration_true")
    else:
        from pydrake.systems.sensors import Accelerometer, Gyroscope

        plant, body = parts.plant, parts.body
        odometry = builder.AddSystem(TrackOdometry(params, plant, parts.model))
        builder.Connect(plant.get_state_output_port(), odometry.GetInputPort("plant_state"))
        check_sampling(scenario.sensors.imu)
        if scenario.sensors.imu.sampling == "mean":
            from hexdrake.diagrams.sensors import add_mean_imu_truth

            w_true, a_true = add_mean_imu_truth(builder, plant, body, RigidTransform(),
                                                scenario.sensors.imu.rate_hz, X_WB0)  # fmt: skip
            odometry.set_name("track_odometry")
            builder.Connect(w_true, imu.GetInputPort("angular_velocity_true"))
            builder.Connect(a_true, imu.GetInputPort("acceleration_true"))
            return odometry, imu
        gyro = builder.AddSystem(Gyroscope(body, RigidTransform()))
        accel = builder.AddSystem(
            Accelerometer(body, RigidTransform(), plant.gravity_field().gravity_vector())
        )
        gyro.set_name("imu_gyroscope")
        accel.set_name("imu_accelerometer")
        for s in (gyro, accel):
            builder.Connect(plant.get_body_poses_output_port(), s.get_body_poses_input_port())
            builder.Connect(
                plant.get_body_spatial_velocities_output_port(), s.get_body_velocities_input_port()
            )
        builder.Connect(
            plant.get_body_spatial_accelerations_output_port(),
            accel.get_body_accelerations_input_port(),
        )
        w_true = gyro.get_measurement_output_port()
        a_true = accel.get_measurement_output_port()
    odometry.set_name("track_odometry")
    builder.Connect(w_true, imu.GetInputPort("angular_velocity_true"))
    builder.Connect(a_true, imu.GetInputPort("acceleration_true"))
    return odometry, imu


def _check_start(scenario: Scenario, terrain) -> None:
    x, y, _ = scenario.robot.start
    xmin, ymin, xmax, ymax = terrain.extent
    if not (xmin <= x < xmax and ymin <= y < ymax):
        raise ValueError(
            f"robot.start {list(scenario.robot.start)} is outside the terrain, which covers "
            f"x {xmin:g}..{xmax:g} m, y {ymin:g}..{ymax:g} m"
        )


def lidar_stats(station: Station, root_context) -> dict:
    """metrics.json `lidar`: the ray casting's wall time per sweep (the scans of a sweep
    summed), the LIDAR odometry's registration time per sweep and its counts."""
    import numpy as np

    parts = station.parts
    n = parts.lidar.params.scans_per_sweep()
    scans = np.asarray(parts.lidar.scan_ms, dtype=float)
    k = len(scans) // n
    out = {"sweeps": k, "empty_sweeps": parts.deskewer.empty_sweeps}
    if k:
        per = scans[: k * n].reshape(k, n).sum(axis=1)
        out.update(cast_ms_per_sweep_mean=round(float(per.mean()), 2),
                   cast_ms_per_sweep_max=round(float(per.max()), 2))  # fmt: skip
    loc = station.localization
    if isinstance(loc, TrackedLocalizationSystem):
        reg = np.asarray(loc.register_ms, dtype=float)
        if reg.size:
            out.update(registration_ms_mean=round(float(reg.mean()), 2),
                       registration_ms_max=round(float(reg.max()), 2))  # fmt: skip
        lo = loc.lidar_odometry(loc.GetMyContextFromRoot(root_context))
        if lo is not None:
            out.update(
                registered=lo.sweeps, skipped=lo.skipped, refused=lo.refused,
                discarded=lo.discarded, keyframes=lo.keyframes,
            )  # fmt: skip
    return out


# -- a team's robot (issue 14; hexdrake.diagrams.team) -------------------------------------------
def team_box(robot) -> tuple:
    """Its box for a teammate's LIDAR (a RobotConfig's): (centre in B, half-sides), m (B sits
    wheel_radius above the ground)."""
    params = robot.tracked
    return ((0.0, 0.0, params.height / 2 - params.wheel_radius),
            (params.length / 2, params.width / 2, params.height / 2))  # fmt: skip


def add_team_model(plant, name: str, scenario: Scenario, fidelity: str = "kinematic"):
    """The robot's model instance, named `name`, on a team's plant (before Finalize); with its
    motors at the dynamic fidelity."""
    if fidelity == "dynamic":
        return add_dynamic_model(plant, scenario.robot.tracked, name)
    return Parser(plant, name).AddModels(str(TRACKED_SDF))[0]


def set_team_start(plant, model, scenario: Scenario, terrain) -> None:
    """The model's default pose at the robot's start (on the team's finalized plant)."""
    _check_start(scenario, terrain)
    kin = KinematicTracked(scenario.robot.tracked, terrain.height_at)
    body = plant.GetBodyByName("body", model)
    plant.SetDefaultFloatingBaseBodyPose(body, start_pose(kin, scenario.robot.start))


def add_team_station(builder, scenario: Scenario, source: str, plant, scene_graph, terrain,
                     model, fidelity: str = "kinematic"):  # fmt: skip
    """A team's tracked robot on the shared plant: (its Station, its `q` output for the plant's
    positions at the kinematic fidelity, None at the dynamic one, where the plant moves it).
    Its LIDAR's `other_robots` input is left for the team to connect (station.parts.lidar)."""
    if fidelity == "dynamic":
        return finish_dynamic(builder, scenario, source, plant, scene_graph, terrain, model), None
    params = scenario.robot.tracked
    body = plant.GetBodyByName("body", model)
    kin = KinematicTracked(params, terrain.height_at)
    X_WB0 = start_pose(kin, scenario.robot.start)
    robot = builder.AddSystem(
        timed(KinematicTrackedSystem)(
            kin, plant, model, body, scenario.robot.start, KINEMATIC_PERIOD_S
        )
    )
    robot.set_name("kinematic_tracked")
    parts = TrackedParts(plant, scene_graph, model, body, robot, None, None, terrain)
    command = builder.AddSystem(PassThrough(2))
    command.set_name("velocity_command")
    builder.Connect(command.get_output_port(), robot.GetInputPort("velocity_command"))
    station = _add_sensors(builder, scenario, "kinematic", source, parts, X_WB0,
                           robot.GetOutputPort("X_WB_true"), command.get_input_port(), robot,
                           command=command.get_output_port())  # fmt: skip
    return station, robot.GetOutputPort("q")
