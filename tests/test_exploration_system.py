"""ExplorationSystem through its ports (FixValue, Simulator, CalcOutput), without a plant."""

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from unicycle import Unicycle

from hexdrake.mapping.layers import CellClass, DenseLayers, MapSnapshot
from hexdrake.planning import ExplorationMode, FollowerParams, PlannerParams
from hexdrake.systems.exploration_system import ExplorationSystem
from hexdrake.systems.path_follower_system import PathFollowerSystem

RES = 0.1
T, U, G = CellClass.TRAVERSABLE, CellClass.UNTRAVERSABLE, CellClass.GROWN


def snap(cls, wps, t=0.0):
    cls = np.asarray(cls, dtype=np.uint8)
    z = np.zeros(cls.shape)
    layers = DenseLayers(z, z, cls, z.copy(), np.zeros(2), RES)
    return MapSnapshot(layers, np.asarray(wps, dtype=float).reshape(-1, 2), t)


def centre(i, j):
    return np.array([(i + 0.5) * RES, (j + 0.5) * RES])


def make(params=None):
    sys = ExplorationSystem(params or PlannerParams())
    ctx = sys.CreateDefaultContext()
    return sys, ctx, Simulator(sys, ctx)


def outputs(sys, ctx):
    return (
        sys.GetOutputPort("path").Eval(ctx),
        sys.GetOutputPort("goal").Eval(ctx),
        sys.GetOutputPort("done").Eval(ctx)[0],
        sys.GetOutputPort("clear_request").Eval(ctx),
    )


def test_port_names_and_map_not_arrived():
    sys, ctx, sim = make()
    names_in = {sys.get_input_port(i).get_name() for i in range(sys.num_input_ports())}
    names_out = {sys.get_output_port(i).get_name() for i in range(sys.num_output_ports())}
    assert names_in == {
        "map",
        "pose_estimate",
        "tilt_alarm",
        "operator_command",
        "localization_lost",
    }
    assert names_out == {"path", "goal", "done", "clear_request", "status"}
    sim.AdvanceTo(1.0)  # nothing connected: waits
    path, goal, done, clear = outputs(sys, ctx)
    assert path.shape == (0, 2) and np.all(np.isnan(goal)) and done == 0.0 and clear.size == 0
    assert sys.exploration_state(ctx).mode == ExplorationMode.WAITING_FOR_MAP


def test_plans_to_waypoint_and_replans_on_infeasible_path_and_every_period():
    prm = PlannerParams()
    sys, ctx, sim = make(prm)
    cls = np.full((20, 20), T)
    goal = centre(2, 17)
    sys.GetInputPort("map").FixValue(ctx, snap(cls, [goal]))
    sys.GetInputPort("pose_estimate").FixValue(ctx, RigidTransform([*centre(2, 2), 0.15]))
    sim.AdvanceTo(0.1)
    path, g, done, _ = outputs(sys, ctx)
    np.testing.assert_allclose(g, goal)
    np.testing.assert_allclose(path[[0, -1]], [centre(2, 2), goal])
    assert done == 0.0 and sys.exploration_state(ctx).n_plans == 1
    sim.AdvanceTo(1.0)
    assert sys.exploration_state(ctx).n_plans == 1  # feasible: no replanning before 8 s
    blocked = cls.copy()
    blocked[0:6, 9] = U  # a wall appears across the planned path
    sys.GetInputPort("map").FixValue(ctx, snap(blocked, [goal]))
    # AdvanceTo(1.0) left the update due at t = 1.0 pending: it runs now, on the new map
    sim.AdvanceTo(1.1)
    st = sys.exploration_state(ctx)
    assert st.n_plans == 2 and st.event.startswith("path infeasible")
    path = sys.GetOutputPort("path").Eval(ctx)
    ij = np.floor(path / RES).astype(int)
    assert np.all(blocked[ij[:, 0], ij[:, 1]] == T)
    sim.AdvanceTo(1.0 + prm.replan_period_s - 0.1)
    assert sys.exploration_state(ctx).n_plans == 2
    sim.AdvanceTo(1.0 + prm.replan_period_s + 0.1)
    st = sys.exploration_state(ctx)
    assert st.n_plans == 3 and st.event.startswith("periodic replan")


def test_done_on_map_without_waypoints():
    prm = PlannerParams()
    sys, ctx, sim = make(prm)
    sys.GetInputPort("map").FixValue(ctx, snap(np.full((10, 10), T), []))
    sys.GetInputPort("pose_estimate").FixValue(ctx, RigidTransform([0.5, 0.5, 0.15]))
    sim.AdvanceTo(prm.done_confirm_s - 0.1)
    assert outputs(sys, ctx)[2] == 0.0
    sim.AdvanceTo(prm.done_confirm_s + 0.1)
    path, goal, done, _ = outputs(sys, ctx)
    assert done == 1.0 and path.shape == (0, 2) and np.all(np.isnan(goal))


