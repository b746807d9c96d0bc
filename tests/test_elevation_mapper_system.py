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
    for i in range(ctx.num_abstract_states()):
        ctx.SetAbstractState(i, state.get_abstract_state(i).get_value())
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
    """Thesis 4.3.6: the explorer's request clears the untraversable cells around the robot in
    the snapshot it gets back (so a path out can be planned); the next update without a request
    classifies them again from their heights."""
    mapper, ctx = _mapper(rendered)
    snap = _update(mapper, ctx)
    n_before = (snap.layers.cell_class == CellClass.UNTRAVERSABLE).sum()
    assert n_before > 0
    mapper.GetInputPort("clear_request").FixValue(ctx, np.array([*BOX_CENTER, 0.3]))
    mapper.GetInputPort("depth_image").FixValue(ctx, type(rendered[0])())  # no new image
    after = _update(mapper, ctx).layers
    assert after.cell_class[tuple(after.world_to_index(BOX_CENTER))] == CellClass.TRAVERSABLE
    assert (after.cell_class == CellClass.UNTRAVERSABLE).sum() < n_before
    mapper.GetInputPort("clear_request").FixValue(ctx, np.zeros(0))
    L = _update(mapper, ctx).layers  # process() classifies the cells again from their heights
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


def test_loop_closure_pulls_a_drifted_revisit_back_and_refuses_the_map():
    """The same view seen at the start (odometry = truth) and after a 1.2 m walk out and back
    whose odometry drifted by 8 cm / -5 cm: the mapper's SLAM back end must return the
    correction that undoes the drift and re-fuse the map, so the box stays where it stands
    (without loop closure the drifted view adds a ghost edge beside it)."""
    from pydrake.systems.sensors import ImageDepth32F

    from hexdrake.localization.params import LoopClosureParams

    boxes = [(1.5, 0.2, 0.0, 0.3, 0.3, 0.2), (1.2, -0.45, 0.5, 0.3, 0.2, 0.25),
             (2.0, 0.6, 0.0, 0.2, 0.4, 0.3)]  # fmt: skip
    depth, info, X_WB, X_BC = render_boxes(boxes, pitch_deg=25.0)
    blind = ImageDepth32F(1, 1)
    blind.mutable_data[:] = np.inf
    drift = np.array([0.08, -0.05])

    def run(lc):
        mapper = ElevationMapperSystem(MapParams(resolution=0.05), info, X_BC, loop_closure=lc)
        ctx = mapper.CreateDefaultContext()
        mapper.GetInputPort("clear_request").FixValue(ctx, np.zeros(0))

        def step(t, image, xy):
            ctx.SetTime(t)
            mapper.GetInputPort("depth_image").FixValue(ctx, image)
            mapper.GetInputPort("pose_estimate").FixValue(ctx, RigidTransform([*xy, 0.25]))
            _update(mapper, ctx)

        step(0.0, depth, [0.0, 0.0])
        out = np.linspace(0, -0.6, 7)[1:]
        for k, y in enumerate(np.r_[out, out[::-1][1:]]):  # a walk out of view and back
            step(0.2 * (k + 1), blind, [0.1 * (k / 11), y])
        # the start again, seen with the drifted odometry, for the few updates a registration
        # and the re-fusion after it are spread over (closure_steps_per_update)
        for k in range(6):
            step(3.0 + 0.2 * k, depth, drift)
        return mapper, ctx

    # a drift this large over 1.2 m is beyond the default gate (2 cm per sqrt(m)): widen it;
    # submaps every 0.5 m so the start's is closed (an earlier submap) when the view returns
    lc = LoopClosureParams(min_age=0.5, attempt_period_s=0.0, drift_xy=0.1, submap_distance=0.5)
    mapper, ctx = run(lc)
    stats = mapper.GetOutputPort("slam_stats").Eval(ctx)
    assert stats["closures_accepted"] >= 1 and stats["refusions"] >= 1, stats
    C = mapper.GetOutputPort("pose_correction").Eval(ctx)
    corrected = C @ RigidTransform([*drift, 0.25])
    assert np.linalg.norm(corrected.translation()[:2]) < 0.015  # back on the truth
    L = mapper.GetOutputPort("map").Eval(ctx).layers
    assert L.elevation[tuple(L.world_to_index(boxes[0][:2]))] == pytest.approx(0.2, abs=0.01)
    # the ground beside the box's -y face, where the drifted view puts that face
    beside = tuple(L.world_to_index([1.5, 0.2 - 0.15 - 0.03]))
    assert abs(L.elevation[beside]) < 0.02
    plain, ctx0 = run(None)
    L0 = plain.GetOutputPort("map").Eval(ctx0).layers
    assert L0.elevation[tuple(L0.world_to_index([1.5, 0.2 - 0.15 - 0.03]))] > 0.1  # the ghost


