"""A team's exploration diagram (issue 14; DESIGN.md "Platforms (hexapod, tracked) and teams"):
one plant and one scene graph over the world (hexdrake.diagrams.world), every robot a model
instance of its platform in it (hexdrake.diagrams.platforms: add_team_model, add_team_station;
a team may mix platforms), so each robot's camera renders the others and a LIDAR casts against
their boxes (TeammateBoxes), and per robot the single
robot's stages (hexdrake.diagrams.exploration.add_exploration_stages: localization, mapping
with the SLAM back end, exploration, following), its systems named "<robot>/<stage>". The team
stages: a TeamCommsSystem per robot and one RadioLinkSystem between them, the mapper a
TeamMapperSystem (or TeamCloudMapperSystem for a LIDAR; teammates masked out of the cloud,
received tiles merged), the explorer a
TeamExplorationSystem (claims, yielding). At the kinematic fidelity the plant is a geometry
source the robots' kinematic systems pose; at the dynamic one it is one contact plant that
steps them all (they collide with each other too), on the smallest of their platforms' steps.

Exported per robot: `<robot>/pose_estimate`, `<robot>/X_WB_true`, `<robot>/map`,
`<robot>/elevation_map`, `<robot>/path`, `<robot>/goal`, `<robot>/done`, `<robot>/slam_stats`,
`<robot>/exploration_status`, and `link_stats`; input per robot `<robot>/operator_command` (a
tuple of hexdrake.planning.OperatorRequest, as the single robot's explorer takes).
"""

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import MakeRenderEngineVtk, Meshcat, RenderEngineVtkParams, SceneGraph
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from hexdrake.diagrams.exploration import RobotStages, add_exploration_stages
from hexdrake.diagrams.hexapod import add_robot_visualizer
from hexdrake.diagrams.platforms import Station
from hexdrake.diagrams.world import add_world
from hexdrake.scenarios import PLATFORMS, Scenario
from hexdrake.systems.radio_link_system import RadioLinkSystem
from hexdrake.systems.team_comms_system import TeamCommsSystem
from hexdrake.systems.team_exploration_system import TeamExplorationSystem
from hexdrake.systems.team_mapper_system import team_mapper_for
from hexdrake.systems.teammate_boxes import TeammateBoxes
from hexdrake.team.comms import TeamComms, team_share_window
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
    """The plant's generalized positions from each robot's kinematic system's `q` (each sets
    its own model instance's part)."""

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


def check_team_scenario(scenario: Scenario, n_robots: int | None, fidelity: str,
                        source: str | None = None) -> list:  # fmt: skip
    """The team's robots (team_robots), or ValueError naming an unknown fidelity, a source none
    of the team's platforms has, or the robot whose start does not fit (check_team_starts).
    Called before anything is built (batch, explore)."""
    if fidelity not in ("dynamic", "kinematic"):
        raise ValueError(f"fidelity must be dynamic or kinematic, got {fidelity!r}")
    robots = team_robots(scenario, n_robots)
    if source is not None:
        known = {src for r in robots for src in PLATFORMS[r.platform]["sources"]}
        if source not in known:
            raise ValueError(f"localization source {source!r} is none of the team's platforms' "
                             f"({', '.join(sorted(known))})")  # fmt: skip
    check_team_starts(scenario, robots)
    return robots


def team_time_step(scenario: Scenario, robots) -> float:
    """s, the team's contact plant's step: the smallest of its platforms' (the scenario's
    simulation.time_step is robot.platform's; a mixed team's hexapod needs its own 2 ms)."""
    from hexdrake.scenarios import platform_values

    step = float(scenario.simulation.time_step)
    for r in robots:
        if r.platform != scenario.robot.platform:  # its own platform's (its own tracked:)
            values = platform_values(dataclasses.replace(scenario, robot=r), r.platform)
            step = min(step, float(values[("simulation", "time_step")]))
    return step


