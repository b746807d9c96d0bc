"""A team's exploration diagram (issue 14; DESIGN.md "Platforms (hexapod, tracked) and teams"):
one plant and one scene graph over the world (hexdrake.diagrams.world), every robot a hexapod
model instance in it (so each robot's camera sees the others), and per robot the single
robot's stages (hexdrake.diagrams.exploration.add_exploration_stages: localization, mapping
with the SLAM back end, exploration, following), its systems named "<robot>/<stage>". The team
stages: a TeamCommsSystem per robot and one RadioLinkSystem between them, the mapper a
TeamMapperSystem (teammates masked out of the cloud, received tiles merged), the explorer a
TeamExplorationSystem (claims, yielding). Kinematic fidelity only so far.

Exported per robot: `<robot>/pose_estimate`, `<robot>/X_WB_true`, `<robot>/map`,
`<robot>/elevation_map`, `<robot>/path`, `<robot>/goal`, `<robot>/done`, `<robot>/slam_stats`,
`<robot>/exploration_status`, and `link_stats`; input per robot `<robot>/operator_command` (a
tuple of hexdrake.planning.OperatorRequest, as the single robot's explorer takes).
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import MakeRenderEngineVtk, Meshcat, RenderEngineVtkParams, SceneGraph
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from hexdrake.diagrams.exploration import RobotStages, add_exploration_stages
from hexdrake.diagrams.hexapod import HEXAPOD_SDF, add_robot_visualizer, set_start_pose
from hexdrake.diagrams.kinematic import KINEMATIC_PERIOD_S, KinematicStation
from hexdrake.diagrams.platforms import Station
from hexdrake.diagrams.platforms.hexapod import _add_kinematic_localization
from hexdrake.diagrams.sensors import add_rgbd_camera, frame_pose_in_body, rgbd_cameras
from hexdrake.diagrams.world import add_world
from hexdrake.locomotion.kinematic_walker import KinematicWalker
from hexdrake.scenarios import Scenario
from hexdrake.systems.gait_controller import GaitController
from hexdrake.systems.kinematic_hexapod import KinematicHexapod
from hexdrake.systems.radio_link_system import RadioLinkSystem
from hexdrake.systems.stage_timing import timed
from hexdrake.systems.team_comms_system import TeamCommsSystem
from hexdrake.systems.team_exploration_system import TeamExplorationSystem
from hexdrake.systems.team_mapper_system import TeamMapperSystem
from hexdrake.team.comms import TeamComms
from hexdrake.team.frames import Pose2
from hexdrake.team.robots import robot_scenario, team_robots

COMMS_PERIOD_S = 0.1  # s, each robot's message handling


@dataclass
class TeamRobot:
    name: str
    scenario: Scenario  # as this robot sees it (its robot section and sensor seeds)
    station: Station
    stages: RobotStages
    comms: TeamCommsSystem


@dataclass
class TeamDiagram:
    diagram: Diagram
    scenario: Scenario
    robots: list[TeamRobot]
    link: RadioLinkSystem
    fidelity: str
    source: str
    terrain: object
    scene_graph: SceneGraph
    meshcat: Meshcat | None = None
    robot_visualizer: object | None = None
    stages: dict = field(default_factory=dict)  # stage -> systems of every robot
    visualizers: list = field(default_factory=list)  # MapVisualizer per robot (with a Meshcat)
    faults: list = field(default_factory=list)  # the scenario's `faults:` injected (every robot)

    @property
    def names(self) -> list[str]:
        return [r.name for r in self.robots]


class _TeamPositions(LeafSystem):
    """The plant's generalized positions from each robot's KinematicHexapod `q` (each sets its
    own model instance's part)."""

    def __init__(self, plant: MultibodyPlant, models):
        super().__init__()
        self._plant, self._models = plant, list(models)
        n = plant.num_positions()
        self._ctx = plant.CreateDefaultContext()
        for k in range(len(self._models)):
            self.DeclareVectorInputPort(f"q_{k}", n)
        self.DeclareVectorOutputPort("q", BasicVector(n), self._calc)

    def _calc(self, context, output):
        q = np.array(self._plant.GetPositions(self._ctx))
        for k, model in enumerate(self._models):
            qk = self.get_input_port(k).Eval(context)
            self._plant.SetPositionsInArray(model, self._plant.GetPositionsFromArray(model, qk), q)
        output.SetFromVector(q)


def check_team_scenario(scenario: Scenario, n_robots: int | None, fidelity: str) -> list:
    """The team's robots (team_robots), or ValueError naming what a team cannot be yet (a
    fidelity other than kinematic, a platform other than the hexapod) or the robot whose start
    does not fit (check_team_starts). Called before anything is built (batch, explore)."""
    if fidelity != "kinematic":
        raise ValueError(
            f"a team runs at the kinematic fidelity only so far (got {fidelity!r}); use "
            "--fidelity kinematic"
        )
    if scenario.robot.platform != "hexapod":
        raise ValueError(f"a team of {scenario.robot.platform} robots is not built yet (hexapod)")
    robots = team_robots(scenario, n_robots)
    check_team_starts(scenario, robots)
    return robots


def build_team_diagram(
    scenario: Scenario,
    n_robots: int | None = None,
    *,
    source: str | None = None,
    fidelity: str | None = None,
    meshcat: Meshcat | None = None,
    meshcat_period_s: float = 0.1,
) -> TeamDiagram:
    """The team exploration diagram of the scenario's first n_robots robots (team_robots)."""
    source = source or scenario.localization.source
    fidelity = fidelity or scenario.simulation.fidelity
    robots = check_team_scenario(scenario, n_robots, fidelity)
    names = [r.name for r in robots]
    builder = DiagramBuilder()
    scene_graph = builder.AddSystem(SceneGraph())
    scene_graph.set_name("scene_graph")
    scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    plant = MultibodyPlant(0.0)  # geometry source only (kinematic), never stepped
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    terrain = add_world(plant, scenario)
    models = [Parser(plant, name).AddModels(str(HEXAPOD_SDF))[0] for name in names]
    plant.Finalize()
    scenarios = [robot_scenario(scenario, r, k) for k, r in enumerate(robots)]
    bodies = [plant.GetBodyByName("body", m) for m in models]
    for model, body, s in zip(models, bodies, scenarios, strict=True):
        set_start_pose(plant, model, body, GaitController(s.robot.gait), s, terrain)
    plant_context = plant.CreateDefaultContext()
    starts = {
        n: plant.EvalBodyPoseInWorld(plant_context, b).translation()
        for n, b in zip(names, bodies, strict=True)
    }
    positions = builder.AddSystem(_TeamPositions(plant, models))
    positions.set_name("team_positions")
    to_pose = builder.AddSystem(MultibodyPositionToGeometryPose(plant))
    to_pose.set_name("position_to_geometry_pose")
    builder.Connect(positions.get_output_port(), to_pose.get_input_port())
    builder.Connect(
        to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id())
    )
    link = builder.AddSystem(
        RadioLinkSystem(names, scenario.multi.link, terrain, getattr(terrain, "roof", None))
    )
    link.set_name("radio_link")
    team: list[TeamRobot] = []
    all_stages: dict[str, list] = {}
    for k, (name, s, model, body) in enumerate(zip(names, scenarios, models, bodies, strict=True)):
        before = {id(x) for x in builder.GetSystems()}
        gait = GaitController(s.robot.gait)
        walker = KinematicWalker(gait.gait, terrain.height_at)
        robot = builder.AddSystem(
            timed(KinematicHexapod)(walker, plant, model, body, s.robot.start, KINEMATIC_PERIOD_S)
        )
        robot.set_name("kinematic_hexapod")
        builder.Connect(robot.GetOutputPort("q"), positions.get_input_port(k))
        parts = KinematicStation(plant, scene_graph, model, body, robot, terrain, None)
        X_WB_true = robot.GetOutputPort("X_WB_true")
        localization, camera, vo, tracking = _add_kinematic_localization(
            builder, parts, s, source, X_WB_true
        )
        if camera is None:
            camera = add_rgbd_camera(builder, parts, s.sensors, None, "rgbd_map")
        _, depth_camera = rgbd_cameras(s.sensors)
        station = Station(
            platform="hexapod", fidelity=fidelity, source=source,
            velocity_command=robot.GetInputPort("velocity_command"), X_WB_true=X_WB_true,
            localization=localization, map_input=camera.depth_image_32F_output_port(),
            map_input_name="depth_image", mapper_system=TeamMapperSystem,
            mapper_args=(depth_camera.core().intrinsics(), frame_pose_in_body(parts, "rgbd_optical")),
            terrain=terrain, scene_graph=scene_graph,
            stages={"localization": [vo if vo is not None else tracking, localization],
                    "following": [robot]},
            parts=parts,
        )  # fmt: skip
        stages = add_exploration_stages(
            builder, s, station, source, mapper_system=TeamMapperSystem,
            explorer_system=TeamExplorationSystem,
            mapper_kwargs={"multi": scenario.multi}, explorer_kwargs={"multi": scenario.multi},
        )  # fmt: skip
        comms = builder.AddSystem(
            TeamCommsSystem(
                TeamComms(
                    name,
                    names,
                    scenario.multi,
                    scenario.sharing,
                    s.mapping.resolution,
                    s.mapping.tile_cells,
                    starts,
                    frame=Pose2.of_start(s.robot.start, float(starts[name][2])),
                ),
                COMMS_PERIOD_S,
            )
        )
        comms.set_name("team_comms")
        mapper, explorer = stages.mapper, stages.explorer
        builder.Connect(mapper.GetOutputPort("elevation_map"), comms.GetInputPort("elevation_map"))
        builder.Connect(stages.pose, comms.GetInputPort("pose_estimate"))
        builder.Connect(explorer.GetOutputPort("goal"), comms.GetInputPort("goal"))
        builder.Connect(explorer.GetOutputPort("path"), comms.GetInputPort("path"))
        builder.Connect(link.GetOutputPort(f"rx_{name}"), comms.GetInputPort("rx"))
        builder.Connect(comms.GetOutputPort("tx"), link.GetInputPort(f"tx_{name}"))
        builder.Connect(X_WB_true, link.GetInputPort(f"X_WB_{name}"))
        builder.Connect(comms.GetOutputPort("team_tiles"), mapper.GetInputPort("team_tiles"))
        builder.Connect(comms.GetOutputPort("teammates"), mapper.GetInputPort("teammates"))
        builder.Connect(comms.GetOutputPort("teammates"), explorer.GetInputPort("teammates"))
        builder.Connect(comms.GetOutputPort("claims"), explorer.GetInputPort("claims"))
        builder.Connect(comms.GetOutputPort("higher"), explorer.GetInputPort("higher"))
        builder.Connect(comms.GetOutputPort("frames_pending"),
                        explorer.GetInputPort("frames_pending"))  # fmt: skip
        for system in builder.GetSystems():  # "<robot>/<stage>": one diagram, unique names
            if id(system) not in before:
                system.set_name(f"{name}/{system.get_name()}")
        team.append(TeamRobot(name, s, station, stages, comms))
        for stage, systems in stages.stages.items():
            all_stages.setdefault(stage, []).extend(systems)
        for port, out in (
            ("pose_estimate", stages.pose), ("X_WB_true", X_WB_true),
            ("map", mapper.GetOutputPort("map")),
            ("elevation_map", mapper.GetOutputPort("elevation_map")),
            ("slam_stats", mapper.GetOutputPort("slam_stats")),
            ("path", explorer.GetOutputPort("path")), ("goal", explorer.GetOutputPort("goal")),
            ("done", explorer.GetOutputPort("done")),
            ("exploration_status", explorer.GetOutputPort("status")),
        ):  # fmt: skip
            builder.ExportOutput(out, f"{name}/{port}")
        if stages.localization.HasOutputPort("localization_lost"):  # its localization_lost_s
            builder.ExportOutput(stages.localization.GetOutputPort("localization_lost"),
                                 f"{name}/localization_lost")  # fmt: skip
    for r in team:  # an operator's goals per robot (hexdrake.planning.OperatorRequest tuples)
        builder.ExportInput(
            r.stages.explorer.GetInputPort("operator_command"), f"{r.name}/operator_command"
        )
    builder.ExportOutput(link.GetOutputPort("link_stats"), "link_stats")
    faults = []
    if scenario.faults.active():  # every robot gets them (its sensors' outputs gated)
        from hexdrake.diagrams.faults import inject_faults

        faults = inject_faults(builder, scenario.faults, scenario.sensors,
                               prefixes=[f"{n}/" for n in names])  # fmt: skip
    robot_visualizer = None
    visualizers = []
    if meshcat is not None:
        from hexdrake.systems.map_visualizer import MapVisualizer

        robot_visualizer = add_robot_visualizer(builder, scene_graph, meshcat, meshcat_period_s)
        for k, r in enumerate(team):  # the first robot's merged map; every robot's paths
            v = builder.AddSystem(MapVisualizer(meshcat, period_s=scenario.planning.map_period_s,
                                                prefix=f"exploration/{r.name}"))  # fmt: skip
            v.set_name(f"{r.name}/map_visualizer")
            if k == 0:
                builder.Connect(r.stages.mapper.GetOutputPort("map"), v.GetInputPort("map"))
            builder.Connect(r.stages.explorer.GetOutputPort("path"), v.GetInputPort("path"))
            builder.Connect(r.stages.X_WB_true, v.GetInputPort("X_WB_true"))
            builder.Connect(r.stages.pose, v.GetInputPort("pose_estimate"))
            visualizers.append(v)
    diagram = builder.Build()
    diagram.set_name(f"team_exploration_{scenario.name}")
    return TeamDiagram(diagram, scenario, team, link, fidelity, source, terrain, scene_graph,
                       meshcat, robot_visualizer, all_stages, visualizers, faults)  # fmt: skip


