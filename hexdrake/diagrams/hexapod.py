"""The hexapod station: discrete MultibodyPlant + SceneGraph, the scenario's terrain, the PhantomX
hexapod standing at its start pose, and the GaitController driving its AX-12A servos (thesis 5.3).

`add_hexapod_station` adds all of it to a DiagramBuilder and leaves the gait's
`velocity_command` input open for the caller (a constant, a teleoperation script or the path
follower); `build_walk_diagram` closes it with a constant command.
"""

from dataclasses import dataclass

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
from pydrake.systems.primitives import ConstantVectorSource, MatrixGain

from hexdrake.locomotion.geometry import PHANTOMX, joint_names
from hexdrake.models import HEXAPOD_SDF
from hexdrake.scenarios import Scenario
from hexdrake.systems.gait_controller import GaitController
from hexdrake.systems.stage_timing import timed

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


def add_world(plant: MultibodyPlant, scenario: Scenario):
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
    true_attitude: bool = True,
) -> HexapodStation:
    """Adds plant, scene graph, terrain, robot, gait controller (and optional Meshcat) to builder.

    The robot stands at scenario.robot.start = [x, y, yaw] on the terrain surface, its gait's
    `velocity_command` input is left unconnected. With renderer=True a VTK render engine named
    "vtk" is added for cameras. The gait's `joint_positions` input gets the measured servo
    angles; its `body_quaternion` input gets the plant's true body orientation unless
    true_attitude=False, which leaves it for an estimator (or open, for an open-loop gait).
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
    terrain = add_world(plant, scenario)
    model = Parser(plant).AddModels(str(HEXAPOD_SDF))[0]
    plant.Finalize()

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

    visualizer = add_robot_visualizer(builder, scene_graph, meshcat)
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


def set_start_pose(plant, model, body, gait: GaitController, scenario: Scenario, terrain):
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


def body_underside_B(nx: int = 7, ny: int = 4) -> np.ndarray:
    """(nx * ny, 3) points on the underside of the body plates, in B (clearance probes)."""
    sx, sy, sz = PHANTOMX.body_size
    gx, gy = np.meshgrid(np.linspace(-sx / 2, sx / 2, nx), np.linspace(-sy / 2, sy / 2, ny))
    return np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, -sz / 2)])


def _body_in_contact(station: HexapodStation, plant_context) -> bool:
    results = station.plant.get_contact_results_output_port().Eval(plant_context)
    ids = set(station.body_geometries)
    for k in range(results.num_hydroelastic_contacts()):
        surface = results.hydroelastic_contact_info(k).contact_surface()
        if surface.id_M() in ids or surface.id_N() in ids:
            return True
    for k in range(results.num_point_pair_contacts()):
        pair = results.point_pair_contact_info(k).point_pair()
        if pair.id_A in ids or pair.id_B in ids:
            return True
    return False


def simulate_walk(
    scenario: Scenario,
    v_cmd,
    duration: float,
    *,
    meshcat: Meshcat | None = None,
    record: bool = False,
    sample_period: float = 0.05,
) -> tuple[dict, HexapodStation]:
    """Walks under a constant command for `duration` s of simulated time; returns the figures
    of walk_metrics plus wall_time_s and real_time_factor, and the station.

    With a meshcat and record=True the run is recorded into the Meshcat animation (publish it
    and save `meshcat.StaticHtml()` for a self-contained replay).
    """
    import time

    from pydrake.math import RollPitchYaw
    from pydrake.systems.analysis import Simulator

    from hexdrake.locomotion.walk_metrics import WalkSamples, walk_metrics

    if not duration > 0:
        raise ValueError(f"walk duration must be positive (s), got {duration}")
    diagram, station = build_walk(scenario, v_cmd, meshcat)
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(scenario.simulation.realtime_rate)
    context = simulator.get_mutable_context()
    plant_context = station.plant.GetMyContextFromRoot(context)
    if record and station.visualizer is not None:
        station.visualizer.StartRecording()
    probes_B = body_underside_B()
    rows: list[tuple] = []

    def sample() -> None:
        X_WB = station.plant.EvalBodyPoseInWorld(plant_context, station.body)
        p_W = (X_WB.rotation().matrix() @ probes_B.T).T + X_WB.translation()
        clearance = float(np.min(p_W[:, 2] - station.terrain_height(p_W[:, 0], p_W[:, 1])))
        rpy = RollPitchYaw(X_WB.rotation()).vector()
        contact = _body_in_contact(station, plant_context)
        rows.append((context.get_time(), X_WB.translation().copy(), rpy, clearance, contact))

    wall0 = time.perf_counter()
    simulator.Initialize()
    sample()
    n = max(1, int(np.ceil(duration / sample_period - 1e-9)))
    for k in range(1, n + 1):
        simulator.AdvanceTo(min(duration, k * sample_period))
        sample()
    wall = time.perf_counter() - wall0
    if record and station.visualizer is not None:
        station.visualizer.StopRecording()
        station.visualizer.PublishRecording()
    samples = WalkSamples(
        t=np.array([r[0] for r in rows]),
        p_WB=np.array([r[1] for r in rows]),
        rpy=np.array([r[2] for r in rows]),
        clearance=np.array([r[3] for r in rows]),
        body_contact=np.array([r[4] for r in rows], dtype=bool),
    )
    metrics = walk_metrics(samples)
    metrics["wall_time_s"] = wall
    metrics["real_time_factor"] = metrics["sim_time_s"] / wall if wall > 0 else float("inf")
    return metrics, station


__all__ = [
    "HEXAPOD_SDF",
    "PHANTOMX",
    "HexapodStation",
    "add_hexapod_station",
    "build_walk",
    "build_walk_diagram",
    "check_actuator_order",
    "simulate_walk",
]
