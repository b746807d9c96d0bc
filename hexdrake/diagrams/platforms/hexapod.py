"""The hexapod platform: the PhantomX with its gait (dynamic) or the kinematic walker, the D435
depth camera for the map, and the tracking camera / visual odometry / IMU localization."""

from pydrake.math import RigidTransform

from hexdrake.diagrams.platforms import Station
from hexdrake.diagrams.sensors import (
    add_rgbd_camera,
    frame_pose_in_body,
    rgbd_cameras,
    start_pose,
)
from hexdrake.scenarios import Scenario
from hexdrake.systems.elevation_mapper_system import ElevationMapperSystem
from hexdrake.systems.localization_system import LocalizationSystem
from hexdrake.systems.stage_timing import timed


def add_station(builder, scenario: Scenario, fidelity: str, source: str) -> Station:
    if fidelity == "kinematic" and source == "vo_fused":
        raise ValueError(
            "localization source vo_fused needs the IMU of the dynamic simulation; use "
            "--fidelity dynamic, or truth / tracking / vo with the kinematic fidelity"
        )
    sensors = scenario.sensors
    stages: dict[str, list] = {"localization": [], "following": []}
    if fidelity == "dynamic":
        from hexdrake.diagrams.hexapod import add_hexapod_station
        from hexdrake.diagrams.sensors import add_localization, add_localization_sensors

        use_vo = source in ("vo", "vo_fused")
        parts = add_hexapod_station(builder, scenario, None, renderer=True)
        loc_sensors = add_localization_sensors(
            builder, parts, scenario, vo=use_vo, imu=source == "vo_fused"
        )
        localization = add_localization(builder, parts, scenario, loc_sensors, source)
        X_WB_true = loc_sensors.true_pose.GetOutputPort("X_WB_true")
        velocity_input = parts.gait.GetInputPort("velocity_command")
        camera = loc_sensors.camera
        # The stage's main system first (its rate is the row's rate in Table 4).
        stages["localization"] += {
            "truth": [],
            "tracking": [loc_sensors.tracking],
            "vo": [loc_sensors.vo],
            "vo_fused": [loc_sensors.vo, loc_sensors.imu],
        }[source]
        stages["following"].append(parts.gait)
    else:
        from hexdrake.diagrams.kinematic import add_kinematic_station

        parts = add_kinematic_station(builder, scenario, None, renderer=True)
        X_WB_true = parts.X_WB_true_output
        velocity_input = parts.velocity_command_input
        localization, camera, vo, tracking = _add_kinematic_localization(
            builder, parts, scenario, source, X_WB_true
        )
        stages["localization"] += [vo] if vo is not None else [tracking]
        stages["following"].append(parts.robot)
    stages["localization"].append(localization)
    if camera is None:
        camera = add_rgbd_camera(builder, parts, sensors, None, "rgbd_map")
    _, depth_camera = rgbd_cameras(sensors)
    return Station(
        platform="hexapod",
        fidelity=fidelity,
        source=source,
        velocity_command=velocity_input,
        X_WB_true=X_WB_true,
        localization=localization,
        map_input=camera.depth_image_32F_output_port(),
        map_input_name="depth_image",
        mapper_system=ElevationMapperSystem,
        mapper_args=(depth_camera.core().intrinsics(), frame_pose_in_body(parts, "rgbd_optical")),
        terrain=parts.terrain,
        scene_graph=parts.scene_graph,
        stages=stages,
        parts=parts,
    )


def _add_kinematic_localization(builder, station, scenario, source, X_WB_true):
    """Truth, tracking camera and visual odometry fed by the kinematic body pose (no IMU)."""
    from hexdrake.systems.tracking_camera import TrackingCamera

    s = scenario.sensors
    X_WB0: RigidTransform = start_pose(station)
    localization = builder.AddSystem(LocalizationSystem(scenario.localization, s, X_WB0, source))
    localization.set_name(f"localization_{source}")
    builder.Connect(X_WB_true, localization.GetInputPort("X_WB_true"))
    tracking = builder.AddSystem(timed(TrackingCamera)(s.tracking))
    tracking.set_name("tracking_camera")
    builder.Connect(X_WB_true, tracking.GetInputPort("X_WB_true"))
    for port in ("X_WB_tracking", "tracking_stamp"):
        builder.Connect(tracking.GetOutputPort(port), localization.GetInputPort(port))
    camera = vo = None
    if source == "vo":
        from hexdrake.diagrams.sensors import camera_intrinsics
        from hexdrake.systems.visual_odometry_system import VisualOdometrySystem

        camera = add_rgbd_camera(builder, station, s, None, "rgbd_vo")
        vo = builder.AddSystem(
            timed(VisualOdometrySystem)(
                scenario.localization.vo,
                camera_intrinsics(s),
                frame_pose_in_body(station, "rgbd_optical"),
                X_WB0,
                s.vo_rate_hz,
            )
        )
        vo.set_name("visual_odometry")
        builder.Connect(camera.color_image_output_port(), vo.GetInputPort("color_image"))
        builder.Connect(camera.depth_image_32F_output_port(), vo.GetInputPort("depth_image"))
        for port in ("X_WB_vo", "vo_tracked", "vo_stamp"):
            builder.Connect(vo.GetOutputPort(port), localization.GetInputPort(port))
    return localization, camera, vo, tracking