def check_team_starts(scenario: Scenario, robots) -> None:
    """Raises ValueError naming the robot when a start is not on truly walkable ground with
    the robot's radius clear around it (the scenario's map rule), or two starts are closer than
    two footprints."""
    from hexdrake.evaluation.exploration import reachable_cells, truth_grid
    from hexdrake.mapping.traversability import slope_rule
    from hexdrake.terrain.generators import make_terrain

    m = scenario.mapping
    hf = make_terrain(scenario.terrain, scenario.base_dir)
    truth = truth_grid(hf, m.resolution, m.max_step, rule=slope_rule(m))
    starts = np.array([r.start[:2] for r in robots], dtype=float)
    for k, r in enumerate(robots):
        for j in range(k):
            d = float(np.linalg.norm(starts[k] - starts[j]))
            if d < 2 * scenario.multi.footprint_radius_m:
                raise ValueError(f"robot {r.name} starts {d:.2f} m from {robots[j].name}: "
                                 "their footprints overlap; list the starts under robots:")  # fmt: skip
        ij = np.floor((starts[k] - truth.origin) / truth.resolution).astype(int)
        inside = np.all(ij >= 0) and np.all(ij < truth.heights.shape)
        if not inside or not reachable_cells(truth, starts[k], m.robot_radius)[ij[0], ij[1]]:
            raise ValueError(
                f"robot {r.name} would start at ({starts[k][0]:.2f}, {starts[k][1]:.2f}), "
                f"which is not walkable ground {m.robot_radius} m clear of obstacles; list the "
                "team's starts under robots: (or change multi.offsets)"
            )
