"""Drake tests of hexdrake.diagrams.terrain: compliant-hydroelastic spheres dropped on blocks and
in a V-shaped ramp come to rest on the true surface (not its convex hull); the terrain's roles,
friction and textured rendering."""

import numpy as np
import pytest

from hexdrake.diagrams.terrain import add_terrain
from hexdrake.terrain.heightfield import Heightfield

pydrake = pytest.importorskip("pydrake")

from pydrake.geometry import (  # noqa: E402
    AddCompliantHydroelasticProperties,
    AddContactMaterial,
    ProximityProperties,
    Role,
    Sphere,
)
from pydrake.math import RigidTransform  # noqa: E402
from pydrake.multibody.plant import (  # noqa: E402
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import SpatialInertia  # noqa: E402
from pydrake.systems.analysis import Simulator  # noqa: E402
from pydrake.systems.framework import DiagramBuilder  # noqa: E402

R_BALL = 0.02  # m, about a PhantomX foot


def _build(hf, cache_dir, n_balls=1):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(
            time_step=0.002,
            contact_model="hydroelastic_with_fallback",
            discrete_contact_approximation="lagged",
        ),
        builder,
    )
    add_terrain(plant, hf, cache_dir=cache_dir)
    balls = []
    for k in range(n_balls):
        ball = plant.AddRigidBody(f"ball{k}", SpatialInertia.SolidSphereWithMass(0.1, R_BALL))
        props = ProximityProperties()
        AddCompliantHydroelasticProperties(
            resolution_hint=0.01, hydroelastic_modulus=5e6, properties=props
        )
        AddContactMaterial(dissipation=5.0, friction=CoulombFriction(0.8, 0.8), properties=props)
        plant.RegisterCollisionGeometry(ball, RigidTransform(), Sphere(R_BALL), f"ball{k}", props)
        balls.append(ball)
    plant.Finalize()
    diagram = builder.Build()
    return diagram, plant, scene_graph, balls


def _rest_height(hf, x, y, r=R_BALL):
    """Brute force: the lowest centre height of a sphere at (x, y) that clears every sample box."""
    xc, yc = hf.sample_centres()
    X, Y = np.meshgrid(xc, yc, indexing="ij")
    half = hf.resolution / 2
    dx = np.maximum(np.abs(X - x) - half, 0)
    dy = np.maximum(np.abs(Y - y) - half, 0)
    d2 = dx * dx + dy * dy
    near = d2 < r * r
    return float(np.max(hf.heights[near] + np.sqrt(r * r - d2[near])))


def _drop(diagram, plant, balls, starts, duration=1.0):
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    pc = plant.GetMyMutableContextFromRoot(ctx)
    for ball, (x, y, z) in zip(balls, starts, strict=True):
        plant.SetFreeBodyPose(pc, ball, RigidTransform([x, y, z]))
    sim.AdvanceTo(duration)
    p = np.array([plant.EvalBodyPoseInWorld(pc, b).translation() for b in balls])
    v = np.array([plant.EvalBodySpatialVelocityInWorld(pc, b).translational() for b in balls])
    return p, v


@pytest.mark.timeout(300)
def test_spheres_rest_on_blocks_and_floor_not_on_the_hull(tmp_path):
    H = np.zeros((48, 48))  # 1.2 m square, 2.5 cm samples
    H[8:18, 8:18] = 0.05  # a 25 cm block, 5 cm high
    H[30:36, 10:40] = 0.02  # a 15 x 75 cm board, 2 cm high
    hf = Heightfield(H, 0.025, [-0.6, -0.6])
    diagram, plant, _, balls = _build(hf, tmp_path, n_balls=4)
    starts = [(-0.28, -0.28, 0.12), (0.0, 0.0, 0.1), (0.22, 0.0, 0.1), (0.5, 0.5, 0.1)]
    p, v = _drop(diagram, plant, balls, starts)
    expected = [0.05 + R_BALL, R_BALL, 0.02 + R_BALL, R_BALL]
    np.testing.assert_allclose(p[:, 2], expected, atol=0.002)  # hydroelastic penetration < 2 mm
    np.testing.assert_allclose(p[:, :2], np.array(starts)[:, :2], atol=0.002)
    assert np.abs(v).max() < 0.01  # at rest


