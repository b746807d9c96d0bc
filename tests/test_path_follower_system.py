"""PathFollowerSystem through its ports: FixValue + CalcOutput, and a closed loop with a
unicycle LeafSystem (no plant)."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from unicycle import Unicycle

from hexdrake.mapping.layers import CellClass, DenseLayers
from hexdrake.planning import FollowerParams
from hexdrake.systems.path_follower_system import PathFollowerSystem


def pose(x, y, yaw=0.0):
    return RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, 0.2])


def test_ports_and_first_command_is_acceleration_limited():
    prm = FollowerParams()
    sys = PathFollowerSystem(prm)
    assert {sys.get_input_port(i).get_name() for i in range(sys.num_input_ports())} == {
        "path",
        "pose_estimate",
        "map",
        "localization_lost",
    }
    ctx = sys.CreateDefaultContext()
    sys.GetInputPort("path").FixValue(ctx, np.array([[1.0, 0.0], [2.0, 0.0]]))
    sys.GetInputPort("pose_estimate").FixValue(ctx, pose(0.0, 0.0))
    out = sys.GetOutputPort("velocity_command")
    np.testing.assert_allclose(out.Eval(ctx), [0.0, 0.0])  # nothing before the first update
    sim = Simulator(sys, ctx)
    sim.AdvanceTo(0.0)  # the update at t = 0
    np.testing.assert_allclose(out.Eval(ctx), [prm.a_max * prm.period_s, 0.0])
    sim.AdvanceTo(2.0)
    v, w = out.Eval(ctx)
    assert v == pytest.approx(prm.v_max) and w == pytest.approx(0.0)


def test_no_path_means_stop():
    sys = PathFollowerSystem(FollowerParams())
    ctx = sys.CreateDefaultContext()
    sys.GetInputPort("path").FixValue(ctx, np.zeros((0, 2)))
    sys.GetInputPort("pose_estimate").FixValue(ctx, pose(0.0, 0.0))
    Simulator(sys, ctx).AdvanceTo(1.0)
    np.testing.assert_allclose(sys.GetOutputPort("velocity_command").Eval(ctx), [0.0, 0.0])


def test_new_path_restarts_waypoint_popping():
    sys = PathFollowerSystem(FollowerParams())
    ctx = sys.CreateDefaultContext()
    path = np.c_[np.linspace(0.0, 1.0, 11), np.zeros(11)]
    sys.GetInputPort("path").FixValue(ctx, path)
    sys.GetInputPort("pose_estimate").FixValue(ctx, pose(0.53, 0.0))
    sim = Simulator(sys, ctx)
    sim.AdvanceTo(0.1)
    assert sys.follower(ctx).index == 6  # 0..5 are behind the robot
    sys.GetInputPort("path").FixValue(ctx, path.copy())  # same content: no restart
    sim.AdvanceTo(0.2)
    assert sys.follower(ctx).index == 6
    sys.GetInputPort("path").FixValue(ctx, path[::-1].copy())  # a different path: restart,
    sim.AdvanceTo(0.3)  # then x = 1.0 ... 0.6 of the reversed path are behind the robot
    assert sys.follower(ctx).index == 5


def test_slows_down_near_obstacles_from_the_cost_layer():
    prm = FollowerParams(a_max=10.0)
    n = 40
    cost = np.full((n, n), prm.slow_cost_ref)
    z = np.zeros((n, n))
    layers = DenseLayers(
        z, z, np.full((n, n), CellClass.TRAVERSABLE, np.uint8), cost, [-2, -2], 0.1
    )
    sys = PathFollowerSystem(prm, layers_cost=layers)
    ctx = sys.CreateDefaultContext()
    sys.GetInputPort("path").FixValue(ctx, np.array([[1.5, 0.0]]))
    sys.GetInputPort("pose_estimate").FixValue(ctx, pose(0.0, 0.0))
    Simulator(sys, ctx).AdvanceTo(0.5)
    v, _ = sys.GetOutputPort("velocity_command").Eval(ctx)
    assert v == pytest.approx(prm.v_max * (1.0 - prm.slow_gain))
    with pytest.raises(ValueError, match="layers_cost"):
        PathFollowerSystem(prm, layers_cost=np.zeros((3, 3)))


def test_closed_loop_unicycle_follows_l_path_to_within_beta_reach():
    prm = FollowerParams()
    leg1 = np.c_[np.arange(0.0, 0.8, 0.075), np.zeros(11)]
    leg2 = np.c_[np.full(11, 0.8), np.arange(0.0, 0.8, 0.075)]
    path = np.vstack([leg1, leg2, [[0.8, 0.8]]])
    builder = DiagramBuilder()
    follower = builder.AddSystem(PathFollowerSystem(prm))
    robot = builder.AddSystem(Unicycle([-0.05, 0.02, 0.3]))
    builder.Connect(follower.GetOutputPort("velocity_command"), robot.get_input_port(0))
    builder.Connect(robot.GetOutputPort("X_WB"), follower.GetInputPort("pose_estimate"))
    builder.ExportInput(follower.GetInputPort("path"), "path")
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    diagram.GetInputPort("path").FixValue(ctx, path)
    sim = Simulator(diagram, ctx)
    sim.AdvanceTo(40.0)
    fctx = follower.GetMyContextFromRoot(ctx)
    X_WB = robot.GetOutputPort("X_WB").Eval(robot.GetMyContextFromRoot(ctx))
    assert follower.follower(fctx).index == len(path)
    assert np.linalg.norm(X_WB.translation()[:2] - path[-1]) < prm.beta_reach
    np.testing.assert_allclose(
        follower.GetOutputPort("velocity_command").Eval(fctx), [0, 0], atol=1e-9
    )


@pytest.mark.timeout(30)
def test_a_lost_localization_brakes_to_a_stop_and_resumes():
    """Full speed along a straight path, then localization_lost 1: the speed drops by a_max per
    period to 0 (a v_max / (a_max period) update stop) and stays there with the path kept;
    found again: it accelerates along the same path."""
    prm = FollowerParams()
    sys = PathFollowerSystem(prm)
    ctx = sys.CreateDefaultContext()
    sys.GetInputPort("path").FixValue(ctx, np.array([[5.0, 0.0], [10.0, 0.0]]))
    sys.GetInputPort("pose_estimate").FixValue(ctx, pose(0.0, 0.0))
    lost = sys.GetInputPort("localization_lost")
    lost.FixValue(ctx, [0.0])
    out = sys.GetOutputPort("velocity_command")
    sim = Simulator(sys, ctx)
    t = 2.0 + prm.period_s / 2  # between two updates
    sim.AdvanceTo(t)
    assert out.Eval(ctx)[0] == pytest.approx(prm.v_max)
    lost.FixValue(ctx, [1.0])
    sim.AdvanceTo(t + prm.period_s)  # one update
    assert out.Eval(ctx)[0] == pytest.approx(prm.v_max - prm.a_max * prm.period_s)
    sim.AdvanceTo(4.0 - prm.period_s / 2)
    np.testing.assert_allclose(out.Eval(ctx), [0.0, 0.0])
    assert len(sys.follower(ctx).path) == 2  # the path is kept
    lost.FixValue(ctx, [0.0])
    sim.AdvanceTo(4.0 + prm.period_s)
    assert out.Eval(ctx)[0] == pytest.approx(prm.a_max * prm.period_s)
