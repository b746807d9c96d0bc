"""ElevationMapperSystem through its ports, on a depth image rendered by Drake's VTK renderer:
a box standing on flat ground must appear as untraversable cells where it stands."""

import numpy as np
import pytest
from pydrake.geometry import Box, MakeRenderEngineVtk, RenderEngineVtkParams
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from hexdrake.diagrams.sensors import make_rgbd_sensor, rgbd_cameras
from hexdrake.localization.params import SensorsConfig
from hexdrake.mapping import CellClass, MapParams
from hexdrake.systems.elevation_mapper_system import ElevationMapperSystem

BOX_CENTER = np.array([1.5, 0.2])  # m, world (x, y) of the box
BOX_SIZE = (0.3, 0.3, 0.2)  # m


@pytest.fixture(scope="module")
def rendered():
    """Depth image of a 20 cm box on the ground seen from a camera 0.35 m up, pitched down."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    W = plant.world_body()
    plant.RegisterVisualGeometry(
        W, RigidTransform([0, 0, -0.5]), Box(20, 20, 1.0), "ground", [0.5, 0.5, 0.5, 1]
    )
    plant.RegisterVisualGeometry(
        W, RigidTransform([*BOX_CENTER, 0.1]), Box(*BOX_SIZE), "box", [0.8, 0.2, 0.2, 1]
    )
    plant.Finalize()
    # Body B at the origin, 0.25 m above the ground; camera C 0.1 m above it, looking along +x
    # of the body and pitched 30 deg down (Drake camera frame: +z optical, +y down).
    X_WB = RigidTransform([0.0, 0.0, 0.25])
    R_BC = RollPitchYaw(-np.pi / 2 - np.radians(30), 0, -np.pi / 2).ToRotationMatrix()
    X_BC = RigidTransform(R_BC, [0.08, 0.0, 0.1])
    params = SensorsConfig()
    sensor = builder.AddSystem(make_rgbd_sensor(scene_graph.world_frame_id(), X_WB @ X_BC, params))
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    depth = sensor.depth_image_32F_output_port().Eval(sensor.GetMyContextFromRoot(ctx))
    _, depth_camera = rgbd_cameras(params)
    return depth, depth_camera.core().intrinsics(), X_WB, X_BC


def _mapper(rendered, **kw):
    depth, info, X_WB, X_BC = rendered
    mapper = ElevationMapperSystem(MapParams(resolution=0.05, **kw), info, X_BC)
    ctx = mapper.CreateDefaultContext()
    mapper.GetInputPort("depth_image").FixValue(ctx, depth)
    mapper.GetInputPort("pose_estimate").FixValue(ctx, X_WB)
    mapper.GetInputPort("clear_request").FixValue(ctx, np.zeros(0))
    return mapper, ctx


def _update(mapper, ctx):
    state = mapper.AllocateContext().get_mutable_state()  # scratch state of the right shape
    mapper.CalcForcedUnrestrictedUpdate(ctx, state)
    ctx.SetAbstractState(0, state.get_abstract_state(0).get_value())
    return mapper.GetOutputPort("map").Eval(ctx)


def test_box_appears_untraversable_where_it_stands(rendered):
    mapper, ctx = _mapper(rendered)
    snap = _update(mapper, ctx)
    L = snap.layers
    centre = L.world_to_index(BOX_CENTER)
    # The flat box top passes eq. (24) but lies within the robot radius of its own edges.
    assert L.cell_class[tuple(centre)] == CellClass.GROWN
    assert L.elevation[tuple(centre)] == pytest.approx(0.2, abs=0.01)
    edge = L.world_to_index(BOX_CENTER - [BOX_SIZE[0] / 2 - 0.01, 0])  # the near edge
    assert L.cell_class[tuple(edge)] == CellClass.UNTRAVERSABLE
    # The floor between robot and box is known flat ground.
    floor = L.world_to_index([0.9, 0.2])
    assert L.cell_class[tuple(floor)] in (CellClass.TRAVERSABLE, CellClass.FRONTIER)
    assert abs(L.elevation[tuple(floor)]) < 0.01
    # Untraversable cells lie on the box's footprint (or its edge cells), nowhere else.
    ij = np.argwhere(L.cell_class == CellClass.UNTRAVERSABLE)
    xy = L.index_to_world(ij)
    # (a cell holding part of a vertical face takes its top height, so the rim may be 2 cells)
    half = np.array(BOX_SIZE[:2]) / 2 + 2 * L.resolution
    assert len(ij) >= 8 and np.all(np.abs(xy - BOX_CENTER) <= half + 1e-9)
    # Nothing behind the sensor range or under the robot body is mapped.
    assert L.cell_class[tuple(L.world_to_index([0.0, 0.0]))] == CellClass.UNKNOWN


def test_clear_request_clears_then_next_update_restores(rendered):
    mapper, ctx = _mapper(rendered)
    _update(mapper, ctx)
    mapper.GetInputPort("clear_request").FixValue(ctx, np.array([*BOX_CENTER, 0.3]))
    mapper.GetInputPort("depth_image").FixValue(ctx, type(rendered[0])())  # no new image
    cleared = mapper.map.snapshot()
    n_before = (cleared.layers.cell_class == CellClass.UNTRAVERSABLE).sum()
    assert n_before > 0
    mapper.map.clear_untraversable(BOX_CENTER, 0.3)
    after = mapper.map.snapshot().layers
    assert after.cell_class[tuple(after.world_to_index(BOX_CENTER))] == CellClass.TRAVERSABLE
    assert (after.cell_class == CellClass.UNTRAVERSABLE).sum() < n_before
    snap = _update(mapper, ctx)  # process() classifies the cells again from their heights
    L = snap.layers
    assert (L.cell_class == CellClass.UNTRAVERSABLE).sum() == n_before


def test_estimated_pose_places_the_cloud(rendered):
    """A pose estimate 0.5 m off in x shifts the mapped box by 0.5 m: the map is built in the
    estimated frame, as on the real robot."""
    depth, info, X_WB, X_BC = rendered
    mapper, ctx = _mapper(rendered)
    mapper.GetInputPort("pose_estimate").FixValue(ctx, RigidTransform([0.5, 0.0, 0.25]))
    L = _update(mapper, ctx).layers
    assert L.cell_class[tuple(L.world_to_index(BOX_CENTER + [0.5, 0]))] == CellClass.GROWN
    assert L.elevation[tuple(L.world_to_index(BOX_CENTER + [0.5, 0]))] == pytest.approx(
        0.2, abs=0.01
    )