@pytest.mark.timeout(300)
def test_spheres_rest_in_a_v_ramp_on_the_true_surface(tmp_path):
    res = 0.025
    x = (np.arange(40) + 0.5) * res - 0.5
    H = np.tile(0.15 * np.abs(x)[:, None], (1, 24))  # a V trough of 3.75 mm steps, slope 0.15
    hf = Heightfield(H, res, [-0.5, -0.3])
    diagram, plant, _, balls = _build(hf, tmp_path, n_balls=2)
    p, v = _drop(diagram, plant, balls, [(0.21, 0.0, 0.12), (0.01, -0.1, 0.1)], duration=2.0)
    # Both rest on the stepped surface where they are; the convex hull of the tile would have
    # held them at the trough's rim height (7.5 cm).
    for x_end, y_end, z_end in p:
        assert abs(z_end - _rest_height(hf, x_end, y_end)) < 0.002
        assert z_end < 0.05 + R_BALL
    assert p[1, 2] < 0.01 + R_BALL
    assert np.abs(v[0]).max() < 0.01  # held by a step; the other may still roll in the trough


@pytest.mark.timeout(300)
def test_terrain_roles_friction_and_large_terrain_tiling(tmp_path):
    H = np.zeros((200, 120))  # 5 x 3 m at 2.5 cm
    H[50:60, 50:60] = 0.04
    hf = Heightfield(H, 0.025)
    diagram, plant, scene_graph, _ = _build(hf, tmp_path, n_balls=0)
    ctx = diagram.CreateDefaultContext()
    inspector = (
        scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(ctx)).inspector()
    )
    frame = inspector.world_frame_id()
    collision = inspector.GetGeometries(frame, Role.kProximity)
    assert len(collision) == 3 * 2  # 2 m tiles
    for g in collision:
        props = inspector.GetProximityProperties(g)
        assert props.HasProperty("hydroelastic", "compliance_type")
        friction = props.GetProperty("material", "coulomb_friction")
        assert friction.static_friction() == pytest.approx(0.8)
    assert len(inspector.GetGeometries(frame, Role.kIllustration)) == 1
    assert len(inspector.GetGeometries(frame, Role.kPerception)) == 1


@pytest.mark.timeout(300)
def test_depth_and_colour_render_of_the_terrain(tmp_path):
    from pydrake.geometry import (
        ClippingRange,
        ColorRenderCamera,
        DepthRange,
        DepthRenderCamera,
        MakeRenderEngineVtk,
        RenderCameraCore,
        RenderEngineVtkParams,
    )
    from pydrake.math import RollPitchYaw
    from pydrake.systems.sensors import CameraInfo, RgbdSensor

    H = np.zeros((80, 80))
    H[:, 40:] = 0.1  # the +y half is a 10 cm step up
    hf = Heightfield(H, 0.025, [-1.0, -1.0])
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.002), builder)
    add_terrain(plant, hf, cache_dir=tmp_path)
    plant.Finalize()
    scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    core = RenderCameraCore(
        "vtk", CameraInfo(64, 48, np.deg2rad(30)), ClippingRange(0.05, 5.0), RigidTransform()
    )
    # Looking straight down (+z optical axis = -z world) from 1 m above the floor at x = 0.
    X_WC = RigidTransform(RollPitchYaw(np.pi, 0, 0), [0.0, 0.0, 1.0])
    cam = builder.AddSystem(
        RgbdSensor(
            scene_graph.world_frame_id(),
            X_WC,
            ColorRenderCamera(core),
            DepthRenderCamera(core, DepthRange(0.05, 5.0)),
        )
    )
    builder.Connect(scene_graph.get_query_output_port(), cam.query_object_input_port())
    diagram = builder.Build()
    ctx = cam.GetMyContextFromRoot(diagram.CreateDefaultContext())
    depth = cam.depth_image_32F_output_port().Eval(ctx).data[:, :, 0]
    colour = cam.color_image_output_port().Eval(ctx).data[:, :, :3]
    # Camera y (image rows, down) is world -y: the top rows see the step (+y), the bottom the floor.
    assert depth[2, 32] == pytest.approx(0.9, abs=1e-3)
    assert depth[45, 32] == pytest.approx(1.0, abs=1e-3)
    assert colour.std() > 10  # textured, not a flat colour
