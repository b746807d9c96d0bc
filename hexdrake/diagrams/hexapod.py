"""The hexapod station: discrete MultibodyPlant + SceneGraph, the scenario's terrain, the PhantomX
hexapod standing at its start pose, and the GaitController driving its AX-12A servos (thesis 5.3).

`add_hexapod_station` adds all of it to a DiagramBuilder and leaves the gait's
`velocity_command` input open for the caller (a constant, a teleoperation script or the path
follower); `build_walk_diagram` closes it with a constant command.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import (
    CollisionFilterDeclaration,
    MakeRenderEngineVtk,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    RenderEngineVtkParams,
    Role,
    SceneGraph,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    MultibodyPlant,
)
from pydrake.multibody.tree import ModelInstanceIndex, RigidBody
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, MatrixGain

from hexdrake.diagrams.world import add_world, dynamic_plant_config
from hexdrake.locomotion.geometry import PHANTOMX, joint_names
from hexdrake.models import HEXAPOD_SDF
from hexdrake.scenarios import Scenario
from hexdrake.systems.gait_controller import GaitController
from hexdrake.systems.stage_timing import timed
from hexdrake.terrain.heightfield import Heightfield

DROP_HEIGHT = 0.003  # m, start above the highest foothold so no foot starts inside the ground


@dataclass
class HexapodStation:
    """Handles to what add_hexapod_station added."""

    plant: MultibodyPlant
    scene_graph: SceneGraph
    model: ModelInstanceIndex
    body: RigidBody
    gait: GaitController
    terrain: Heightfield
    meshcat: Meshcat | None
    visualizer: MeshcatVisualizer | None = None
    body_geometries: tuple = ()  # GeometryIds of the body link (belly / fall detection)

    def terrain_height(self, x, y):
        """Terrain surface height under world (x, y) (vectorised)."""
        return self.terrain.height_at(x, y)


def add_hexapod_station(
    builder: DiagramBuilder,
    scenario: Scenario,
    meshcat: Meshcat | None = None,
    *,
    renderer: bool = False,
    true_attitude: bool = True,
) -> HexapodStation:
    """Adds plant, scene graph, terrain, robot, gait controller (and optional Meshcat) to builder.

    The robot stands at scenario.robot.start = [x, y, yaw] on the terrain surface, its gait's
    `velocity_command` input is left unconnected. With renderer=True a VTK render engine named
    "vtk" is added for cameras. The gait's `joint_positions` input gets the measured servo
    angles; its `body_quaternion` input gets the plant's true body orientation unless
    true_attitude=False, which leaves it for an estimator (or open, for an open-loop gait).
    """
    require_hexapod(scenario)
    if scenario.simulation.time_step <= 0:
        raise ValueError(
            "add_hexapod_station needs a discrete plant: simulation.time_step must be positive, "
            f"got {scenario.simulation.time_step}"
        )
    plant, scene_graph = AddMultibodyPlant(dynamic_plant_config(scenario), builder)
    if renderer:
        scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    terrain = add_world(plant, scenario)
    model = Parser(plant).AddModels(str(HEXAPOD_SDF))[0]
    plant.Finalize()
    station = finish_hexapod(builder, plant, scene_graph, model, scenario, terrain,
                             true_attitude=true_attitude)  # fmt: skip
    station.meshcat = meshcat
    station.visualizer = add_robot_visualizer(builder, scene_graph, meshcat)
    return station


def finish_hexapod(builder, plant, scene_graph, model, scenario: Scenario, terrain, *,
                   true_attitude: bool = True) -> HexapodStation:  # fmt: skip
    """The hexapod model instance `model` of a finalized discrete plant made a station: its
    links kept from colliding with each other, its gait controller on its desired-state input
    with the servo angles (and the true attitude) fed back, its default pose at the scenario's
    start (add_hexapod_station; a team's plant holds several)."""
    # The robot's own links never collide with each other (the real legs do not reach).
    bodies = [plant.get_body(i) for i in plant.GetBodyIndices(model)]
    robot_geometries = plant.CollectRegisteredGeometries(bodies)
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeWithin(robot_geometries)
    )
    body = plant.GetBodyByName("body", model)

    gait = builder.AddSystem(timed(GaitController)(scenario.robot.gait))  # timed: Table 4
    gait.set_name("gait_controller")
    builder.Connect(
        gait.GetOutputPort("desired_state"),
        plant.get_desired_state_input_port(model),
    )
    # Attitude feedback of the driver: the body's orientation quaternion from the plant state
    # (the IMU's attitude; an estimator may be wired here instead).
    if true_attitude:
        q_start = body.floating_positions_start()
        selector = np.zeros((4, plant.num_multibody_states()))
        selector[np.arange(4), q_start + np.arange(4)] = 1.0
        attitude = builder.AddSystem(MatrixGain(selector))
        attitude.set_name("body_attitude")
        builder.Connect(plant.get_state_output_port(), attitude.get_input_port())
        builder.Connect(attitude.get_output_port(), gait.GetInputPort("body_quaternion"))
    # Servo feedback: the measured joint angles, in joint_names() order.
    joints = [plant.GetJointByName(n, model).index() for n in joint_names()]
    servo_angles = builder.AddSystem(
        MatrixGain(plant.MakeStateSelectorMatrix(joints)[: len(joints), :])
    )
    servo_angles.set_name("servo_angles")
    builder.Connect(plant.get_state_output_port(), servo_angles.get_input_port())
    builder.Connect(servo_angles.get_output_port(), gait.GetInputPort("joint_positions"))
    set_start_pose(plant, model, body, gait, scenario, terrain)

    return HexapodStation(
        plant=plant,
        scene_graph=scene_graph,
        model=model,
        body=body,
        gait=gait,
        terrain=terrain,
        meshcat=None,
        body_geometries=tuple(plant.GetCollisionGeometriesForBody(body)),
    )


