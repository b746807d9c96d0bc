"""The exploration diagram (DESIGN.md "Data flow"): hexapod + terrain -> RGB-D camera and
localization sensors -> LocalizationSystem -> ElevationMapperSystem (5 Hz) -> ExplorationSystem
-> PathFollowerSystem -> gait -> actuators, for either fidelity (dynamic contact simulation, or
the kinematic walker over the terrain surface).

The diagram exports the ports a user taps: `pose_estimate`, `pose_localization`, `X_WB_true`,
`map`, `path`, `goal`, `done`, `velocity_command`, and from the built-in mapper `slam_stats`
(the SLAM back end's figures) and `elevation_map` (the whole live map, to read).
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform
from pydrake.systems.framework import Diagram, DiagramBuilder

from hexdrake.diagrams.hexapod import add_robot_visualizer
from hexdrake.diagrams.sensors import (
    add_rgbd_camera,
    frame_pose_in_body,
    rgbd_cameras,
    start_pose,
)
from hexdrake.scenarios import Scenario
from hexdrake.systems.elevation_mapper_system import ElevationMapperSystem
from hexdrake.systems.exploration_system import ExplorationSystem
from hexdrake.systems.localization_system import LocalizationSystem
from hexdrake.systems.path_follower_system import PathFollowerSystem
from hexdrake.systems.pose_logger import PoseLogger
from hexdrake.systems.stage_timing import timed

TRAJECTORY_RATE_HZ = 20.0  # Hz, logged true and estimated poses (the reference's rate, 5.4)


@dataclass
class ExplorationDiagram:
    diagram: Diagram
    scenario: Scenario
    station: object  # HexapodStation (dynamic) or KinematicStation (kinematic)
    fidelity: str
    source: str
    mapper: ElevationMapperSystem
    explorer: ExplorationSystem
    follower: PathFollowerSystem
    localization: LocalizationSystem
    true_logger: PoseLogger
    est_logger: PoseLogger
    meshcat: Meshcat | None = None
    visualizer: object | None = None  # MapVisualizer
    robot_visualizer: object | None = None  # MeshcatVisualizer (records the replay)
    correction: object | None = None  # PoseCorrectionSystem of the loop closure (None: off)
    sharing: object | None = None  # hexdrake.diagrams.sharing.SharingParts (None: not shared)
    # Stage name -> the timed systems whose updates make up that stage (thesis Table 4).
    stages: dict = field(default_factory=dict)
    # The faults injected (scenario `faults:`, hexdrake.diagrams.faults): metrics.json `faults`.
    faults: list = field(default_factory=list)


def build_exploration_diagram(
    scenario: Scenario,
    *,
    meshcat: Meshcat | None = None,
    source: str | None = None,
    fidelity: str | None = None,
    mapper_system: type | None = None,
    explorer_system: type | None = None,
    follower_system: type | None = None,
    meshcat_period_s: float = 0.1,
    sharing_lcm=None,
) -> ExplorationDiagram:
    """Builds the whole exploration loop of a scenario.

    `source` and `fidelity` override the scenario's localization.source and
    simulation.fidelity. `*_system` replace a stage by a user's LeafSystem class with the same
    constructor and ports (see examples/custom_stage.py). With a Meshcat, the robot is drawn
    every meshcat_period_s and the map layers at the map rate. With a DrakeLcm `sharing_lcm`
    the robot publishes its map, pose, path and status and takes operator commands on it
    (hexdrake.diagrams.sharing; channels prefixed with robot.name).
    """
    source = source or scenario.localization.source
    fidelity = fidelity or scenario.simulation.fidelity
    if fidelity not in ("dynamic", "kinematic"):
        raise ValueError(f"fidelity must be dynamic or kinematic, got {fidelity!r}")
    if fidelity == "kinematic" and source == "vo_fused":
        raise ValueError(
            "localization source vo_fused needs the IMU of the dynamic simulation; use "
            "--fidelity dynamic, or truth / tracking / vo with the kinematic fidelity"
        )
    builder = DiagramBuilder()
    stages: dict[str, list] = {
        "localization": [],
        "mapping": [],
        "exploration": [],
        "following": [],
    }
    sensors = scenario.sensors
    use_vo = source in ("vo", "vo_fused")

    if fidelity == "dynamic":
        from hexdrake.diagrams.hexapod import add_hexapod_station
        from hexdrake.diagrams.sensors import add_localization, add_localization_sensors

        station = add_hexapod_station(builder, scenario, None, renderer=True)
        loc_sensors = add_localization_sensors(
            builder, station, scenario, vo=use_vo, imu=source == "vo_fused"
        )
        localization = add_localization(builder, station, scenario, loc_sensors, source)
        X_WB_true = loc_sensors.true_pose.GetOutputPort("X_WB_true")
        velocity_input = station.gait.GetInputPort("velocity_command")
        camera = loc_sensors.camera
        # The stage's main system first (its rate is the row's rate in Table 4).
        stages["localization"] += {
            "truth": [],
            "tracking": [loc_sensors.tracking],
            "vo": [loc_sensors.vo],
            "vo_fused": [loc_sensors.vo, loc_sensors.imu],
        }[source]
        stages["following"].append(station.gait)
    else:
        from hexdrake.diagrams.kinematic import add_kinematic_station

        station = add_kinematic_station(builder, scenario, None, renderer=True)
        X_WB_true = station.X_WB_true_output
        velocity_input = station.velocity_command_input
        localization, camera, vo, tracking = _add_kinematic_localization(
            builder, station, scenario, source, X_WB_true
        )
        stages["localization"] += [vo] if vo is not None else [tracking]
        stages["following"].append(station.robot)
    stages["localization"].append(localization)

    if camera is None:
        camera = add_rgbd_camera(builder, station, sensors, None, "rgbd_map")
    _, depth_camera = rgbd_cameras(sensors)
    lc_params = scenario.localization.loop_closure
    # The SLAM back end corrects the drifting pose (docs/slam.md). A user's own mapper
    # (mapper_system) keeps its constructor and ports: no back end then, unless it is an
    # ElevationMapperSystem subclass.
    own_mapper = mapper_system is None or issubclass(mapper_system, ElevationMapperSystem)
    use_lc = lc_params.enabled and source != "truth" and own_mapper
    bounds = exploration_bounds(scenario, station.terrain.extent)
    mapper = builder.AddSystem(
        timed(mapper_system or ElevationMapperSystem)(
            scenario.mapping,
            depth_camera.core().intrinsics(),
            frame_pose_in_body(station, "rgbd_optical"),
            period_s=scenario.planning.map_period_s,
            **({"loop_closure": lc_params} if use_lc else {}),
            **({"bounds": bounds} if own_mapper else {}),
        )
    )
    mapper.set_name("elevation_mapper")
    explorer = builder.AddSystem(timed(explorer_system or ExplorationSystem)(scenario.planning))
    explorer.set_name("exploration")
    follower = builder.AddSystem(timed(follower_system or PathFollowerSystem)(scenario.follower))
    follower.set_name("path_follower")
    stages["mapping"].append(mapper)
    stages["exploration"].append(explorer)
    stages["following"].insert(0, follower)

    pose = localization.GetOutputPort("pose_estimate")
    source_pose = pose
    correction = None
    builder.Connect(camera.depth_image_32F_output_port(), mapper.GetInputPort("depth_image"))
    builder.Connect(pose, mapper.GetInputPort("pose_estimate"))
    if use_lc:
        # Loop closure: the mapper maps the odometry through its pose graph; planning, following
        # and the logs use the odometry corrected by it.
        from hexdrake.systems.pose_correction import PoseCorrectionSystem

        correction = builder.AddSystem(PoseCorrectionSystem())
        correction.set_name("pose_correction")
        builder.Connect(pose, correction.GetInputPort("pose_odometry"))
        builder.Connect(
            mapper.GetOutputPort("pose_correction"), correction.GetInputPort("pose_correction")
        )
        pose = correction.GetOutputPort("pose_estimate")
    builder.Connect(explorer.GetOutputPort("clear_request"), mapper.GetInputPort("clear_request"))
    builder.Connect(mapper.GetOutputPort("map"), explorer.GetInputPort("map"))
    builder.Connect(pose, explorer.GetInputPort("pose_estimate"))
    builder.Connect(explorer.GetOutputPort("path"), follower.GetInputPort("path"))
    if follower.HasOutputPort("tilt_alarm") and explorer.HasInputPort("tilt_alarm"):
        # the tilt guard's refused goal is blacklisted by the explorer
        builder.Connect(follower.GetOutputPort("tilt_alarm"), explorer.GetInputPort("tilt_alarm"))
    builder.Connect(pose, follower.GetInputPort("pose_estimate"))
    builder.Connect(mapper.GetOutputPort("map"), follower.GetInputPort("map"))
    command = follower.GetOutputPort("velocity_command")
    builder.Connect(command, velocity_input)
    if localization.HasInputPort("velocity_command"):
        builder.Connect(command, localization.GetInputPort("velocity_command"))

    true_logger = builder.AddSystem(PoseLogger(TRAJECTORY_RATE_HZ, "X_WB_true"))
    true_logger.set_name("true_trajectory")
    est_logger = builder.AddSystem(PoseLogger(TRAJECTORY_RATE_HZ, "pose_estimate"))
    est_logger.set_name("estimated_trajectory")
    builder.Connect(X_WB_true, true_logger.get_input_port(0))
    builder.Connect(pose, est_logger.get_input_port(0))

    visualizer = robot_visualizer = None
    if meshcat is not None:
        from hexdrake.systems.map_visualizer import MapVisualizer

        robot_visualizer = add_robot_visualizer(
            builder, station.scene_graph, meshcat, meshcat_period_s
        )

        visualizer = builder.AddSystem(
            MapVisualizer(meshcat, period_s=scenario.planning.map_period_s)
        )
        visualizer.set_name("map_visualizer")
        builder.Connect(mapper.GetOutputPort("map"), visualizer.GetInputPort("map"))
        builder.Connect(explorer.GetOutputPort("path"), visualizer.GetInputPort("path"))
        builder.Connect(X_WB_true, visualizer.GetInputPort("X_WB_true"))
        builder.Connect(pose, visualizer.GetInputPort("pose_estimate"))

    faults = []
    if scenario.faults.active():
        from hexdrake.diagrams.faults import inject_faults

        faults = inject_faults(builder, scenario.faults, sensors)
    sharing = None
    if sharing_lcm is not None:
        from hexdrake.diagrams.sharing import add_sharing

        sharing = add_sharing(
            builder, sharing_lcm, scenario.robot.name, scenario.sharing, scenario, mapper,
            explorer, pose,
        )  # fmt: skip
        builder.ExportOutput(sharing.commands.GetOutputPort("messages"), "operator_commands")
        builder.ExportOutput(sharing.commands.GetOutputPort("rejected"), "rejected_commands")
    if explorer.HasOutputPort("status"):
        builder.ExportOutput(explorer.GetOutputPort("status"), "exploration_status")
    builder.ExportOutput(pose, "pose_estimate")
    builder.ExportOutput(source_pose, "pose_localization")  # the source's own, uncorrected
    builder.ExportOutput(X_WB_true, "X_WB_true")
    builder.ExportOutput(mapper.GetOutputPort("map"), "map")
    builder.ExportOutput(explorer.GetOutputPort("path"), "path")
    builder.ExportOutput(explorer.GetOutputPort("goal"), "goal")
    builder.ExportOutput(explorer.GetOutputPort("done"), "done")
    builder.ExportOutput(command, "velocity_command")
    if mapper.HasOutputPort("slam_stats"):
        builder.ExportOutput(mapper.GetOutputPort("slam_stats"), "slam_stats")
    if mapper.HasOutputPort("elevation_map"):
        builder.ExportOutput(mapper.GetOutputPort("elevation_map"), "elevation_map")
    diagram = builder.Build()
    diagram.set_name(f"exploration_{scenario.name}")
    return ExplorationDiagram(
        diagram=diagram,
        scenario=scenario,
        station=station,
        fidelity=fidelity,
        source=source,
        mapper=mapper,
        explorer=explorer,
        follower=follower,
        localization=localization,
        correction=correction,
        sharing=sharing,
        true_logger=true_logger,
        est_logger=est_logger,
        meshcat=meshcat,
        visualizer=visualizer,
        robot_visualizer=robot_visualizer,
        stages=stages,
        faults=faults,
    )


def exploration_bounds(scenario: Scenario, extent) -> np.ndarray:
    """The exploration bounds polygon (K, 2): planning.bounds, or the terrain's extent. Raises
    ValueError naming the start when the robot starts outside them."""
    from hexdrake.mapping.bounds import as_polygon, inside, rectangle

    b = scenario.planning.bounds
    poly = as_polygon(b, "planning.bounds") if b else rectangle(extent)
    x, y = scenario.robot.start[:2]
    if not inside(poly, x, y):
        where = "planning.bounds" if b else f"the terrain's extent {tuple(extent)}"
        raise ValueError(f"robot.start ({x}, {y}) lies outside {where}")
    return poly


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
    builder.Connect(
        tracking.GetOutputPort("X_WB_tracking"), localization.GetInputPort("X_WB_tracking")
    )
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
