"""The hexapod station: discrete MultibodyPlant + SceneGraph, the scenario's terrain, the PhantomX
hexapod standing at its start pose, and the GaitController driving its AX-12A servos (thesis 5.3).

`add_hexapod_station` adds all of it to a DiagramBuilder and leaves the gait's
`velocity_command` input open for the caller (a constant, a teleoperation script or the path
follower); `build_walk_diagram` closes it with a constant command.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.geometry import (
    AddContactMaterial,
    AddRigidHydroelasticProperties,
    Box,
    CollisionFilterDeclaration,
    MakeRenderEngineVtk,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    ProximityProperties,
    RenderEngineVtkParams,
    Role,
    SceneGraph,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import ModelInstanceIndex, RigidBody
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from hexdrake.locomotion.geometry import PHANTOMX, joint_names
from hexdrake.scenarios import Scenario
from hexdrake.systems.gait_controller import GaitController

HEXAPOD_SDF = Path(__file__).resolve().parent.parent.parent / "models" / "hexapod.sdf"
MODEL_NAME = "hexapod"
DROP_HEIGHT = 0.003  # m, start above the highest foothold so no foot starts inside the ground
CONTACT_APPROXIMATION = "lagged"  # SAP-family solver (PD servos need one; "lagged" is fastest)
FLAT_GROUND_SIZE = 40.0  # m, side of the Box ground used when the terrain module is absent


@dataclass
class HexapodStation:
    """Handles to what add_hexapod_station added."""

    plant: MultibodyPlant
    scene_graph: SceneGraph
    model: ModelInstanceIndex
    body: RigidBody
    gait: GaitController
    terrain: object  # hexdrake.terrain.heightfield.Heightfield, or None on the fallback Box
    meshcat: Meshcat | None
    visualizer: MeshcatVisualizer | None = None
    body_geometries: tuple = ()  # GeometryIds of the body link (belly / fall detection)

    def terrain_height(self, x, y):
        """Terrain surface height under world (x, y) (vectorised)."""
        if self.terrain is None:
            return np.zeros_like(np.asarray(x, dtype=float))
        return self.terrain.height_at(x, y)


def _add_box_ground(plant: MultibodyPlant, friction: float) -> None:
    props = ProximityProperties()
    AddRigidHydroelasticProperties(properties=props)
    AddContactMaterial(friction=CoulombFriction(friction, friction), properties=props)
    X_WG = RigidTransform([0.0, 0.0, -FLAT_GROUND_SIZE / 2])  # top face at z = 0
    box = Box(FLAT_GROUND_SIZE, FLAT_GROUND_SIZE, FLAT_GROUND_SIZE)
    plant.RegisterCollisionGeometry(plant.world_body(), X_WG, box, "ground_collision", props)
    plant.RegisterVisualGeometry(
        plant.world_body(), X_WG, box, "ground_visual", np.array([0.55, 0.5, 0.45, 1.0])
    )


def _add_world(plant: MultibodyPlant, scenario: Scenario):
    """The scenario's terrain on the world body; returns its Heightfield (None for the Box)."""
    friction = float(getattr(scenario.terrain, "friction", 0.8))
    try:
        from hexdrake.diagrams.terrain import add_terrain
        from hexdrake.terrain.generators import make_terrain
    except ImportError:  # terrain module not installed: flat Box ground only
        if scenario.terrain.kind != "flat" or scenario.terrain.heightfield:
            raise
        _add_box_ground(plant, friction)
        return None
    heightfield = make_terrain(scenario.terrain, scenario.base_dir)
    add_terrain(plant, heightfield, friction=friction)
    return heightfield


def add_hexapod_station(
    builder: DiagramBuilder,
    scenario: Scenario,
    meshcat: Meshcat | None = None,
    *,
    renderer: bool = False,
) -> HexapodStation:
    """Adds plant, scene graph, terrain, robot, gait controller (and optional Meshcat) to builder.

    The robot stands at scenario.robot.start = [x, y, yaw] on the terrain surface, its gait's
    `velocity_command` input is left unconnected. With renderer=True a VTK render engine named
    "vtk" is added for cameras.
    """
    if scenario.simulation.time_step <= 0:
        raise ValueError(
            "add_hexapod_station needs a discrete plant: simulation.time_step must be positive, "
            f"got {scenario.simulation.time_step}"
        )
    config = MultibodyPlantConfig(
        time_step=scenario.simulation.time_step,
        discrete_contact_approximation=CONTACT_APPROXIMATION,
        contact_model="hydroelastic_with_fallback",
    )
    plant, scene_graph = AddMultibodyPlant(config, builder)
    if renderer:
        scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    terrain = _add_world(plant, scenario)
    model = Parser(plant).AddModels(str(HEXAPOD_SDF))[0]
    plant.Finalize()

    # The robot's own links never collide with each other (the real legs do not reach).
    bodies = [plant.get_body(i) for i in plant.GetBodyIndices(model)]
    robot_geometries = plant.CollectRegisteredGeometries(bodies)
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeWithin(robot_geometries)
    )
    body = plant.GetBodyByName("body", model)

    gait = builder.AddSystem(GaitController(scenario.robot.gait))
    gait.set_name("gait_controller")
    builder.Connect(
        gait.GetOutputPort("desired_state"),
        plant.get_desired_state_input_port(model),
    )
    _set_start_pose(plant, model, body, gait, scenario, terrain)

    visualizer = None
    if meshcat is not None:
        visualizer = MeshcatVisualizer.AddToBuilder(
            builder,
            scene_graph,
            meshcat,
            MeshcatVisualizerParams(role=Role.kIllustration, prefix="visual"),
        )
    return HexapodStation(
        plant=plant,
        scene_graph=scene_graph,
        model=model,
        body=body,
        gait=gait,
        terrain=terrain,
        meshcat=meshcat,
        visualizer=visualizer,
        body_geometries=tuple(plant.GetCollisionGeometriesForBody(body)),
    )


def _set_start_pose(plant, model, body, gait: GaitController, scenario: Scenario, terrain):
    """Standing pose: joints at the gait's neutral IK, body above the highest foothold."""
    x, y, yaw = scenario.robot.start
    q0 = gait.initial_joint_positions()
    for name, q in zip(joint_names(), q0, strict=True):
        plant.GetJointByName(name, model).set_default_angle(float(q))
    R_WB = RotationMatrix.MakeZRotation(yaw)
    p_B_feet = gait.gait.neutral_B
    p_W_feet = (R_WB.matrix() @ p_B_feet.T).T + [x, y, 0.0]
    if terrain is None:
        ground = 0.0
    else:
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
    "PHANTOMX",
    "HexapodStation",
    "add_hexapod_station",
    "build_walk",
    "build_walk_diagram",
    "check_actuator_order",
]