# -- a team's robot (issue 14; hexdrake.diagrams.team) -------------------------------------------
# Its box for a teammate's LIDAR (body frame; the legs' reach): centre, half-sides, m
TEAM_BOX = ((0.0, 0.0, -0.03), (0.22, 0.24, 0.08))


def team_box(robot) -> tuple:
    """Its box for a teammate's LIDAR: (centre in B, half-sides), m."""
    return TEAM_BOX


def add_team_model(plant, name: str, scenario: Scenario, fidelity: str = "kinematic"):
    """The robot's model instance, named `name`, on a team's plant (before Finalize)."""
    from pydrake.multibody.parsing import Parser

    from hexdrake.diagrams.hexapod import HEXAPOD_SDF

    return Parser(plant, name).AddModels(str(HEXAPOD_SDF))[0]


def set_team_start(plant, model, scenario: Scenario, terrain) -> None:
    """The model's default pose at the robot's start (on the team's finalized plant)."""
    from hexdrake.diagrams.hexapod import set_start_pose
    from hexdrake.systems.gait_controller import GaitController

    body = plant.GetBodyByName("body", model)
    set_start_pose(plant, model, body, GaitController(scenario.robot.gait), scenario, terrain)


def add_team_station(builder, scenario: Scenario, source: str, plant, scene_graph, terrain,
                     model, fidelity: str = "kinematic"):  # fmt: skip
    """A team's hexapod on the shared plant: (its Station, its `q` output for the plant's
    positions at the kinematic fidelity, None at the dynamic one, where the plant moves it)."""
    if fidelity == "dynamic":
        return _dynamic_team_station(builder, scenario, source, plant, scene_graph, terrain,
                                     model), None  # fmt: skip
    from hexdrake.diagrams.kinematic import KINEMATIC_PERIOD_S, KinematicStation
    from hexdrake.locomotion.kinematic_walker import KinematicWalker
    from hexdrake.systems.gait_controller import GaitController
    from hexdrake.systems.kinematic_hexapod import KinematicHexapod

    if source == "vo_fused":
        raise ValueError(
            "localization source vo_fused needs the IMU of the dynamic simulation; use "
            "--fidelity dynamic, or truth / tracking / vo with the kinematic fidelity"
        )
    body = plant.GetBodyByName("body", model)
    gait = GaitController(scenario.robot.gait)
    walker = KinematicWalker(gait.gait, terrain.height_at)
    robot = builder.AddSystem(
        timed(KinematicHexapod)(
            walker, plant, model, body, scenario.robot.start, KINEMATIC_PERIOD_S
        )  # fmt: skip
    )
    robot.set_name("kinematic_hexapod")
    parts = KinematicStation(plant, scene_graph, model, body, robot, terrain, None)
    X_WB_true = robot.GetOutputPort("X_WB_true")
    localization, camera, vo, tracking = _add_kinematic_localization(
        builder, parts, scenario, source, X_WB_true
    )
    if camera is None:
        camera = add_rgbd_camera(builder, parts, scenario.sensors, None, "rgbd_map")
    _, depth_camera = rgbd_cameras(scenario.sensors)
    station = Station(
        platform="hexapod", fidelity="kinematic", source=source,
        velocity_command=robot.GetInputPort("velocity_command"), X_WB_true=X_WB_true,
        localization=localization, map_input=camera.depth_image_32F_output_port(),
        map_input_name="depth_image", mapper_system=ElevationMapperSystem,
        mapper_args=(depth_camera.core().intrinsics(), frame_pose_in_body(parts, "rgbd_optical")),
        terrain=terrain, scene_graph=scene_graph,
        stages={"localization": [vo if vo is not None else tracking, localization],
                "following": [robot]},
        parts=parts,
    )  # fmt: skip
    return station, robot.GetOutputPort("q")


def _dynamic_team_station(builder, scenario, source, plant, scene_graph, terrain, model):
    """The dynamic hexapod of a team's finalized contact plant (finish_hexapod) with its
    sensors and localization, as add_station's dynamic branch."""
    from hexdrake.diagrams.hexapod import finish_hexapod
    from hexdrake.diagrams.sensors import add_localization, add_localization_sensors

    parts = finish_hexapod(builder, plant, scene_graph, model, scenario, terrain)
    use_vo = source in ("vo", "vo_fused")
    loc_sensors = add_localization_sensors(
        builder, parts, scenario, vo=use_vo, imu=source == "vo_fused"
    )
    localization = add_localization(builder, parts, scenario, loc_sensors, source)
    camera = loc_sensors.camera
    if camera is None:
        camera = add_rgbd_camera(builder, parts, scenario.sensors, None, "rgbd_map")
    _, depth_camera = rgbd_cameras(scenario.sensors)
    first = {"truth": [], "tracking": [loc_sensors.tracking], "vo": [loc_sensors.vo],
             "vo_fused": [loc_sensors.vo, loc_sensors.imu]}[source]  # fmt: skip
    return Station(
        platform="hexapod", fidelity="dynamic", source=source,
        velocity_command=parts.gait.GetInputPort("velocity_command"),
        X_WB_true=loc_sensors.true_pose.GetOutputPort("X_WB_true"),
        localization=localization, map_input=camera.depth_image_32F_output_port(),
        map_input_name="depth_image", mapper_system=ElevationMapperSystem,
        mapper_args=(depth_camera.core().intrinsics(), frame_pose_in_body(parts, "rgbd_optical")),
        terrain=terrain, scene_graph=scene_graph,
        stages={"localization": [*first, localization], "following": [parts.gait]},
        parts=parts,
    )  # fmt: skip