def require_hexapod(scenario: Scenario) -> None:
    """Raises ValueError unless the scenario's robot is the hexapod (walks, trials and the soak
    are built for it only; the exploration builder asks the scenario's platform)."""
    if scenario.robot.platform != "hexapod":
        raise ValueError(
            f"this command builds the hexapod, but the scenario's robot.platform is "
            f"{scenario.robot.platform}; `hexdrake explore` runs the {scenario.robot.platform} robot"
        )


def add_robot_visualizer(
    builder: DiagramBuilder, scene_graph: SceneGraph, meshcat: Meshcat | None, period_s=None
) -> MeshcatVisualizer | None:
    """Meshcat drawing of the illustration geometry (robot and terrain); None without Meshcat.
    period_s sets the publish (and recording) period, default Drake's."""
    if meshcat is None:
        return None
    params = MeshcatVisualizerParams(role=Role.kIllustration, prefix="visual")
    if period_s is not None:
        params.publish_period = period_s
    return MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)


def check_start_on_terrain(start, p_W_feet, terrain: Heightfield) -> None:
    """Raises ValueError unless the start pose and its footholds (K, 2) lie on the terrain (a
    robot started beyond the terrain's edge has nothing to stand on or to map)."""
    xmin, ymin, xmax, ymax = terrain.extent
    pts = np.vstack([np.asarray(start, dtype=float)[:2], np.asarray(p_W_feet, dtype=float)])
    inside = (pts[:, 0] >= xmin) & (pts[:, 0] < xmax) & (pts[:, 1] >= ymin) & (pts[:, 1] < ymax)
    if not np.all(inside):
        what = "start position" if not inside[0] else "footprint around the start"
        raise ValueError(
            f"robot.start {list(start)}: the robot's {what} is outside the terrain, which covers "
            f"x {xmin:g}..{xmax:g} m, y {ymin:g}..{ymax:g} m; move the start inside, at least "
            f"{np.max(np.linalg.norm(pts[1:] - pts[0], axis=1)):.2f} m from the edge"
        )


def set_start_pose(plant, model, body, gait: GaitController, scenario: Scenario, terrain):
    """Standing pose: joints at the gait's neutral IK, body above the highest foothold."""
    x, y, yaw = scenario.robot.start
    q0 = gait.initial_joint_positions()
    for name, q in zip(joint_names(), q0, strict=True):
        plant.GetJointByName(name, model).set_default_angle(float(q))
    R_WB = RotationMatrix.MakeZRotation(yaw)
    p_B_feet = gait.gait.neutral_B
    p_W_feet = (R_WB.matrix() @ p_B_feet.T).T + [x, y, 0.0]
    check_start_on_terrain(scenario.robot.start, p_W_feet[:, :2], terrain)
    ground = float(np.max(terrain.height_at(p_W_feet[:, 0], p_W_feet[:, 1])))
    z = ground + scenario.robot.gait.stance_height + DROP_HEIGHT
    plant.SetDefaultFloatingBaseBodyPose(body, RigidTransform(R_WB, [x, y, z]))


def check_actuator_order(plant: MultibodyPlant, model: ModelInstanceIndex) -> None:
    """Raises if the plant's actuators are not in joint_names() order (the gait's vector order)."""
    names = [
        plant.get_joint_actuator(i).joint().name() for i in plant.GetJointActuatorIndices(model)
    ]
    if names != joint_names():
        raise ValueError(f"actuator order {names} differs from joint_names() {joint_names()}")


def build_walk(
    scenario: Scenario, v_cmd, meshcat: Meshcat | None = None
) -> tuple[Diagram, HexapodStation]:
    """A finished walking Diagram under a constant [v_forward, w_yaw] command, and its station."""
    v_cmd = np.asarray(v_cmd, dtype=float).reshape(-1)
    if v_cmd.shape != (2,) or not np.all(np.isfinite(v_cmd)):
        raise ValueError(f"v_cmd must be a finite [v_forward m/s, w_yaw rad/s], got {v_cmd}")
    builder = DiagramBuilder()
    station = add_hexapod_station(builder, scenario, meshcat)
    check_actuator_order(station.plant, station.model)
    source = builder.AddSystem(ConstantVectorSource(v_cmd))
    source.set_name("velocity_command")
    builder.Connect(source.get_output_port(), station.gait.GetInputPort("velocity_command"))
    diagram = builder.Build()
    diagram.set_name("hexapod_walk")
    return diagram, station


def build_walk_diagram(scenario: Scenario, v_cmd, meshcat: Meshcat | None = None) -> Diagram:
    """build_walk without the station handles."""
    return build_walk(scenario, v_cmd, meshcat)[0]


__all__ = [
    "HEXAPOD_SDF",
    "add_world",
    "PHANTOMX",
    "HexapodStation",
    "add_hexapod_station",
    "build_walk",
    "build_walk_diagram",
    "check_actuator_order",
]
