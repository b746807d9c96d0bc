"""The exploration diagram (DESIGN.md "Data flow"): the scenario's platform (robot.platform,
hexdrake.diagrams.platforms: plant + terrain, drive, sensors, localization) -> its map input
(RGB-D depth, or the LIDAR's deskewed sweep) -> ElevationMapperSystem (5 Hz) ->
ExplorationSystem -> PathFollowerSystem -> the platform's `velocity_command`, for either
fidelity (dynamic contact simulation, or the body moved by the command over the terrain).

The diagram exports the ports a user taps: `pose_estimate`, `pose_localization`, `X_WB_true`,
`map`, `path`, `goal`, `done`, `velocity_command`, and from the built-in mapper `slam_stats`
(the SLAM back end's figures) and `elevation_map` (the whole live map, to read).
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.framework import Diagram, DiagramBuilder

from hexdrake.diagrams.hexapod import add_robot_visualizer
from hexdrake.diagrams.platforms import Station, add_station
from hexdrake.diagrams.platforms.hexapod import _add_kinematic_localization  # noqa: F401 (soak.py)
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
    station: Station  # the platform's ports; station.parts its own handles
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
    builder = DiagramBuilder()
    # The platform (robot.platform) adds the plant, drive, sensors and localization; the stages
    # below see only its Station's ports (DESIGN.md "Platforms").
    station = add_station(builder, scenario, fidelity, source)
    r = add_exploration_stages(
        builder, scenario, station, source, mapper_system=mapper_system,
        explorer_system=explorer_system, follower_system=follower_system,
    )  # fmt: skip
    sensors, stages, localization, X_WB_true = (
        scenario.sensors,
        r.stages,
        r.localization,
        r.X_WB_true,
    )
    mapper, explorer, follower, correction = r.mapper, r.explorer, r.follower, r.correction
    pose, source_pose, command = r.pose, r.source_pose, r.command
    true_logger, est_logger = r.true_logger, r.est_logger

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
    if localization.HasOutputPort("localization_lost"):  # metrics.json localization_lost_s
        builder.ExportOutput(localization.GetOutputPort("localization_lost"), "localization_lost")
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


@dataclass
class RobotStages:
    """One robot's stages on a builder (add_exploration_stages)."""

    mapper: object
    explorer: object
    follower: object
    localization: object
    X_WB_true: object  # OutputPort
    pose: object  # OutputPort: the corrected pose estimate
    source_pose: object  # OutputPort: the localization source's own
    correction: object | None
    command: object  # OutputPort: the follower's velocity_command
    true_logger: PoseLogger
    est_logger: PoseLogger
    stages: dict


def add_exploration_stages(
    builder: DiagramBuilder,
    scenario: Scenario,
    station: Station,
    source: str,
    *,
    mapper_system: type | None = None,
    explorer_system: type | None = None,
    follower_system: type | None = None,
    mapper_kwargs: dict | None = None,
    explorer_kwargs: dict | None = None,
) -> RobotStages:
    """The mapper (with the SLAM back end), explorer, follower and trajectory loggers of one
    robot over its platform's Station, wired to each other and to the station (a team calls it
    once per robot, hexdrake.diagrams.team). *_kwargs: extra keyword arguments of the stages."""
    stages: dict[str, list] = {
        "localization": list(station.stages.get("localization", [])),
        "mapping": [],
        "exploration": [],
        "following": list(station.stages.get("following", [])),
    }
    localization = station.localization
    X_WB_true = station.X_WB_true
    velocity_input = station.velocity_command
    lc_params = scenario.localization.loop_closure
    # The SLAM back end corrects the drifting pose (docs/slam.md). A user's own mapper
    # (mapper_system) keeps its constructor and ports: no back end then, unless it is an
    # ElevationMapperSystem subclass.
    own_mapper = mapper_system is None or issubclass(mapper_system, ElevationMapperSystem)
    use_lc = lc_params.enabled and source != "truth" and own_mapper
    bounds = exploration_bounds(scenario, station.terrain.extent)
    mapper = builder.AddSystem(
        timed(mapper_system or station.mapper_system)(
            scenario.mapping,
            *station.mapper_args,
            period_s=scenario.planning.map_period_s,
            **({"loop_closure": lc_params} if use_lc else {}),
            **({"bounds": bounds} if own_mapper else {}),
            **(mapper_kwargs or {}),
        )
    )
    mapper.set_name("elevation_mapper")
    explorer = builder.AddSystem(
        timed(explorer_system or ExplorationSystem)(scenario.planning, **(explorer_kwargs or {}))
    )
    explorer.set_name("exploration")
    follower = builder.AddSystem(timed(follower_system or PathFollowerSystem)(scenario.follower))
    follower.set_name("path_follower")
    stages["mapping"].append(mapper)
    stages["exploration"].append(explorer)
    stages["following"].insert(0, follower)

    pose = localization.GetOutputPort("pose_estimate")
    source_pose = pose
    correction = None
    builder.Connect(station.map_input, mapper.GetInputPort(station.map_input_name))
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
    if localization.HasOutputPort("localization_lost") and follower.HasInputPort(
        "localization_lost"
    ):  # a source that stopped delivering stops the robot (it would drive on a frozen pose)
        lost = localization.GetOutputPort("localization_lost")
        builder.Connect(lost, follower.GetInputPort("localization_lost"))
        if explorer.HasInputPort("localization_lost"):  # and the explorer's clocks stop
            builder.Connect(lost, explorer.GetInputPort("localization_lost"))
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

    return RobotStages(
        mapper=mapper, explorer=explorer, follower=follower, localization=localization,
        X_WB_true=X_WB_true, pose=pose, source_pose=source_pose, correction=correction,
        command=command, true_logger=true_logger, est_logger=est_logger, stages=stages,
    )  # fmt: skip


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
