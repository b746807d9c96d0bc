"""The tracked platform (issue 12): the tracked robot of models/make_tracked.py on the world, its
rotating LMS151 (LidarSensor, ray cast against the world's grids), the sweeps deskewed with the
pose estimate (SweepDeskewer) into the mapper's `point_cloud` input (CloudMapperSystem).

Fidelity `kinematic` moves it by the command over the floor (KinematicTracked); the dynamic
skid-steer plant (wheels under a wheel-speed controller) is not built yet.
"""

from dataclasses import dataclass

from pydrake.geometry import Meshcat, SceneGraph
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from hexdrake.diagrams.platforms import Station
from hexdrake.diagrams.world import add_world
from hexdrake.locomotion.skid_steer import KinematicTracked, TrackedState
from hexdrake.models import TRACKED_SDF
from hexdrake.scenarios import Scenario
from hexdrake.systems.cloud_mapper_system import CloudMapperSystem, mount_frame
from hexdrake.systems.kinematic_tracked import KinematicTrackedSystem
from hexdrake.systems.lidar_sensor import LidarSensor
from hexdrake.systems.localization_system import LocalizationSystem
from hexdrake.systems.stage_timing import timed
from hexdrake.systems.sweep_deskewer import SweepDeskewer

KINEMATIC_PERIOD_S = 0.02  # s, 50 Hz body update (the LIDAR's scan rate)


@dataclass
class TrackedParts:
    plant: MultibodyPlant  # geometry source only at the kinematic fidelity
    scene_graph: SceneGraph
    model: object
    body: object
    robot: KinematicTrackedSystem
    lidar: LidarSensor
    deskewer: SweepDeskewer
    terrain: object
    meshcat: Meshcat | None = None


def start_pose(robot: KinematicTracked, start) -> RigidTransform:
    R, p = robot.body_pose(TrackedState(*[float(v) for v in start]))
    return RigidTransform(RotationMatrix(R), p)


def add_station(builder, scenario: Scenario, fidelity: str, source: str) -> Station:
    if fidelity != "kinematic":
        raise ValueError(
            "the tracked platform has only the kinematic fidelity so far (the dynamic skid-steer "
            "plant is not built yet); use --fidelity kinematic"
        )
    params = scenario.robot.tracked
    scene_graph = builder.AddSystem(SceneGraph())
    scene_graph.set_name("scene_graph")
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    terrain = add_world(plant, scenario)
    model = Parser(plant).AddModels(str(TRACKED_SDF))[0]
    plant.Finalize()
    body = plant.GetBodyByName("body", model)
    x, y, _ = scenario.robot.start
    xmin, ymin, xmax, ymax = terrain.extent
    if not (xmin <= x < xmax and ymin <= y < ymax):
        raise ValueError(
            f"robot.start {list(scenario.robot.start)} is outside the terrain, which covers "
            f"x {xmin:g}..{xmax:g} m, y {ymin:g}..{ymax:g} m"
        )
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
    localization = builder.AddSystem(
        timed(LocalizationSystem)(scenario.localization, scenario.sensors, X_WB0, source)
    )
    localization.set_name(f"localization_{source}")
    builder.Connect(X_WB_true, localization.GetInputPort("X_WB_true"))
    p_BS = params.lidar_mount
    lidar = builder.AddSystem(
        timed(LidarSensor)(params.lidar, terrain, p_BS, scenario.mapping.sensor_range)
    )
    lidar.set_name("lidar")
    builder.Connect(X_WB_true, lidar.GetInputPort("X_WB"))
    deskewer = builder.AddSystem(SweepDeskewer(params.lidar, p_BS))
    deskewer.set_name("sweep_deskewer")
    builder.Connect(lidar.GetOutputPort("lidar_sweep"), deskewer.GetInputPort("lidar_sweep"))
    builder.Connect(
        localization.GetOutputPort("pose_estimate"), deskewer.GetInputPort("pose_estimate")
    )
    parts = TrackedParts(plant, scene_graph, model, body, robot, lidar, deskewer, terrain)
    return Station(
        platform="tracked",
        fidelity=fidelity,
        source=source,
        velocity_command=robot.GetInputPort("velocity_command"),
        X_WB_true=X_WB_true,
        localization=localization,
        map_input=deskewer.GetOutputPort("point_cloud"),
        map_input_name="point_cloud",
        mapper_system=CloudMapperSystem,
        mapper_args=(mount_frame(p_BS),),
        terrain=terrain,
        scene_graph=scene_graph,
        stages={"localization": [lidar, localization], "following": [robot]},
        parts=parts,
    )
