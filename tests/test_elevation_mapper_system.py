"""ElevationMapperSystem through its ports, on a depth image rendered by Drake's VTK renderer:
a box standing on flat ground must appear as untraversable cells where it stands."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from rendered_scene import render_boxes

from hexdrake.mapping import CellClass, MapParams
from hexdrake.systems.elevation_mapper_system import ElevationMapperSystem

BOX_CENTER = np.array([1.5, 0.2])  # m, world (x, y) of the box
BOX_SIZE = (0.3, 0.3, 0.2)  # m


@pytest.fixture(scope="module")
def rendered():
    """Depth image of a 20 cm box on the ground seen from a camera 0.35 m up, pitched down."""
    return render_boxes([(*BOX_CENTER, 0.0, *BOX_SIZE)], pitch_deg=30.0)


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