def test_without_loop_closure_the_correction_is_identity(rendered):
    mapper, ctx = _mapper(rendered)
    _update(mapper, ctx)
    assert mapper.slam_state(ctx).graph is None
    assert mapper.GetOutputPort("slam_stats").Eval(ctx)["enabled"] is False
    C = mapper.GetOutputPort("pose_correction").Eval(ctx)
    assert np.allclose(C.GetAsMatrix4(), np.eye(4))


def test_clearing_the_map_keeps_the_pose_correction():
    """Meshcat's Clear map drops the map and the back end, not the correction reached: the
    corrected pose must not jump back to the raw odometry."""
    from hexdrake.localization.params import LoopClosureParams

    depth, info, X_WB, X_BC = render_boxes([(1.5, 0.2, 0.0, 0.3, 0.3, 0.2)])
    mapper = ElevationMapperSystem(MapParams(), info, X_BC, loop_closure=LoopClosureParams())
    ctx = mapper.CreateDefaultContext()
    mapper.GetInputPort("depth_image").FixValue(ctx, depth)
    mapper.GetInputPort("pose_estimate").FixValue(ctx, X_WB)
    mapper.GetInputPort("clear_request").FixValue(ctx, np.zeros(0))
    _update(mapper, ctx)
    st = mapper.slam_state(ctx)
    base = np.eye(4)
    base[:3, 3] = [0.05, -0.02, 0.0]
    st.base = base  # an earlier clear's correction ...
    st.graph.X[-1][:3, 3] += [0.03, 0.01, 0.0]  # ... and this graph's own (as closures make)
    C = st.correction()
    assert not np.allclose(C, base) and not np.allclose(C, np.eye(4))
    mapper.clear_map(ctx)
    st2 = mapper.slam_state(ctx)
    assert st2.map.known_bounds() is None and not st2.submaps and st2.open is None
    assert np.allclose(st2.correction(), C)
    L = _update(mapper, ctx).layers
    assert np.allclose(mapper.GetOutputPort("pose_correction").Eval(ctx).GetAsMatrix4(), C)
    # the map is rebuilt at the corrected pose: the box moves with the correction
    assert L.elevation[tuple(L.world_to_index(np.array([1.5, 0.2]) + C[:2, 3]))] == (
        pytest.approx(0.2, abs=0.01)
    )


def test_two_contexts_of_one_mapper_are_independent(rendered):
    """State in the Context: an update in one context leaves another (and the default) empty;
    an update computed into a scratch state does not change the context it read."""
    depth, info, X_WB, X_BC = rendered
    mapper = ElevationMapperSystem(MapParams(resolution=0.05), info, X_BC)
    a, b = mapper.CreateDefaultContext(), mapper.CreateDefaultContext()
    for ctx in (a, b):
        mapper.GetInputPort("depth_image").FixValue(ctx, depth)
        mapper.GetInputPort("pose_estimate").FixValue(ctx, X_WB)
        mapper.GetInputPort("clear_request").FixValue(ctx, np.zeros(0))
    _update(mapper, a)
    assert mapper.slam_state(a).map.known_bounds() is not None
    assert mapper.slam_state(b).map.known_bounds() is None
    scratch = mapper.AllocateContext().get_mutable_state()
    mapper.CalcForcedUnrestrictedUpdate(b, scratch)
    assert mapper.slam_state(b).map.known_bounds() is None  # b itself untouched
    n_a = mapper.slam_state(a).map.tile_count
    mapper.GetInputPort("pose_estimate").FixValue(a, RigidTransform([3.0, 0.0, 0.25]))
    _update(mapper, a)  # a grows ...
    assert mapper.slam_state(a).map.tile_count > n_a
    assert mapper.CreateDefaultContext() is not None
    assert mapper.slam_state(mapper.CreateDefaultContext()).map.known_bounds() is None