def robot_source(source: str, scenario: Scenario) -> str:
    """The localization source of a team's robot: the team's when its platform has it (truth
    always), else its own platform's default (a mixed team: a hexapod with tracking beside a
    tracked robot with lidar)."""
    if source in PLATFORMS[scenario.robot.platform]["sources"]:
        return source
    return scenario.localization.source


def platform_module(platform: str):
    """hexdrake.diagrams.platforms.<platform>: its add_team_model, set_team_start,
    add_team_station and team_box."""
    import importlib

    if platform not in PLATFORMS:
        raise ValueError(f"robot.platform must be one of {', '.join(PLATFORMS)}, got {platform!r}")
    return importlib.import_module(f"hexdrake.diagrams.platforms.{platform}")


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
    robots = check_team_scenario(scenario, n_robots, fidelity, source)
    names = [r.name for r in robots]
    builder = DiagramBuilder()
    scenarios = [robot_scenario(scenario, r, k) for k, r in enumerate(robots)]
    sources = [robot_source(source, s) for s in scenarios]
    for s, src in zip(scenarios, sources, strict=True):
        s.localization.source = src
    modules = [platform_module(r.platform) for r in robots]
    multi = team_multi(scenario, robots)
    dynamic = fidelity == "dynamic"
    if dynamic:  # one contact plant: the robots collide with the world and with each other
        from pydrake.multibody.plant import AddMultibodyPlant

        from hexdrake.diagrams.world import dynamic_plant_config

        step = team_time_step(scenario, robots)
        for s in scenarios:
            s.simulation.time_step = step
        plant, scene_graph = AddMultibodyPlant(dynamic_plant_config(scenarios[0]), builder)
    else:
        scene_graph = builder.AddSystem(SceneGraph())
        plant = MultibodyPlant(0.0)  # geometry source only (kinematic), never stepped
        plant.RegisterAsSourceForSceneGraph(scene_graph)
    scene_graph.set_name("scene_graph")
    scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    terrain = add_world(plant, scenario)
    models = [m.add_team_model(plant, name, s, fidelity)
              for m, name, s in zip(modules, names, scenarios, strict=True)]  # fmt: skip
    plant.Finalize()
    bodies = [plant.GetBodyByName("body", m) for m in models]
    for module, model, s in zip(modules, models, scenarios, strict=True):
        module.set_team_start(plant, model, s, terrain)
    plant_context = plant.CreateDefaultContext()
    starts = {
        n: plant.EvalBodyPoseInWorld(plant_context, b).translation()
        for n, b in zip(names, bodies, strict=True)
    }
    positions = None
    if not dynamic:  # the kinematic robots' positions drawn into the scene graph
        positions = builder.AddSystem(_TeamPositions(plant, models))
        positions.set_name("team_positions")
        to_pose = builder.AddSystem(MultibodyPositionToGeometryPose(plant))
        to_pose.set_name("position_to_geometry_pose")
        builder.Connect(positions.get_output_port(), to_pose.get_input_port())
        builder.Connect(
            to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id())
        )
    link = builder.AddSystem(RadioLinkSystem(names, multi.link, terrain, terrain.ceiling))
    link.set_name("radio_link")
    team: list[TeamRobot] = []
    true_poses: dict = {}
    all_stages: dict[str, list] = {}
    for k, (name, s, model) in enumerate(zip(names, scenarios, models, strict=True)):
        before = {id(x) for x in builder.GetSystems()}
        station, q = modules[k].add_team_station(
            builder, s, sources[k], plant, scene_graph, terrain, model, fidelity
        )
        if positions is not None:
            builder.Connect(q, positions.get_input_port(k))
        X_WB_true = station.X_WB_true
        true_poses[name] = X_WB_true
        mapper_system = team_mapper_for(station.mapper_system)
        stages = add_exploration_stages(
            builder, s, station, sources[k], mapper_system=mapper_system,
            explorer_system=TeamExplorationSystem,
            mapper_kwargs={"multi": multi}, explorer_kwargs={"multi": multi},
        )  # fmt: skip
        comms = builder.AddSystem(
            TeamCommsSystem(
                TeamComms(
                    name,
                    names,
                    multi,
                    scenario.sharing,
                    s.mapping.resolution,
                    s.mapping.tile_cells,
                    starts,
                    frame=Pose2.of_start(s.robot.start, float(starts[name][2])),
                    window_m=team_share_window(
                        multi, terrain.extent, s.mapping.resolution * s.mapping.tile_cells
                    ),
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
    for r in team:  # a LIDAR sees its teammates as boxes (their true poses)
        lidar = getattr(r.station.parts, "lidar", None)
        if lidar is None or len(team) < 2:
            continue
        mates = [m for m in team if m.name != r.name]
        boxes = builder.AddSystem(
            TeammateBoxes(
                {
                    m.name: platform_module(m.scenario.robot.platform).team_box(m.scenario.robot)
                    for m in mates
                }
            )  # fmt: skip
        )
        boxes.set_name(f"{r.name}/teammate_boxes")
        for m in mates:
            builder.Connect(true_poses[m.name], boxes.GetInputPort(f"X_WB_{m.name}"))
        builder.Connect(boxes.GetOutputPort("other_robots"), lidar.GetInputPort("other_robots"))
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
    the robot's radius clear around it (its platform's map rule), or two starts are closer than
    two footprints."""
    from hexdrake.evaluation.exploration import reachable_cells, truth_grid
    from hexdrake.mapping.traversability import slope_rule
    from hexdrake.terrain.generators import make_terrain

    hf = make_terrain(scenario.terrain, scenario.base_dir)
    starts = np.array([r.start[:2] for r in robots], dtype=float)
    radii = [footprint_radius(scenario, r) for r in robots]
    truths = {}
    for k, r in enumerate(robots):
        for j in range(k):
            d = float(np.linalg.norm(starts[k] - starts[j]))
            if d < radii[k] + radii[j]:
                raise ValueError(f"robot {r.name} starts {d:.2f} m from {robots[j].name}: "
                                 "their footprints overlap; list the starts under robots:")  # fmt: skip
        m = robot_scenario(scenario, r, k).mapping
        key = truth_rule_key(m)
        if key not in truths:
            truths[key] = truth_grid(hf, m.resolution, m.max_step, rule=slope_rule(m))
        truth = truths[key]
        ij = np.floor((starts[k] - truth.origin) / truth.resolution).astype(int)
        inside = np.all(ij >= 0) and np.all(ij < truth.heights.shape)
        if not inside or not reachable_cells(truth, starts[k], m.robot_radius)[ij[0], ij[1]]:
            raise ValueError(
                f"robot {r.name} would start at ({starts[k][0]:.2f}, {starts[k][1]:.2f}), "
                f"which is not walkable ground {m.robot_radius} m clear of obstacles; list the "
                "team's starts under robots: (or change multi.offsets)"
            )


def truth_rule_key(m) -> tuple:
    """The MapParams a robot's truth (truth_grid, reachable_cells) depends on: robots with the
    same key share one."""
    return (m.resolution, m.max_step, m.max_slope_deg, m.max_roughness, m.min_clearance,
            m.robot_radius)  # fmt: skip


def team_multi(scenario: Scenario, robots):
    """The team's multi section as its robots use it: a teammate's footprint (planning around
    it, the hold) the largest of the team's (footprint_radius), the mask over a teammate at
    least that footprint and 0.1 m."""
    m = scenario.multi
    r = max(footprint_radius(scenario, x) for x in robots)
    if r <= m.footprint_radius_m:
        return m
    return dataclasses.replace(m, footprint_radius_m=r, mask_radius_m=max(m.mask_radius_m,
                                                                          r + 0.1))  # fmt: skip


def footprint_radius(scenario: Scenario, robot) -> float:
    """m, a team's robot's footprint disc (contacts, starts): multi.footprint_radius_m for the
    hexapod; the circle a turn in place sweeps (half-diagonal) for the tracked robot, unless
    the multi section gives a larger footprint."""
    r = scenario.multi.footprint_radius_m
    if robot.platform == "tracked":
        r = max(r, robot.tracked.turning_radius())
    return float(r)