def test_a_lost_localization_holds_the_goal_past_the_no_progress_timeout():
    """localization_lost 1 on the port: the explorer holds (status event says so), its goal and
    path kept and its no-progress clock stopped: 5 s lost with a 2 s timeout blacklist nothing;
    found again and still not moving, the goal goes 2 s later for no progress."""
    prm = PlannerParams(progress_timeout_s=2.0)
    sys, ctx, sim = make(prm)
    a, b = centre(2, 17), centre(17, 2)
    sys.GetInputPort("map").FixValue(ctx, snap(np.full((20, 20), T), [a, b]))
    sys.GetInputPort("pose_estimate").FixValue(ctx, RigidTransform([*centre(2, 2), 0.15]))
    lost = sys.GetInputPort("localization_lost")
    lost.FixValue(ctx, [0.0])
    sim.AdvanceTo(1.05)
    np.testing.assert_allclose(outputs(sys, ctx)[1], a)
    lost.FixValue(ctx, [1.0])
    sim.AdvanceTo(6.05)
    st = sys.exploration_state(ctx)
    assert st.event == "held: localization lost" and st.mode == ExplorationMode.FOLLOWING
    np.testing.assert_allclose(outputs(sys, ctx)[1], a)
    assert sys.GetOutputPort("status").Eval(ctx)["event"] == "held: localization lost"
    lost.FixValue(ctx, [0.0])
    sim.AdvanceTo(6.85)  # 1 s of the clock before the loss + 0.8 s after: not yet
    np.testing.assert_allclose(outputs(sys, ctx)[1], a)
    sim.AdvanceTo(7.45)
    st = sys.exploration_state(ctx)
    np.testing.assert_allclose(outputs(sys, ctx)[1], b)
    assert st.blacklist.entries[0].reason == "no progress"


def test_clear_request_when_robot_centre_is_on_untraversable_cell():
    sys, ctx, sim = make()
    cls = np.full((10, 10), T)
    cls[3:8, 3:8] = U  # it starts there: no safe ground to walk back to, so clearing (4.3.6)
    sys.GetInputPort("map").FixValue(ctx, snap(cls, [centre(0, 9)]))
    sys.GetInputPort("pose_estimate").FixValue(ctx, RigidTransform([0.52, 0.48, 0.15]))
    sim.AdvanceTo(0.1)
    np.testing.assert_allclose(outputs(sys, ctx)[3], [0.52, 0.48, PlannerParams().clear_radius])
    assert sys.exploration_state(ctx).mode == ExplorationMode.CLEARING
    sys.GetInputPort("map").FixValue(ctx, snap(np.full((10, 10), T), [centre(0, 9)]))
    sim.AdvanceTo(0.3)
    path, goal, done, clear = outputs(sys, ctx)
    assert clear.size == 0 and len(path) > 0 and done == 0.0


def test_closed_loop_visits_waypoints_around_a_wall_then_done():
    """Explorer + follower + unicycle on a fixed map: the robot goes to the waypoint cheaper by
    path, then round a wall to the other one, and exploration ends (the map never changes, so a
    reached waypoint stays listed; it is blacklisted as 'reached' until out for good)."""
    cls = np.full((24, 24), T)
    cls[6:18, 12] = U  # a wall between the robot and the far waypoint
    wps = [centre(12, 14), centre(3, 3)]  # 0.8 m behind the wall, 0.95 m in the open
    builder = DiagramBuilder()
    explorer = builder.AddSystem(ExplorationSystem(PlannerParams()))
    follower = builder.AddSystem(PathFollowerSystem(FollowerParams(v_max=0.2)))
    robot = builder.AddSystem(Unicycle([*centre(12, 6), 0.0], z=0.15))
    builder.Connect(explorer.GetOutputPort("path"), follower.GetInputPort("path"))
    builder.Connect(follower.GetOutputPort("velocity_command"), robot.get_input_port(0))
    builder.Connect(robot.GetOutputPort("X_WB"), follower.GetInputPort("pose_estimate"))
    builder.Connect(robot.GetOutputPort("X_WB"), explorer.GetInputPort("pose_estimate"))
    builder.ExportInput(explorer.GetInputPort("map"), "map")
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    diagram.GetInputPort("map").FixValue(ctx, snap(cls, wps))
    ectx = explorer.GetMyContextFromRoot(ctx)
    sim = Simulator(diagram, ctx)
    visited, trace = [], []
    t = 0.0
    while t < 120.0 and explorer.GetOutputPort("done").Eval(ectx)[0] == 0.0:
        t += 1.0
        sim.AdvanceTo(t)
        p = robot.GetOutputPort("X_WB").Eval(robot.GetMyContextFromRoot(ctx)).translation()[:2]
        trace.append(p)
        for k, w in enumerate(wps):
            if np.linalg.norm(p - w) < 0.1 and k not in visited:
                visited.append(k)
    assert explorer.GetOutputPort("done").Eval(ectx)[0] == 1.0
    assert visited == [1, 0]  # the cheaper by path first, not the nearer in a straight line
    trace = np.array(trace)
    ij = np.floor(trace / RES).astype(int)
    assert np.all(cls[ij[:, 0], ij[:, 1]] == T)  # never through the wall


def test_tilt_alarm_through_the_port_blacklists_the_refused_goal():
    """The follower's tilt_alarm [x, y, goal x, goal y] on the port: the explorer drops that
    goal for the other waypoint (planning.Explorer.step's tilt rule, through the system)."""
    cls = np.full((30, 30), CellClass.TRAVERSABLE)
    a, b = centre(2, 20), centre(25, 2)
    robot = centre(2, 2)
    sys, ctx, sim = make()
    sys.GetInputPort("map").FixValue(ctx, snap(cls, [a, b]))
    sys.GetInputPort("pose_estimate").FixValue(ctx, RigidTransform([*robot, 0.0]))
    sim.AdvanceTo(0.1)
    assert np.allclose(outputs(sys, ctx)[1], a)
    sys.GetInputPort("tilt_alarm").FixValue(ctx, np.array([*robot, *a]))
    sim.AdvanceTo(0.3)
    assert np.allclose(outputs(sys, ctx)[1], b)
    assert sys.exploration_state(ctx).blacklist.entries[0].reason == "tilt"
