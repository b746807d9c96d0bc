"""MapRegistrationSystem through its ports, on a depth image rendered by Drake's VTK renderer: with
a map built at the true pose and an input pose that is off by a few centimetres, its updates must
bring the output pose back toward the truth; disabled, it passes the pose through."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from rendered_scene import render_boxes

from hexdrake.localization.map_registration import DriftCorrection
from hexdrake.localization.params import MapRegistrationParams
from hexdrake.mapping import ElevationMap, MapParams
from hexdrake.mapping.depth import depth_to_points_C, transform_points
from hexdrake.systems.map_registration_system import STATE_SIZE, MapRegistrationSystem

# boxes (x, y, yaw, height) at angles to the map lattice: edges in several directions
BOXES = [(1.2, 0.35, 0.4, 0.12), (1.6, -0.4, -0.3, 0.1), (2.1, 0.1, 0.9, 0.15),
         (1.0, -0.2, 0.2, 0.08), (2.4, -0.6, 0.1, 0.12)]  # fmt: skip


@pytest.fixture(scope="module")
def rendered():
    depth, info, X_WB, X_BC = render_boxes(
        [(x, y, yaw, 0.3, 0.25, h) for x, y, yaw, h in BOXES], pitch_deg=25.0
    )
    # the map, built at the true pose
    mp = MapParams()
    m = ElevationMap(mp)
    p_C = depth_to_points_C(
        depth.data, info.focal_x(), info.focal_y(), info.center_x(), info.center_y(),
        min_depth=0.2, max_depth=mp.sensor_range,
    )  # fmt: skip
    X_WC = X_WB @ X_BC
    R = X_WC.rotation().matrix()
    m.insert(transform_points(R, X_WC.translation(), p_C), X_WC.translation(), R_WC=R,
             robot_position_W=X_WB.translation())  # fmt: skip
    m.process(X_WB.translation())
    return depth, info, X_WB, X_BC, m.snapshot()


def _system(rendered, sigma_xy=0.1, **kw):
    depth, info, X_WB, X_BC, snapshot = rendered
    sys = MapRegistrationSystem(MapRegistrationParams(**kw), MapParams(), info, X_BC)
    ctx = sys.CreateDefaultContext()
    sys.GetInputPort("depth_image").FixValue(ctx, depth)
    sys.GetInputPort("map").FixValue(ctx, snapshot)
    # a correction that is already uncertain (as after metres of walking)
    c = DriftCorrection(sys.params)
    c.P = np.diag([0.02**2, sigma_xy**2, sigma_xy**2])
    c.var_z = 0.03**2
    ctx.SetDiscreteState(c.state())
    return sys, ctx


def _step(sys, ctx):
    state = ctx.get_discrete_state().Clone()
    sys.CalcForcedDiscreteVariableUpdate(ctx, state)
    ctx.SetDiscreteState(state.get_vector().value())


def test_updates_pull_a_wrong_pose_back(rendered):
    _, _, X_WB, _, _ = rendered
    error = np.array([0.06, -0.05, 0.02])
    X_in = RigidTransform(X_WB.rotation(), X_WB.translation() + error)
    sys, ctx = _system(rendered)
    sys.GetInputPort("pose_estimate").FixValue(ctx, X_in)
    before = np.linalg.norm(error[:2])
    for _ in range(8):
        _step(sys, ctx)
    X_out = sys.GetOutputPort("pose_estimate").Eval(ctx)
    after = np.linalg.norm(X_out.translation()[:2] - X_WB.translation()[:2])
    assert sys.last_result is not None and sys.last_result.ok
    assert after < 0.4 * before
    assert abs(X_out.translation()[2] - X_WB.translation()[2]) < 0.01  # height too
    corr = sys.GetOutputPort("correction").Eval(ctx)
    assert np.linalg.norm(corr[1:3]) > 0.5 * before  # the correction it publishes


def test_true_pose_stays(rendered):
    _, _, X_WB, _, _ = rendered
    sys, ctx = _system(rendered)
    sys.GetInputPort("pose_estimate").FixValue(ctx, X_WB)
    for _ in range(4):
        _step(sys, ctx)
    X_out = sys.GetOutputPort("pose_estimate").Eval(ctx)
    # the method's floor on 7.5 cm cells is a couple of centimetres (test_map_registration.py)
    assert np.linalg.norm(X_out.translation() - X_WB.translation()) < 0.025


def test_disabled_passes_the_pose_through(rendered):
    _, _, X_WB, _, _ = rendered
    X_in = RigidTransform(RollPitchYaw(0.01, 0.02, 0.3), X_WB.translation() + [0.1, 0, 0])
    sys, ctx = _system(rendered, enabled=False)
    sys.GetInputPort("pose_estimate").FixValue(ctx, X_in)
    ctx.SetDiscreteState(np.zeros(STATE_SIZE))
    # no periodic event is declared, so a simulation never changes the correction
    sim = Simulator(sys, ctx)
    sim.AdvanceTo(1.0)
    assert np.all(ctx.get_discrete_state_vector().value() == 0.0)
    X_out = sys.GetOutputPort("pose_estimate").Eval(ctx)
    assert X_out.GetAsMatrix4() == pytest.approx(X_in.GetAsMatrix4(), abs=1e-12)
