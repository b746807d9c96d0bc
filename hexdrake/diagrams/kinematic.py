"""The kinematic station: the same hexapod model, terrain and sensors as the dynamic station,
but the body is moved by the commanded velocity over the terrain surface (KinematicHexapod)
instead of by contact dynamics. For fast batch exploration runs (`--fidelity kinematic`).

The MultibodyPlant here is only a geometry source: it is registered with the SceneGraph and
posed through MultibodyPositionToGeometryPose, but never stepped.
"""

from dataclasses import dataclass

from pydrake.geometry import (
    MakeRenderEngineVtk,
    Meshcat,
    MeshcatVisualizer,
    RenderEngineVtkParams,
    SceneGraph,
)
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex, RigidBody
from pydrake.systems.framework import DiagramBuilder, OutputPort
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from hexdrake.diagrams.hexapod import (
    HEXAPOD_SDF,
    add_robot_visualizer,
    require_hexapod,
    set_start_pose,
)
from hexdrake.diagrams.world import add_world
from hexdrake.locomotion.kinematic_walker import KinematicWalker
from hexdrake.scenarios import Scenario
from hexdrake.systems.gait_controller import GaitController
from hexdrake.systems.kinematic_hexapod import KinematicHexapod
from hexdrake.systems.stage_timing import timed

KINEMATIC_PERIOD_S = 0.02  # s, 50 Hz body and leg update


@dataclass
class KinematicStation:
    plant: MultibodyPlant  # geometry source only (not in the diagram)
    scene_graph: SceneGraph
    model: ModelInstanceIndex
    body: RigidBody
    robot: KinematicHexapod
    terrain: object
    meshcat: Meshcat | None
    visualizer: MeshcatVisualizer | None = None

    @property
    def velocity_command_input(self):
        return self.robot.GetInputPort("velocity_command")

    @property
    def X_WB_true_output(self) -> OutputPort:
        return self.robot.GetOutputPort("X_WB_true")

    def terrain_height(self, x, y):
        return self.terrain.height_at(x, y)


def add_kinematic_station(
    builder: DiagramBuilder,
    scenario: Scenario,
    meshcat: Meshcat | None = None,
    *,
    renderer: bool = False,
) -> KinematicStation:
    require_hexapod(scenario)
    scene_graph = builder.AddSystem(SceneGraph())
    scene_graph.set_name("scene_graph")
    if renderer:
        scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    terrain = add_world(plant, scenario)
    model = Parser(plant).AddModels(str(HEXAPOD_SDF))[0]
    plant.Finalize()
    body = plant.GetBodyByName("body", model)
    gait_system = GaitController(scenario.robot.gait)  # for the standing pose only
    set_start_pose(plant, model, body, gait_system, scenario, terrain)
    walker = KinematicWalker(gait_system.gait, terrain.height_at)
    robot = builder.AddSystem(
        timed(KinematicHexapod)(
            walker, plant, model, body, scenario.robot.start, KINEMATIC_PERIOD_S
        )
    )
    robot.set_name("kinematic_hexapod")
    to_pose = builder.AddSystem(MultibodyPositionToGeometryPose(plant))
    to_pose.set_name("position_to_geometry_pose")
    builder.Connect(robot.GetOutputPort("q"), to_pose.get_input_port())
    builder.Connect(
        to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id())
    )
    visualizer = add_robot_visualizer(builder, scene_graph, meshcat)
    return KinematicStation(plant, scene_graph, model, body, robot, terrain, meshcat, visualizer)
