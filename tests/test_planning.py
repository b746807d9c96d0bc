"""Smoothing, goal selection, blacklist, the follower law and the exploration policy."""

import numpy as np
import pytest

from hexdrake.mapping.layers import CellClass, DenseLayers, MapSnapshot
from hexdrake.planning import (
    Blacklist,
    ExplorationMode,
    Explorer,
    FollowerParams,
    PathFollower,
    PlannerParams,
    path_is_valid,
    plan_path,
    select_goal,
    smooth_path,
    wrap_angle,
)
from hexdrake.planning.enterable import enterable_codes
from hexdrake.planning.exploration import ExplorationState, OperatorRequest
from hexdrake.planning.follower import advance_index, follow_step, p_law, speed_factor
from hexdrake.planning.smoothing import polyline_cells, sliding_average

RES = 0.1
T, U, G, N = CellClass.TRAVERSABLE, CellClass.UNTRAVERSABLE, CellClass.GROWN, CellClass.UNKNOWN


def make_layers(cls, cost=None):
    cls = np.asarray(cls, dtype=np.uint8)
    cost = np.zeros(cls.shape) if cost is None else cost
    z = np.zeros(cls.shape)
    return DenseLayers(z, z, cls, cost, np.zeros(2), RES)


def c(layers, i, j):
    return layers.index_to_world(np.array([i, j]))


# --- smoothing -------------------------------------------------------------------------------


def test_sliding_average_keeps_ends_and_straight_lines():
    line = np.c_[np.arange(10.0), 2.0 * np.arange(10.0)]
    np.testing.assert_allclose(sliding_average(line, 5), line)  # a line is a fixed point
    zig = np.array([[0, 0], [1, 1], [2, 0], [3, 1], [4, 0]], dtype=float)
    out = sliding_average(zig, 3)
    np.testing.assert_allclose(out[[0, -1]], zig[[0, -1]])
    np.testing.assert_allclose(out[2], [2.0, 2.0 / 3.0])


def test_smoothing_stays_on_passable_cells():
    # An L-shaped corridor one cell wider than the path: a wide window would cut the corner.
    cls = np.full((20, 20), U)
    cls[1:4, 1:19] = T  # along j
    cls[1:19, 16:19] = T  # then along i
    layers = make_layers(cls)
    r = plan_path(layers, c(layers, 2, 2), c(layers, 17, 17), PlannerParams(smoothing_window=19))
    assert r.ok and 1 <= r.window < 19
    codes = enterable_codes(cls, (2, 2))
    ij = polyline_cells(layers, r.smoothed)
    assert np.all(codes[ij[:, 0], ij[:, 1]] != 0)
    np.testing.assert_allclose(r.smoothed[[0, -1]], r.path[[0, -1]])
    # In open space the full window is kept.
    open_layers = make_layers(np.full((30, 30), T))
    r = plan_path(open_layers, c(open_layers, 0, 0), c(open_layers, 29, 10))
    assert r.window == PlannerParams().smoothing_window


def test_smooth_path_window_one_is_identity_and_bad_window_raises():
    layers = make_layers(np.full((5, 5), T))
    path = layers.index_to_world(np.array([[0, 0], [1, 1], [2, 1]]))
    out, w = smooth_path(layers, path, 1)
    assert w == 1 and np.array_equal(out, path)
    with pytest.raises(ValueError, match="window"):
        smooth_path(layers, path, 0)


# --- goal selection and blacklist ------------------------------------------------------------


def u_wall_layers():
    """A U-shaped wall opening away from the robot: the waypoint inside the U is nearer in
    Euclidean distance but far by path."""
    cls = np.full((30, 30), T)
    cls[10:20, 12] = U  # bottom of the U, facing the robot at j < 12
    cls[10, 12:20] = U
    cls[19, 12:20] = U
    return make_layers(cls)


def test_select_goal_prefers_lower_path_cost_over_nearer_point():
    layers = u_wall_layers()
    robot = c(layers, 15, 5)
    inside = c(layers, 15, 14)  # 0.9 m away, behind the wall
    outside = c(layers, 15, 2) + np.array([0.0, -0.1])  # 0.4 m away on the robot's side
    far_open = c(layers, 2, 5)  # 1.3 m away, in the open
    wps = np.array([inside, far_open])
    choice = select_goal(layers, robot, wps, PlannerParams())
    assert choice.index == 1 and np.allclose(choice.goal, far_open)
    assert choice.path is choice.result.smoothed and choice.result.window >= 1
    np.testing.assert_allclose(choice.path[[0, -1]], choice.result.path[[0, -1]])
    r_inside = plan_path(layers, robot, inside)
    assert r_inside.cost > choice.cost
    # With a nearer open waypoint, the nearest wins.
    choice = select_goal(layers, robot, np.array([inside, outside]), PlannerParams())
    assert np.allclose(choice.goal, outside)


def test_select_goal_skips_unreachable_and_respects_limits():
    cls = np.full((20, 20), T)
    cls[10, :] = U  # a wall: everything at i > 10 is unreachable
    layers = make_layers(cls)
    robot = c(layers, 2, 2)
    blocked = c(layers, 12, 2)
    ok = c(layers, 2, 15)
    failures = []
    choice = select_goal(layers, robot, np.array([blocked, ok]), failures=failures)
    assert np.allclose(choice.goal, ok)
    assert len(failures) == 1 and failures[0][1] == "unreachable"
    assert choice.failures[0][1] == "unreachable"
    assert select_goal(layers, robot, np.array([blocked])) is None
    assert select_goal(layers, robot, np.zeros((0, 2))) is None
    # only the n_candidates closest reachable are costed: the cheaper 6th is never seen
    wps = np.array([c(layers, 2, 4 + k) for k in range(5)] + [c(layers, 2, 3)])
    wps = wps[[0, 1, 2, 3, 4, 5]]
    choice = select_goal(layers, robot, wps, PlannerParams(n_candidates=1))
    assert np.allclose(choice.goal, c(layers, 2, 3))  # the nearest by Euclidean distance
    excl = np.array([False] * 5 + [True])
    choice = select_goal(layers, robot, wps, PlannerParams(n_candidates=1), exclude=excl)
    assert np.allclose(choice.goal, c(layers, 2, 4))


@pytest.mark.timeout(60)
def test_select_goal_costs_the_five_closest_reachable_not_the_five_closest():
    """4.1: 'the cost of a possible path is computed for the five closest reachable waypoints'.
    Here the two nearest waypoints are walled in, the next three sit inside a U whose opening
    faces away (about 4 m of path), and the sixth is 1.1 m away in the open. The five closest
    reachable are the three in the U and the open one, which wins; counting the walled-in two
    among the five would cost only the U's three."""
    cls = np.full((40, 50), T)
    for i, j in ((20, 18), (17, 15)):  # one free cell inside a ring of walls, 0.3 m away
        cls[i - 1 : i + 2, j - 1 : j + 2] = U
        cls[i, j] = T
    cls[10:31, 22] = U  # the U: bottom facing the robot, arms to j = 35, open at j > 35
    cls[10, 22:36] = U
    cls[30, 22:36] = U
    layers = make_layers(cls)
    robot = c(layers, 20, 15)
    walled = [c(layers, 20, 18), c(layers, 17, 15)]
    in_u = [c(layers, 19, 24), c(layers, 20, 24), c(layers, 21, 24)]  # about 0.9 m away
    open_wp = c(layers, 20, 4)  # 1.1 m away, straight line
    wps = np.array(in_u + [open_wp] + walled)
    d = np.linalg.norm(wps - robot, axis=1)
    order = np.argsort(d, kind="stable")  # as the docstring says: walled, U, open
    assert set(order[:2]) == {4, 5} and set(order[2:5]) == {0, 1, 2} and order[5] == 3
    failures = []
    choice = select_goal(layers, robot, wps, PlannerParams(), failures=failures)
    assert choice is not None and choice.index == 3
    assert choice.cost == pytest.approx(1.1, abs=1e-9)  # 11 straight steps of 0.1 m, no cost
    assert sorted(tuple(np.round(f[0], 6)) for f in failures) == sorted(
        tuple(np.round(w, 6)) for w in walled
    )
    assert all(reason == "unreachable" for _, reason in failures)
    assert all(plan_path(layers, robot, w).cost > 3.0 for w in in_u)
    # with n_candidates = 3 only the U's three are costed: one of them wins
    choice = select_goal(layers, robot, wps, PlannerParams(n_candidates=3))
    assert choice.index in (0, 1, 2)


@pytest.mark.timeout(60)
def test_select_goal_attempt_limit_ties_and_input_forms():
    cls = np.full((20, 20), T)
    cls[10, :] = U  # everything at i > 10 is unreachable
    layers = make_layers(cls)
    robot = c(layers, 2, 2)
    blocked = [c(layers, 12, 2), c(layers, 13, 2), c(layers, 14, 2)]
    ok = c(layers, 2, 18)  # reachable, but the farthest
    wps = np.array(blocked + [ok])
    # max_goal_attempts A* runs at most, unreachable ones included
    failures = []
    assert select_goal(layers, robot, wps, PlannerParams(max_goal_attempts=3),
                       failures=failures) is None  # fmt: skip
    assert len(failures) == 3
    assert select_goal(layers, robot, wps, PlannerParams(max_goal_attempts=4)).index == 3
    # equal path costs: the first of the Euclidean presort wins
    a, b = c(layers, 2, 7), c(layers, 7, 2)  # 5 straight cells each way
    assert select_goal(layers, robot, np.array([a, b])).index == 0
    assert select_goal(layers, robot, np.array([b, a])).index == 0
    # waypoints and the robot may carry a height: only x and y count
    with_z = np.c_[wps, np.arange(4.0)]
    choice = select_goal(layers, np.r_[robot, 5.0], with_z)
    assert choice.index == 3 and choice.goal.shape == (2,)
    np.testing.assert_allclose(choice.goal, ok)
    with pytest.raises(ValueError, match="waypoints_W must be a \\(K, 2\\) array"):
        select_goal(layers, robot, np.zeros((3, 1)))
    with pytest.raises(ValueError, match="one flag per waypoint \\(4\\)"):
        select_goal(layers, robot, wps, exclude=np.zeros(3, dtype=bool))


def test_blacklist_expiry_doubles_and_becomes_permanent():
    bl = Blacklist(radius=0.3, expiry_s=10.0, max_failures=3)
    e = bl.add([1.0, 1.0], "unreachable", now=0.0)
    assert e.expires == 10.0
    pts = np.array([[1.1, 1.0], [2.0, 2.0]])
    assert bl.mask(pts, 5.0).tolist() == [True, False]
    assert bl.mask(pts, 10.5).tolist() == [False, False]
    e = bl.add([1.05, 1.0], "no progress", now=11.0)  # same waypoint, re-detected nearby
    assert len(bl.entries) == 1 and e.failures == 2 and e.expires == 31.0
    assert e.reason == "no progress"
    assert not bl.mask(pts, 20.0, permanent_only=True).any()
    bl.add([1.0, 1.0], "unreachable", now=40.0)
    assert bl.mask(pts, 1e9).tolist() == [True, False]
    assert bl.mask(pts, 1e9, permanent_only=True).tolist() == [True, False]


# --- follower law ----------------------------------------------------------------------------


def simulate_unicycle(follower, p, yaw, t_end, dt):
    for _ in range(int(round(t_end / dt))):
        v, w = follower.update(p, yaw, dt)
        p = p + dt * v * np.array([np.cos(yaw), np.sin(yaw)])
        yaw = float(wrap_angle(yaw + dt * w))
    return p, yaw


def test_follower_drives_unicycle_along_l_path_to_within_beta_reach():
    prm = FollowerParams()
    leg1 = np.c_[np.arange(0.0, 1.0, 0.075), np.zeros(14)]
    leg2 = np.c_[np.full(14, 1.0), np.arange(0.0, 1.0, 0.075)]
    path = np.vstack([leg1, leg2, [[1.0, 1.0]]])
    f = PathFollower(prm)
    f.set_path(path)
    p, yaw = np.array([0.0, 0.01]), 0.0
    trace = []
    for _ in range(int(60 / prm.period_s)):
        v, w = f.update(p, yaw)
        assert 0.0 <= v <= prm.v_max + 1e-12 and abs(w) <= prm.w_max + 1e-12
        trace.append(p.copy())
        p = p + prm.period_s * v * np.array([np.cos(yaw), np.sin(yaw)])
        yaw = float(wrap_angle(yaw + prm.period_s * w))
    assert f.done
    assert np.linalg.norm(p - path[-1]) < prm.beta_reach
    trace = np.array(trace)
    # it stays near the L: never more than a few cm from either leg
    d = np.minimum(np.abs(trace[:, 1]) + np.maximum(trace[:, 0] - 1.0, 0), np.abs(trace[:, 0] - 1))
    assert d.max() < 0.05


def test_follower_acceleration_limits_and_heading_threshold():
    prm = FollowerParams()
    f = PathFollower(prm)
    f.set_path(np.array([[1.0, 0.0]]))
    v, w = f.update(np.zeros(2), 0.0)
    assert v == pytest.approx(prm.a_max * prm.period_s)  # from rest, limited by a_max
    f = PathFollower(prm)
    f.set_path(np.array([[0.0, 1.0]]))  # 90 deg to the left: turn in place
    for _ in range(5):
        v, w = f.update(np.zeros(2), 0.0)
        assert v == 0.0 and w > 0
    assert w == pytest.approx(5 * prm.dw_max * prm.period_s)


@pytest.mark.timeout(30)
def test_follower_walks_only_within_alpha_t_of_15_deg():
    """4.4: the forward speed is zero while the heading error exceeds alpha_t = 15 deg, else
    k_v times the distance to go (capped at v_max); w = k_w * error either way."""
    prm = FollowerParams()
    assert prm.alpha_t_deg == 15.0
    for deg, walks in ((14.0, True), (16.0, False), (-14.0, True), (-16.0, False), (45.0, False)):
        a = np.deg2rad(deg)
        target = np.array([np.cos(a), np.sin(a)])  # 1 m away, deg off the heading
        v, w = p_law(target, np.zeros(2), 0.0, 0.05, prm)
        assert v == pytest.approx(0.05 * prm.k_v if walks else 0.0), deg
        assert w == pytest.approx(np.clip(prm.k_w * a, -prm.w_max, prm.w_max)), deg
    # the same threshold in the stateful follower (v from rest is limited by a_max)
    for deg, v_expect in ((14.0, prm.a_max * prm.period_s), (16.0, 0.0)):
        f = PathFollower(prm)
        a = np.deg2rad(deg)
        f.set_path(np.array([[np.cos(a), np.sin(a)]]))
        v, _ = f.update(np.zeros(2), 0.0)
        assert v == pytest.approx(v_expect), deg
    # and alpha_t is the parameter, not a constant: at 60 deg, 45 deg off walks
    a = np.deg2rad(45.0)
    v, _ = p_law(np.array([np.cos(a), np.sin(a)]), np.zeros(2), 0.0, 0.05,
                 FollowerParams(alpha_t_deg=60.0))  # fmt: skip
    assert v == pytest.approx(0.05 * prm.k_v)


@pytest.mark.timeout(30)
def test_follower_lookahead_steers_at_the_first_waypoint_that_far():
    """A robot 3 cm to the right of a straight path of 15 cm cells, 4 cm short of the next
    waypoint: without a lookahead (4.4) it turns in place towards it (37 deg off, over
    alpha_t); with 0.3 m it steers at the waypoint 0.34 m ahead and drives on."""
    path = np.c_[np.arange(0.0, 1.51, 0.15), np.zeros(11)]
    p = np.array([0.11, -0.03])
    prm = FollowerParams(w_max=0.8)
    v, w, k = follow_step(path, 0, p, 0.0, 0.1, 0.0, 1e3, prm)
    assert k == 1 and v == 0.0 and w == pytest.approx(prm.k_w * np.arctan2(0.03, 0.04))
    prm = FollowerParams(w_max=0.8, lookahead=0.3)
    v, w, k = follow_step(path, 0, p, 0.0, 0.1, 0.0, 1e3, prm)
    assert k == 1  # the popping is the thesis's: only the steering target moves
    assert w == pytest.approx(prm.k_w * np.arctan2(0.03, 0.45 - 0.11))  # path[3], 0.34 m on
    assert v == pytest.approx(prm.v_max)
    # near the end every waypoint is within the lookahead: the last one
    v, w, k = follow_step(path, 0, np.array([1.3, -0.03]), 0.0, 0.0, 0.0, 1e3, prm)
    assert k == 9 and w == pytest.approx(prm.k_w * np.arctan2(0.03, 0.2))
    with pytest.raises(ValueError, match="lookahead must be >= 0"):
        FollowerParams(lookahead=-0.1).validate()


@pytest.mark.timeout(30)
def test_follower_wrap_angle_maps_to_minus_pi_pi():
    a = np.array([0.0, np.pi, -np.pi, 1.5 * np.pi, -1.5 * np.pi, 7.0, -7.0, 4 * np.pi + 0.1])
    expect = [0.0, -np.pi, -np.pi, -0.5 * np.pi, 0.5 * np.pi, 7.0 - 2 * np.pi,
              -7.0 + 2 * np.pi, 0.1]  # fmt: skip
    np.testing.assert_allclose(wrap_angle(a), expect, atol=1e-12)


@pytest.mark.timeout(30)
def test_follower_forward_speed_is_k_v_times_the_distance_to_go_along_the_path():
    """4.4: v = k_v * (distance to the next waypoint + the rest of the path), from a robot away
    from the origin, with a 3-d pose (z is ignored); without rate limits (a_max large)."""
    prm = FollowerParams(a_max=100.0, k_v=0.5)
    p = np.array([2.0, 1.0, 0.3])
    path = np.array([[2.03, 1.0], [2.07, 1.0], [2.07, 1.02]])
    v, w, k = follow_step(path, 0, p, 0.0, 0.0, 0.0, 0.05, prm)
    assert k == 0 and w == pytest.approx(0.0)
    assert v == pytest.approx(0.5 * (0.03 + 0.04 + 0.02))
    # the next-to-last waypoint: its own segment still counts
    v, _, k = follow_step(path[1:], 0, p, 0.0, 0.0, 0.0, 0.05, prm)
    assert k == 0 and v == pytest.approx(0.5 * (0.07 + 0.02))
    # the last one: only the distance to it
    v, _, k = follow_step(path[:1], 0, p, 0.0, 0.0, 0.0, 0.05, prm)
    assert k == 0 and v == pytest.approx(0.5 * 0.03)
    # no waypoint left: stop (within the rate limits)
    v, w, k = follow_step(path[:1], 1, p, 0.0, 0.05, 0.1, 0.05, prm)
    assert k == 1 and v == 0.0 and w == pytest.approx(0.1 - prm.dw_max * 0.05)


@pytest.mark.timeout(30)
def test_follower_advance_index_skips_every_reached_waypoint_and_the_second_to_last_behind():
    path = np.array([[0.0, 0.0], [0.01, 0.0], [0.5, 0.0]])
    # within beta_reach of the first two: both are done at once
    assert advance_index(path, 0, np.array([0.005, 0.0]), 0.02) == 2
    # within beta_reach of the first only (1.5 cm; the second is 2.5 cm away, ahead)
    assert advance_index(path, 0, np.array([-0.015, 0.0]), 0.02) == 1
    # past waypoint 1 (the second to last) along its segment: it is behind, the last is not
    assert advance_index(path, 1, np.array([0.3, 0.1]), 0.02) == 2
    # the last waypoint is done only when reached
    assert advance_index(path, 2, np.array([0.9, 0.0]), 0.02) == 2
    assert advance_index(path, 2, np.array([0.49, 0.0]), 0.02) == 3


@pytest.mark.timeout(30)
def test_follower_speed_factor_edge_cases():
    prm = FollowerParams()
    assert speed_factor(0.0, prm) == 1.0
    assert speed_factor(0.35, prm) == pytest.approx(1.0 - prm.slow_gain * 0.5)
    assert speed_factor(10.0, prm) == prm.slow_min
    # unknown cost under the robot: the slowest speed, unless the slow-down is off
    assert speed_factor(np.inf, prm) == prm.slow_min
    assert speed_factor(np.nan, prm) == prm.slow_min
    assert speed_factor(np.inf, FollowerParams(slow_gain=0.0)) == 1.0
    assert speed_factor(0.1, FollowerParams(slow_gain=0.0)) == 1.0
    # no reference cost (0): the same rule as an unknown cost, and no division by it
    assert speed_factor(0.1, FollowerParams(slow_cost_ref=0.0)) == prm.slow_min
    assert speed_factor(0.1, FollowerParams(slow_cost_ref=0.0, slow_gain=0.0)) == 1.0


def test_follower_drops_waypoints_behind_and_restarts_on_new_path():
    path = np.c_[np.linspace(0.0, 1.0, 11), np.zeros(11)]
    assert advance_index(path, 0, np.array([0.43, 0.05]), 0.02) == 5  # 0..4 are behind
    f = PathFollower(FollowerParams())
    f.set_path(path)
    f.update(np.array([0.43, 0.0]), 0.0)
    assert f.index == 5
    assert not f.set_path(path.copy())  # same content: nothing restarts
    assert f.index == 5
    assert f.set_path(path[::-1])
    assert f.index == 0
    f.update(np.array([1.5, 0.0]), 0.0)
    assert f.done is False and f.index == 0  # behind-the-robot rule needs the next segment


def test_follower_slows_down_on_costly_cells():
    prm = FollowerParams(a_max=100.0)
    f = PathFollower(prm)
    f.set_path(np.array([[2.0, 0.0]]))
    v_free, _ = f.update(np.zeros(2), 0.0, cost=0.0)
    f2 = PathFollower(prm)
    f2.set_path(np.array([[2.0, 0.0]]))
    v_near, _ = f2.update(np.zeros(2), 0.0, cost=prm.slow_cost_ref)
    assert v_free == pytest.approx(prm.v_max)
    assert v_near == pytest.approx(prm.v_max * (1 - prm.slow_gain))


# --- exploration policy ----------------------------------------------------------------------


def snapshot(layers, wps, t=0.0):
    return MapSnapshot(layers, np.asarray(wps, dtype=float).reshape(-1, 2), t)


def test_explorer_waits_for_map_then_follows():
    ex = Explorer(PlannerParams())
    s = ex.step(ex.initial_state(), None, [0.5, 0.5], 0.0)
    assert s.mode == ExplorationMode.WAITING_FOR_MAP and len(s.path) == 0
    layers = make_layers(np.full((20, 20), T))
    s = ex.step(s, snapshot(layers, [c(layers, 15, 15)]), c(layers, 2, 2), 0.2)
    assert s.mode == ExplorationMode.FOLLOWING and np.allclose(s.goal, c(layers, 15, 15))
    assert np.allclose(s.path[-1], s.goal) and s.n_plans == 1


def test_explorer_replans_when_path_becomes_infeasible_and_periodically():
    prm = PlannerParams()
    ex = Explorer(prm)
    cls = np.full((20, 20), T)
    layers = make_layers(cls)
    goal = c(layers, 2, 17)
    robot = c(layers, 2, 2)
    s = ex.step(ex.initial_state(), snapshot(layers, [goal]), robot, 0.0)
    assert s.n_plans == 1
    s = ex.step(s, snapshot(layers, [goal]), robot, 0.2)
    assert s.n_plans == 1 and s.event == ""  # feasible and not yet 8 s: nothing happens
    cls2 = cls.copy()
    cls2[0:6, 9] = U  # a new obstacle across the planned straight path
    s = ex.step(s, snapshot(make_layers(cls2), [goal]), robot, 0.4)
    assert s.n_plans == 2 and s.event.startswith("path infeasible")
    codes = enterable_codes(cls2, (2, 2))
    ij = make_layers(cls2).world_to_index(s.path)
    assert np.all(codes[ij[:, 0], ij[:, 1]] != 0)
    t = 0.4
    while t < 0.4 + prm.replan_period_s - 0.3:
        t += 0.2
        s = ex.step(s, snapshot(make_layers(cls2), [goal]), robot + [0, 1e-3 * t], t)
        assert s.n_plans == 2
    t += 0.4
    s = ex.step(s, snapshot(make_layers(cls2), [goal]), robot, t)
    assert s.n_plans == 3 and s.event.startswith("periodic replan")


def test_explorer_done_on_map_without_waypoints_after_confirmation():
    prm = PlannerParams()
    ex = Explorer(prm)
    layers = make_layers(np.full((10, 10), T))
    s = ex.initial_state()
    t = 0.0
    while t < prm.done_confirm_s - 1e-9:
        s = ex.step(s, snapshot(layers, []), c(layers, 5, 5), t)
        assert s.mode == ExplorationMode.SELECTING
        t += 0.2
    s = ex.step(s, snapshot(layers, []), c(layers, 5, 5), t + 0.2)
    assert s.mode == ExplorationMode.DONE
    # an all-unknown map (nothing sensed yet) never ends exploration
    s = ex.initial_state()
    for k in range(30):
        s = ex.step(s, snapshot(make_layers(np.full((10, 10), N)), []), c(layers, 5, 5), 0.2 * k)
    assert s.mode == ExplorationMode.SELECTING


def test_explorer_requests_clearing_on_untraversable_cell():
    ex = Explorer(PlannerParams())
    cls = np.full((10, 10), T)
    cls[4:7, 4:7] = U  # the robot starts on it: no safe cell to walk back to
    layers = make_layers(cls)
    s = ex.step(ex.initial_state(), snapshot(layers, [c(layers, 1, 1)]), c(layers, 5, 5), 0.0)
    assert s.mode == ExplorationMode.CLEARING
    np.testing.assert_allclose(s.clear_request, [0.55, 0.55, PlannerParams().clear_radius])
    cls[4:7, 4:7] = T  # the mapper cleared the cells
    s = ex.step(s, snapshot(make_layers(cls), [c(layers, 1, 1)]), c(layers, 5, 5), 0.2)
    assert s.mode == ExplorationMode.FOLLOWING and s.clear_request.size == 0


def step_wall_map():
    """A wall of UNTRAVERSABLE cells across i = 10..11 with a gap at j >= 16, its 3-cell grown
    margin on both sides (10 cm cells)."""
    cls = np.full((24, 20), T)
    cls[7:15, :16] = G
    cls[10:12, :16] = U
    return cls


def test_explorer_plans_out_of_a_grown_margin_without_crossing_the_obstacle():
    ex = Explorer(PlannerParams())
    cls = step_wall_map()
    layers = make_layers(cls)
    robot, goal = c(layers, 9, 5), c(layers, 20, 5)  # in the margin, the goal across the wall
    s = ex.step(ex.initial_state(), snapshot(layers, [goal]), robot, 0.0)
    assert s.mode == ExplorationMode.FOLLOWING and s.clear_request.size == 0
    assert np.allclose(s.path[-1], goal)
    ij = layers.world_to_index(s.path)
    assert not np.any(cls[ij[:, 0], ij[:, 1]] == U)  # around through the gap, not across
    assert ij[:, 1].max() >= 16


def test_explorer_walks_back_to_safe_ground_from_an_untraversable_cell():
    prm = PlannerParams()
    ex = Explorer(prm)
    cls = step_wall_map()
    layers = make_layers(cls)
    goal = c(layers, 20, 5)
    safe = c(layers, 5, 5)
    s = ex.step(ex.initial_state(), snapshot(layers, [goal]), safe, 0.0)
    near = c(layers, 6, 5)  # the last place on TRAVERSABLE ground before the margin
    s = ex.step(s, snapshot(layers, [goal]), near, 0.1)
    np.testing.assert_allclose(s.safe_trail, [safe, near])
    on_wall = c(layers, 10, 5)  # e.g. drift put the robot centre on the step
    s = ex.step(s, snapshot(layers, [goal]), on_wall, 0.2)
    assert s.mode == ExplorationMode.ESCAPING and s.clear_request.size == 0
    np.testing.assert_allclose(s.path, [on_wall, near])
    # A hazard cell just past the last safe position: back to one at least escape_min_m away.
    spot = cls.copy()
    spot[3, 15] = U
    ex2 = Explorer(prm)
    s2 = ex2.initial_state()
    for k, q in enumerate([c(layers, 1, 15), c(layers, 2, 15)]):
        s2 = ex2.step(s2, snapshot(make_layers(spot), [goal]), q, 0.1 * k)
    q = c(layers, 3, 15) - [0.03, 0.0]  # 7 cm past the last safe position
    s2 = ex2.step(s2, snapshot(make_layers(spot), [goal]), q, 0.3)
    assert s2.mode == ExplorationMode.ESCAPING
    np.testing.assert_allclose(s2.path, [q, c(layers, 1, 15)])
    s = ex.step(s, snapshot(layers, [goal]), safe, 0.4)  # back: plan again, around the wall
    assert s.mode == ExplorationMode.FOLLOWING
    ij = layers.world_to_index(s.path)
    assert not np.any(cls[ij[:, 0], ij[:, 1]] == U)
    # Stuck on the hazard for progress_timeout_s (the map flickering to GROWN under it does not
    # restart the clock): the thesis's clearing after all.
    t = 1.0
    s = ex.step(s, snapshot(layers, [goal]), on_wall, t)
    flicker = cls.copy()
    flicker[10, 5] = G
    while s.mode == ExplorationMode.ESCAPING or t < 2.0:
        t += 0.2
        m = make_layers(flicker) if abs(t - 1.6) < 0.01 else layers
        s = ex.step(s, snapshot(m, [goal]), on_wall, t)
    assert s.mode == ExplorationMode.CLEARING
    assert 1.0 + prm.progress_timeout_s - 1e-9 <= t <= 1.0 + prm.progress_timeout_s + 0.21


@pytest.mark.timeout(60)
def test_escape_keeps_its_target_until_reached():
    """Two safe positions a quarter turn apart round an untraversable patch: the escape walks to
    the newer one until within escape_min_m / 2 of it, then to the older one, and does not flip
    back when a step takes it farther than escape_min_m from the newer one again (re-chosen at
    every step, the target flipped between the two and the robot turned on the spot)."""
    prm = PlannerParams()  # escape_min_m 0.1, escape_max_m 1.0
    ex = Explorer(prm)
    cls = np.full((30, 30), T)
    cls[10:20, 10:20] = U
    layers = make_layers(cls)
    goal = c(layers, 25, 25)
    older, newer = np.array([0.90, 1.45]), np.array([0.97, 1.05])  # left of the patch (x >= 1)
    s = ex.initial_state()
    for k, q in enumerate([older, newer]):
        s = ex.step(s, snapshot(layers, [goal]), q, 0.2 * k)
    np.testing.assert_allclose(s.safe_trail, [older, newer])
    # on the patch, 0.11 m from the newer safe position and 0.41 m from the older one
    p = newer + [0.11, 0.0]
    s = ex.step(s, snapshot(layers, [goal]), p, 0.4)
    assert s.mode == ExplorationMode.ESCAPING
    np.testing.assert_allclose(s.path, [p, newer])
    # 0.08 m from it: below escape_min_m, still the target (not yet reached)
    p = newer + [0.08, 0.0]
    s = ex.step(s, snapshot(layers, [goal]), p, 0.6)
    np.testing.assert_allclose(s.path, [p, newer])
    # 0.04 m from it: reached, on to the older one
    p = newer + [0.04, 0.0]
    s = ex.step(s, snapshot(layers, [goal]), p, 0.8)
    np.testing.assert_allclose(s.path, [p, older])
    # a step that takes it 0.12 m from the newer one again: the older one stays the target
    p = newer + [0.12, 0.0]
    s = ex.step(s, snapshot(layers, [goal]), p, 1.0)
    assert s.mode == ExplorationMode.ESCAPING
    np.testing.assert_allclose(s.path, [p, older])
    # on safe ground again the escape is over (its target forgotten)
    s = ex.step(s, snapshot(layers, [goal]), older, 1.2)
    assert s.escape_to == -1 and s.mode != ExplorationMode.ESCAPING


@pytest.mark.timeout(60)
def test_escape_target_out_of_reach_starts_again_from_the_newest():
    """A kept target the robot has gone farther than escape_max_m from is dropped: the newest
    safe position in reach is walked back to (not CLEARING while one is)."""
    ex = Explorer(PlannerParams())
    cls = np.full((30, 40), T)
    cls[10:20, 10:30] = U
    layers = make_layers(cls)
    goal = c(layers, 25, 35)
    a, b = np.array([0.97, 1.5]), np.array([0.97, 2.2])
    s = ex.initial_state()
    for k, q in enumerate([a, b]):
        s = ex.step(s, snapshot(layers, [goal]), q, 0.2 * k)
    for k, q in enumerate([b + [0.12, 0.0], b + [0.04, 0.0]]):  # to b, reached: on to a
        s = ex.step(s, snapshot(layers, [goal]), q, 0.4 + 0.2 * k)
    np.testing.assert_allclose(s.path[-1], a)
    p = np.array([1.2, 2.6])  # 1.12 m from a (beyond escape_max_m), 0.46 m from b
    s = ex.step(s, snapshot(layers, [goal]), p, 0.8)
    assert s.mode == ExplorationMode.ESCAPING
    np.testing.assert_allclose(s.path, [p, b])


def _stuck_with_two_goals():
    """An explorer (no-progress timeout 2 s) on an open 30 x 30 map with waypoints a, b, its
    robot at a corner that never moves, and the state after the first step (goal a)."""
    ex = Explorer(PlannerParams(progress_timeout_s=2.0))
    layers = make_layers(np.full((30, 30), T))
    a, b = c(layers, 2, 20), c(layers, 25, 2)
    robot = c(layers, 2, 2)
    return (
        ex,
        layers,
        a,
        b,
        robot,
        ex.step(ex.initial_state(), snapshot(layers, [a, b]), robot, 0.0),
    )


def test_explorer_blacklists_goal_without_progress_and_picks_another():
    ex, layers, a, b, robot, s = _stuck_with_two_goals()
    assert np.allclose(s.goal, a)
    t = 0.0
    while np.allclose(s.goal, a) and t < 5.0:  # the robot is stuck
        t += 0.2
        s = ex.step(s, snapshot(layers, [a, b]), robot, t)
    assert np.allclose(s.goal, b) and s.event.startswith("no progress")
    assert 2.0 - 1e-9 <= t <= 2.2 + 1e-9
    assert s.blacklist.entries[0].reason == "no progress"


def test_explorer_held_for_a_lost_localization_keeps_its_goal():
    """A robot that stands for a lost localization does not run down the no-progress clock:
    1 s of progress clock used, then held 10 s (longer than progress_timeout_s 2 s), then
    stuck again: the goal is blacklisted 1 s after the hold ends (2 s of unheld standing), not
    at once; goal, path and mode stay through the hold. Without the hold: at t = 2 s."""
    ex, layers, a, b, robot, s = _stuck_with_two_goals()
    t = 0.0
    for _ in range(5):
        t += 0.2
        s = ex.step(s, snapshot(layers, [a, b]), robot, t)
    path, planned = s.path.copy(), s.plan_time
    for _ in range(50):  # 10 s held
        t += 0.2
        held = ex.hold(s, 0.2)
        assert held is not s and held.event == "held: localization lost"
        s = held
    assert s.mode == ExplorationMode.FOLLOWING and np.allclose(s.goal, a)
    np.testing.assert_array_equal(s.path, path)
    assert s.plan_time == pytest.approx(planned + 10.0) and s.escape_since == np.inf
    t_free = t
    while np.allclose(s.goal, a) and t < t_free + 5.0:
        t += 0.2
        s = ex.step(s, snapshot(layers, [a, b]), robot, t)
    assert s.event.startswith("no progress")
    assert t_free + 1.0 - 1e-9 <= t <= t_free + 1.2 + 1e-9
    # no goal: the done clock stops as well
    s2 = ex.step(ex.initial_state(), snapshot(layers, []), robot, 0.0)
    assert s2.no_goal_since == 0.0
    for _ in range(100):
        s2 = ex.hold(s2, 0.2)
    assert s2.no_goal_since == pytest.approx(20.0)
    assert ex.step(s2, snapshot(layers, []), robot, 20.2).mode != ExplorationMode.DONE
    # escaping: its clock stops too
    s3 = ExplorationState(mode=ExplorationMode.ESCAPING, escape_since=1.0)
    for _ in range(50):
        s3 = ex.hold(s3, 0.2)
    assert s3.mode == ExplorationMode.ESCAPING and s3.escape_since == pytest.approx(11.0)
    # an operator's pause is taken while held (the event says both), and only once
    pause = OperatorRequest(id=0, kind="pause")
    s4 = ex.hold(s, 0.2, operator=(pause,))
    assert s4.mode == ExplorationMode.PAUSED and s4.operator_id == 0
    assert s4.event == "held: localization lost: operator pause"
    assert ex.hold(s4, 0.2, operator=(pause,)).event == "held: localization lost"


def test_explorer_retries_blacklisted_waypoint_before_giving_up():
    prm = PlannerParams(progress_timeout_s=2.0, done_confirm_s=1.0)
    ex = Explorer(prm)
    layers = make_layers(np.full((30, 30), T))
    a = c(layers, 2, 20)
    robot = c(layers, 2, 2)  # the robot never moves: every attempt fails for no progress
    s = ex.initial_state()
    t, done_at = 0.0, None
    for k in range(150):
        t = 0.2 * k
        s = ex.step(s, snapshot(layers, [a]), robot, t)
        if s.mode == ExplorationMode.DONE:
            done_at = t
            break
    # the only waypoint was retried (not given up after one failure) until it failed
    # max_failures times, then exploration ended
    assert s.blacklist.entries[0].failures == prm.max_failures
    assert s.n_plans == prm.max_failures
    assert done_at >= prm.max_failures * prm.progress_timeout_s + prm.done_confirm_s - 1e-9


def test_params_validate_names_the_field():
    assert PlannerParams().validate() == PlannerParams()
    with pytest.raises(ValueError, match="PlannerParams.map_period_s"):
        PlannerParams(map_period_s=0.0).validate()
    with pytest.raises(ValueError, match="FollowerParams.v_max"):
        FollowerParams(v_max=-1.0).validate()
    with pytest.raises(ValueError, match="n_candidates"):
        Explorer(PlannerParams(n_candidates=0))


def test_diagonal_step_between_two_blocked_cells_stays_feasible():
    # The 8-neighbour model allows a diagonal step past two blocked corner cells; the
    # validity check must not flag the A* path itself (which would replan forever).
    cls = np.full((6, 6), U)
    cls[0:3, 0:3] = T
    cls[3:6, 3:6] = T
    layers = make_layers(cls)
    r = plan_path(layers, c(layers, 0, 0), c(layers, 5, 5))
    assert r.ok and r.window >= 1
    codes = enterable_codes(cls, (0, 0))
    assert path_is_valid(layers, r.path, codes)
    assert path_is_valid(layers, r.smoothed, codes)


def test_explorer_blacklists_unreachable_waypoints_and_ends_when_none_is_reachable():
    prm = PlannerParams()
    ex = Explorer(prm)
    cls = np.full((20, 20), T)
    cls[10, :] = U  # everything beyond row 10 is walled off
    layers = make_layers(cls)
    robot = c(layers, 2, 2)
    behind, ok = c(layers, 15, 15), c(layers, 2, 15)
    s = ex.step(ex.initial_state(), snapshot(layers, [behind, ok]), robot, 0.0)
    assert np.allclose(s.goal, ok)
    (entry,) = s.blacklist.entries
    assert entry.reason == "unreachable" and np.allclose(entry.p_W, behind)
    assert entry.expires == prm.blacklist_expiry_s
    # the reachable one disappears (explored): only the walled-off one is left
    t = 0.0
    while s.mode != ExplorationMode.DONE and t < 10.0:
        t += 0.2
        s = ex.step(s, snapshot(layers, [behind]), robot, t)
    assert s.mode == ExplorationMode.DONE
    assert prm.done_confirm_s <= t <= prm.done_confirm_s + 0.4 + 1e-9
    assert s.blacklist.entries[0].failures == 1  # retries while confirming are not counted


def test_explorer_reselects_when_goal_is_gone_or_reached():
    ex = Explorer(PlannerParams())
    layers = make_layers(np.full((20, 20), T))
    a, b = c(layers, 2, 15), c(layers, 15, 2)
    robot = c(layers, 2, 2)
    s = ex.step(ex.initial_state(), snapshot(layers, [a, b]), robot, 0.0)
    assert np.allclose(s.goal, a)
    s = ex.step(s, snapshot(layers, [b]), robot, 0.2)
    assert s.event.startswith("goal gone") and np.allclose(s.goal, b)
    s = ex.step(s, snapshot(layers, [a, b]), b + [0.05, 0.0], 0.4)
    assert s.event.startswith("goal reached") and np.allclose(s.goal, a)
    assert s.blacklist.entries[-1].reason == "reached"


def test_blacklist_purge_keeps_permanent_and_recent_entries():
    bl = Blacklist(radius=0.3, expiry_s=10.0, max_failures=2)
    bl.add([0.0, 0.0], "unreachable", now=0.0)  # expires at 10
    bl.add([5.0, 5.0], "unreachable", now=0.0)
    bl.add([5.0, 5.0], "unreachable", now=1.0)  # second failure: permanent
    bl.purge(50.0)
    assert len(bl.entries) == 2
    bl.purge(200.0)
    assert [e.expires for e in bl.entries] == [np.inf]


def test_explorer_blacklists_the_goal_a_tilt_alarm_refuses():
    ex = Explorer(PlannerParams())
    layers = make_layers(np.full((30, 30), T))
    a, b = c(layers, 2, 20), c(layers, 25, 2)
    robot = c(layers, 2, 2)
    s = ex.step(ex.initial_state(), snapshot(layers, [a, b]), robot, 0.0)
    assert np.allclose(s.goal, a)
    other = np.array([*robot, *b])  # an alarm about another goal changes nothing
    s = ex.step(s, snapshot(layers, [a, b]), robot, 0.2, tilt_alarm=other)
    assert np.allclose(s.goal, a) and s.event == ""
    s = ex.step(s, snapshot(layers, [a, b]), robot, 0.4, tilt_alarm=np.array([*robot, *a]))
    assert np.allclose(s.goal, b) and s.event.startswith("tilt")
    assert s.blacklist.entries[0].reason == "tilt" and np.allclose(s.blacklist.entries[0].p_W, a)
    s = ex.step(s, snapshot(layers, [a, b]), robot, 0.6, tilt_alarm=np.array([*robot, *a]))
    assert np.allclose(s.goal, b)  # the stale alarm (the follower has not seen the new path)


def run_guard(guard, poses, path):
    """Feeds (x, y, yaw, roll, pitch) poses at 20 Hz until the guard takes over; returns the
    commands."""
    v = w = 0.0
    out = []
    for x, y, yaw, roll, pitch in poses:
        cmd = guard.update([x, y], yaw, roll, pitch, path, v, w, 0.05)
        v, w = cmd if cmd is not None else (0.1, 0.0)
        out.append(cmd)
        if cmd is not None:
            break
    return out


def test_tilt_guard_stops_backs_off_along_the_trail_and_refuses_the_goal():
    from hexdrake.planning.tilt_guard import BACKING, HOLDING, WATCHING, TiltGuard

    prm = FollowerParams()
    g = TiltGuard(prm)
    path = np.array([[0.0, 0.0], [2.0, 0.0]])
    xs = np.arange(0.0, 1.0, 0.005)
    pitch = np.deg2rad(np.where(xs < 0.8, 2.0, 2.0 + 300 * (xs - 0.8)))  # tilts up from 0.8 m
    cmds = run_guard(g, [(x, 0.0, 0.0, 0.0, p) for x, p in zip(xs, pitch, strict=True)], path)
    k = next(i for i, cmd in enumerate(cmds) if cmd is not None)
    assert pitch[k] > np.deg2rad(prm.tilt_stop_deg) >= pitch[k - 1]  # the first sample past
    assert g.mode == BACKING and g.events == 1
    np.testing.assert_allclose(g.alarm, [xs[k], 0.0, 2.0, 0.0])
    assert np.all(g.trail[:, 0] <= xs[k]) and len(g.trail) > 5  # the way it came
    # Backing: the commands turn negative (backwards along the trail, heading kept).
    x = xs[k]
    v = w = 0.0
    while g.mode == BACKING:
        cmd = g.update([x, 0.0], 0.0, 0.0, np.deg2rad(25.0), path, v, w, 0.05)
        v, w = cmd
        assert v <= 0.0 and abs(w) < 1e-9
        x += v * 0.05
    assert g.mode == HOLDING and xs[k] - x == pytest.approx(prm.backoff_distance, abs=0.01)
    # Holding while the path still leads to the refused goal (e.g. replanned from here) ...
    v, w = g.update([x, 0.0], 0.0, 0.0, 0.0, np.array([[x, 0.0], [2.1, 0.05]]), v, w, 0.05)
    assert g.mode == HOLDING and len(g.alarm) == 4
    # ... and walking on once the explorer picked another goal.
    assert g.update([x, 0.0], 0.0, 0.0, 0.0, np.array([[x, 0.0], [0.0, 2.0]]), 0, 0, 0.05) is None
    assert g.mode == WATCHING and g.alarm.size == 0


def test_tilt_guard_ignores_a_tilt_that_is_not_rising_and_can_be_turned_off():
    from hexdrake.planning.tilt_guard import TiltGuard

    path = np.array([[0.0, 0.0], [2.0, 0.0]])
    g = TiltGuard(FollowerParams())
    g.tilt = np.deg2rad(30.0)  # already tilted and levelling back: 30 -> 25 deg
    assert g.update([0.0, 0.0], 0.0, np.deg2rad(25.0), 0.0, path, 0.1, 0.0, 0.05) is None
    off = TiltGuard(FollowerParams(tilt_stop_deg=0.0))
    cmds = run_guard(off, [(0.01 * k, 0, 0, np.deg2rad(k), 0) for k in range(60)], path)
    assert all(cmd is None for cmd in cmds)


@pytest.mark.timeout(30)
def test_an_unreachable_waypoint_is_planned_to_a_view_point_within_observe_radius():
    """A frontier waypoint in a pocket behind a grown margin (the small mine, the basement):
    skipped as in 4.1 with observe_radius 0; with 1.5 m planned to the reachable cell nearest
    it (cost: the path there plus the straight line on); at that cell it is a dead end."""
    from hexdrake.planning import Explorer
    from hexdrake.planning.astar import GridPlanner
    from hexdrake.planning.goals import NO_VIEW, plan_to_waypoint

    cls = np.full((40, 40), T, dtype=np.uint8)
    cls[:, 20:23] = G  # a grown band across the map, the pocket beyond it
    cls[:, 23:] = N
    cls[:, 23] = T  # the pocket's edge: a waypoint there cannot be reached
    layers = make_layers(cls)
    robot, wp = c(layers, 20, 5), c(layers, 20, 23)
    failures = []
    assert select_goal(layers, robot, [wp], PlannerParams(), failures=failures) is None
    assert len(failures) == 1 and failures[0][1] in ("goal blocked", "unreachable")
    prm = PlannerParams(observe_radius=1.5)
    ch = select_goal(layers, robot, [wp], prm, failures=(failures := []))
    want = c(layers, 20, 19)  # the last reachable cell before the band, 0.4 m from the waypoint
    assert ch is not None and failures == [] and np.allclose(ch.relay, want)
    assert np.allclose(ch.goal, wp) and np.allclose(ch.path[-1], want)
    np.testing.assert_allclose(ch.cost, (want[1] - robot[1]) + np.linalg.norm(wp - want))
    # farther than observe_radius from any reachable cell: skipped
    assert select_goal(layers, robot, [wp], PlannerParams(observe_radius=0.3)) is None
    # 0.5 m short of the view point it is still planned there (a relay would stop at 1 m)
    r, relay = plan_to_waypoint(GridPlanner(layers, prm), c(layers, 20, 14), wp)
    assert r.ok and r.view and np.allclose(relay, want)
    # at the view point already: NO_VIEW, not a failure of the waypoint, and a dead end
    r, relay = plan_to_waypoint(GridPlanner(layers, prm), want, wp)
    assert relay is None and r.reason.startswith(NO_VIEW)
    assert select_goal(layers, want, [wp], prm, failures=(failures := [])) is None
    assert failures == []
    assert Explorer(prm)._dead_end(layers, want, wp)
    assert not Explorer(PlannerParams())._dead_end(layers, want, wp)
    # an operator's goal is not replaced by a view of it
    r, relay = plan_to_waypoint(GridPlanner(layers, prm), robot, wp, observe=False)
    assert not r.ok and relay is None
    # a waypoint A* gave up on (expansion limit) is no view point's: its failure stays
    tight = PlannerParams(observe_radius=1.5, max_expansions=3)
    far = c(layers, 20, 15)
    assert select_goal(layers, robot, [far], tight, failures=(failures := [])) is None
    assert [why for _, why in failures] == ["expansion limit"]


@pytest.mark.timeout(30)
def test_the_explorer_drives_to_a_view_point_and_keeps_the_waypoint_out_once_there():
    """The explorer follows the plan to the view point, replans there ("relay reached" at
    goal_reached_radius, not relay_replan_m) and blacklists the still unreachable waypoint
    once ("relay dead end", one failure)."""
    from hexdrake.planning import Explorer

    cls = np.full((40, 40), T, dtype=np.uint8)
    cls[:, 20:23] = G
    cls[:, 23:] = N
    cls[:, 23] = T
    layers = make_layers(cls)
    wp = c(layers, 20, 23)
    snap = MapSnapshot(layers, wp[None])
    ex = Explorer(PlannerParams(observe_radius=1.5, done_confirm_s=0.0))
    s = ex.initial_state()
    p = c(snap.layers, 20, 5)
    s = ex.step(s, snap, p, 0.0)
    assert s.view and np.allclose(s.relay, c(snap.layers, 20, 19)) and np.allclose(s.goal, wp)
    s = ex.step(s, snap, c(snap.layers, 20, 12), 2.0)  # on the way, 0.7 m short: going on
    assert s.view and "relay reached" not in s.event and np.allclose(s.goal, wp)
    s = ex.step(s, snap, c(snap.layers, 20, 19), 4.0)  # there
    assert "relay reached" in s.event and s.goal is None
    (entry,) = [e for e in s.blacklist.active(4.0) if np.linalg.norm(e.p_W - wp) < 1e-6]
    assert entry.reason == "relay dead end" and entry.failures == 1


# --- waypoints beyond the map window (relays) ------------------------------------------------


def window_of(world_cls, centre_ij, half):
    """The (2 half) x (2 half) window of a world class grid around centre_ij, as the map's
    robot-centred cache window: cells beyond the world are UNKNOWN."""
    n = 2 * half
    cls = np.full((n, n), N, dtype=np.uint8)
    i0, j0 = centre_ij[0] - half, centre_ij[1] - half
    a0, b0 = max(i0, 0), max(j0, 0)
    a1, b1 = min(i0 + n, world_cls.shape[0]), min(j0 + n, world_cls.shape[1])
    cls[a0 - i0 : a1 - i0, b0 - j0 : b1 - j0] = world_cls[a0:a1, b0:b1]
    z = np.zeros((n, n))
    return DenseLayers(z, z, cls, np.zeros((n, n)), np.array([i0, j0]) * RES, RES)


def test_select_goal_plans_a_waypoint_beyond_the_window_to_its_relay():
    from hexdrake.planning.goals import relay_point

    world = np.full((300, 40), T, dtype=np.uint8)  # 30 x 4 m of free ground
    layers = window_of(world, (20, 20), 20)  # a 4 x 4 m window at the west end
    robot, far = c(layers, 20, 20), np.array([25.05, 2.05])  # the waypoint 23 m east
    prm = PlannerParams(relay_margin_m=0.5)
    failures = []
    ch = select_goal(layers, robot, [far], prm, failures=failures, margin_cells=5)
    assert ch is not None and failures == []
    assert np.allclose(ch.goal, far)
    # the relay: the known cell 5 cells inside the east border nearest to the waypoint
    want = c(layers, 40 - 5 - 1, 20)
    assert np.allclose(ch.relay, want) and np.allclose(ch.path[-1], want)
    # its cost: the straight path there plus the straight line on
    np.testing.assert_allclose(ch.cost, (want[0] - robot[0]) + np.linalg.norm(far - want))
    # inside the window a waypoint is planned to itself
    near = c(layers, 30, 20)
    ch = select_goal(layers, robot, [near, far], prm, margin_cells=5)
    assert ch.relay is None and np.allclose(ch.goal, near)
    # the relay is the nearest known cell the robot can reach: not one behind a wall
    cls = layers.cell_class.copy()
    cls[:, 10:20] = U  # a wall along x; the robot (column 20) on its far side
    cls[32:, 12:] = N  # ahead of the robot, unknown
    walled = DenseLayers(layers.elevation, layers.variance, cls, layers.cost, layers.origin, RES)
    codes = enterable_codes(cls, np.array([20, 20]))
    assert np.allclose(relay_point(walled, codes, far, 5), c(layers, 34, 9))  # unconnected
    want = c(layers, 31, 20)  # the robot's side: the last known row, nearest the waypoint
    assert np.allclose(relay_point(walled, codes, far, 5, start_ij=(20, 20)), want)
    ch = select_goal(walled, robot, [far], prm, margin_cells=5)
    assert np.allclose(ch.relay, want) and np.allclose(ch.path[-1], want)
    # nothing nearer to the waypoint: no relay, and no failure of the waypoint
    blocked = make_layers(np.full((12, 12), U))
    blocked.cell_class[6, 6] = T
    failures = []
    assert select_goal(blocked, c(blocked, 6, 6), [far], prm, failures=failures,
                       margin_cells=5) is None  # fmt: skip
    assert failures == []


def _walk_path(path, p, world, visited=None, step=0.2):
    """p moved `step` m along the path from its vertex nearest p; every vertex passed (and the
    end) appended to `visited`, each asserted on a TRAVERSABLE cell of `world` (never on a
    wall)."""
    k = int(np.argmin(np.linalg.norm(path - p, axis=1)))
    left = step
    while left > 0 and k + 1 < len(path):
        d = np.linalg.norm(path[k + 1] - p)
        if d <= left:
            p, left, k = path[k + 1].copy(), left - d, k + 1
        else:
            p, left = p + (path[k + 1] - p) * left / d, 0.0
        if visited is not None:
            visited.append(p.copy())  # the walk is these segments
        assert world[tuple(np.floor(p / RES).astype(int))] == T  # never on the wall
    return p


def test_explorer_reaches_a_waypoint_far_beyond_the_window_through_relays():
    """The window follows the robot (moved along its path each update): the explorer plans
    to relays, replans when one is reached, never blacklists the waypoint and reaches it."""
    world = np.full((400, 60), T, dtype=np.uint8)  # 40 x 6 m
    world[150, 10:] = U  # a wall across with a way round at its west end
    prm = PlannerParams(relay_margin_m=0.5, relay_replan_m=0.5)
    ex = Explorer(prm)
    goal = np.array([35.05, 3.05])
    s, p, t = ex.initial_state(), np.array([2.05, 3.05]), 0.0
    visited, events = [], []
    while t < 200.0:
        ij = np.floor(p / RES).astype(int)
        layers = window_of(world, ij, 25)  # 5 x 5 m
        s = ex.step(s, snapshot(layers, [goal]), p, t)
        events.append(s.event)
        assert s.mode != ExplorationMode.DONE, s.event
        if np.linalg.norm(p - goal) <= prm.goal_reached_radius:
            break
        assert s.mode == ExplorationMode.FOLLOWING, s.event
        # walk 0.2 m along the path (1 m/s at 5 Hz: a fast robot, the same decisions)
        p = _walk_path(s.path, p, world, visited)
        t += 0.2
    assert np.linalg.norm(p - goal) <= 0.3, (p, s.event)
    assert t < 45.0  # 36 m of path at 1 m/s: it never stood at a relay for a replan period
    # never a failure: the way on beyond each relay counts in the progress
    assert [e for e in events if e and e not in ("select", "relay reached", "goal reached")] == []
    assert s.relays >= 5  # 33 m through a 5 m window
    v = np.array(visited)  # it crossed the wall's line once, through the gap (y < 1 m; the
    (k,) = np.nonzero((v[:-1, 0] < 15.05) & (v[1:, 0] >= 15.05))  # smoothed path may cut
    a = (15.05 - v[k, 0]) / (v[k + 1, 0] - v[k, 0])  # the wall end's corner by a hair)
    assert len(k) == 1 and float((v[k, 1] + a * (v[k + 1, 1] - v[k, 1]))[0]) < 1.05


def test_an_operator_goal_far_beyond_the_window_is_reached_through_relays():
    """The operator's goal 33 m off through a 5 m window that follows the robot: planned to
    relays and on (the wall's way round included), reached, never called unreachable; the
    goal's straight way on beyond the relay counts in the progress."""
    from hexdrake.planning import OperatorRequest

    world = np.full((400, 60), T, dtype=np.uint8)  # 40 x 6 m
    world[150, 10:] = U  # a wall across with a way round at its west end
    prm = PlannerParams(relay_margin_m=0.5, relay_replan_m=0.5)
    ex = Explorer(prm)
    goal = np.array([35.05, 3.05])
    req = (OperatorRequest(1, "goal", tuple(goal)),)
    s, p, t = ex.initial_state(), np.array([2.05, 3.05]), 0.0
    events, relays = [], set()
    while t < 200.0:
        ij = np.floor(p / RES).astype(int)
        s = ex.step(s, snapshot(window_of(world, ij, 25), []), p, t, operator=req)
        events.append(s.event)
        if s.operator_goal is None:
            break
        assert s.mode == ExplorationMode.OPERATOR_GOAL, s.event
        if s.relay is not None:
            relays.add(tuple(np.round(s.relay, 2)))
        p = _walk_path(s.path, p, world)
        t += 0.2
    assert s.operator_result == "reached", (s.operator_result, p)
    assert np.linalg.norm(p - goal) <= prm.goal_reached_radius
    assert t < 45.0 and len(relays) >= 5  # 36 m of path at 1 m/s; 33 m through a 5 m window
    assert "operator goal: relay reached" in events
    # a static map (the window never moves): the robot goes to the known cell nearest the
    # goal and then says why it cannot go on
    layers = window_of(world, np.array([20, 30]), 25)
    s, p, t = ex.initial_state(), np.array([2.05, 3.05]), 0.0
    for _ in range(200):
        s = ex.step(s, snapshot(layers, []), p, t, operator=req)
        if s.operator_goal is None:
            break
        k = int(np.argmin(np.linalg.norm(s.path - p, axis=1)))
        p = s.path[min(k + 1, len(s.path) - 1)].copy()
        t += 0.2
    assert s.operator_result.startswith("unreachable: goal outside map: no relay"), (
        s.operator_result
    )
    assert p[0] > 3.4  # as far as the window lets it (its edge 4.5 m, the margin 0.5, the
    # relay reached within relay_replan_m 0.5)


def _wedged_turn(params, seconds=30.0, replan=False):
    """A robot at the origin facing +x, its goal straight behind it: it must turn in place.
    Wedged (a track on a rail), its yaw does not move until it has backed 0.1 m off. replan:
    a new path to the same goal every update (an escape's step, a path made infeasible)."""
    f = PathFollower(params)
    f.set_path([[-1.0, 0.0], [-2.0, 0.0]])
    p, yaw, dt = np.zeros(2), 0.0, params.period_s
    log = []
    for k in range(int(seconds / dt)):
        if replan:
            f.set_path([[-1.0, 0.001 * (k % 7)], [-2.0, 0.0]])
        v, w = f.update(p, yaw, dt)
        p = p + v * dt * np.array([np.cos(yaw), np.sin(yaw)])
        if np.linalg.norm(p) >= 0.1:
            yaw = wrap_angle(yaw + w * dt)
        log.append((v, w))
    return f, p, yaw, np.array(log)


def test_follower_backs_off_a_stalled_turn_and_turns_again():
    prm = FollowerParams(turn_stall_s=3.0, turn_stall_backoff=0.25, backoff_speed=0.15)
    f, p, yaw, log = _wedged_turn(prm)
    assert f.stalled_turns == 1
    assert abs(wrap_angle(yaw - np.pi)) < 0.3  # it turned round once freed
    backing = log[:, 0] < 0
    w_back = np.abs(log[backing, 1])  # straight back: the turn braked within dw_max
    assert backing.any() and np.all(np.diff(w_back) <= 1e-12) and w_back[-1] == 0.0
    first = int(np.argmax(backing))  # it backed off only after turn_stall_s of stalled turn
    assert first * prm.period_s == pytest.approx(prm.turn_stall_s, abs=3 * prm.period_s)
    assert -np.sum(log[backing, 0]) * prm.period_s == pytest.approx(0.25, abs=0.02)
    # replanned to the same goal at every update: the clock goes on, the back-off happens
    f, p, yaw, log = _wedged_turn(prm, replan=True)
    assert f.stalled_turns == 1 and abs(wrap_angle(yaw - np.pi)) < 0.3
    # off (the hexapod's default): it turns on the spot for ever
    f, p, yaw, log = _wedged_turn(FollowerParams())
    assert f.stalled_turns == 0 and yaw == 0.0 and np.all(log[:, 0] >= 0)


def _arc(params, wedged: bool, seconds=60.0):
    """A robot at the origin facing +x, its path ahead and 11 deg to the left: it drives an
    arc (v > 0, w > 0). Wedged, neither its centre nor its yaw moves under a forward command
    (a slow arc on a rail: one track runs backwards) until it has backed 0.1 m off."""
    f = PathFollower(params)
    f.set_path([[1.0, 0.2], [3.0, 0.6]])
    p, yaw, dt = np.zeros(2), 0.0, params.period_s
    log, free = [], not wedged
    for _ in range(int(seconds / dt)):
        v, w = f.update(p, yaw, dt)
        free = free or np.linalg.norm(p) >= 0.1
        if free or v < 0:
            p = p + v * dt * np.array([np.cos(yaw), np.sin(yaw)])
            yaw = wrap_angle(yaw + w * dt) if free else yaw
        log.append((v, w))
    return f, p, np.array(log)


def test_follower_backs_off_a_wedged_arc_as_it_does_a_wedged_turn():
    prm = FollowerParams(turn_stall_s=3.0, turn_stall_backoff=0.25, backoff_speed=0.15)
    f, p, log = _arc(prm, wedged=True)
    assert f.stalled_turns == 1 and f.done, (f.stalled_turns, p)
    # pushed forward for turn_stall_s (the speed ramping up, never down), then braked to back
    first = int(np.argmax(np.diff(log[:, 0]) < 0)) + 1
    assert np.all(log[:first, 0] > 0) and np.any(log[first:, 0] < 0)
    assert first * prm.period_s == pytest.approx(prm.turn_stall_s, abs=3 * prm.period_s)
    # free, the same arc never stalls: it moves more than turn_stall_m every turn_stall_s
    f, p, log = _arc(prm, wedged=False)
    assert f.stalled_turns == 0 and f.done and np.all(log[:, 0] >= 0)
    # and with the watch off (the hexapod) the wedged robot pushes for ever
    f, p, log = _arc(FollowerParams(), wedged=True)
    assert f.stalled_turns == 0 and not f.done and np.all(log[:, 0] >= 0)


def test_a_waypoint_whose_relay_is_a_dead_end_is_kept_out_and_the_robot_goes_on():
    """A spur points at a waypoint beyond the window through rock: at the spur's end no relay
    is nearer, the waypoint is kept out ('relay dead end') and the robot goes to the other
    one, at the corridor's far end, instead of turning back to the spur again and again."""
    world = np.full((300, 300), U, dtype=np.uint8)  # 30 x 30 m of rock
    world[:, 20:40] = T  # a corridor along x at y 2-4 m
    world[20:40, 40:140] = T  # a spur north to y = 14 m, a dead end
    spur_goal, far_goal = np.array([3.05, 25.05]), np.array([28.05, 3.05])
    prm = PlannerParams(relay_margin_m=0.5, relay_replan_m=0.5)
    ex = Explorer(prm)
    s, p, t = ex.initial_state(), np.array([3.05, 3.05]), 0.0
    goals = []
    while t < 150.0 and np.linalg.norm(p - far_goal) > prm.goal_reached_radius:
        layers = window_of(world, np.floor(p / RES).astype(int), 25)  # 5 x 5 m
        s = ex.step(s, snapshot(layers, [spur_goal, far_goal]), p, t)
        assert s.mode == ExplorationMode.FOLLOWING, s.event
        goals.append(s.goal.copy())
        k, left = int(np.argmin(np.linalg.norm(s.path - p, axis=1))), 0.2
        while left > 0 and k + 1 < len(s.path):
            d = np.linalg.norm(s.path[k + 1] - p)
            p, left, k = ((s.path[k + 1].copy(), left - d, k + 1) if d <= left else
                          (p + (s.path[k + 1] - p) * left / d, 0.0, k))  # fmt: skip
        t += 0.2
    assert np.linalg.norm(p - far_goal) <= prm.goal_reached_radius, (p, s.event)
    assert np.allclose(goals[0], spur_goal)  # the spur first: its straight line is shorter
    (entry,) = [e for e in s.blacklist.entries if np.allclose(e.p_W, spur_goal)]
    assert entry.reason == "relay dead end" and entry.failures == 1
    switches = sum(not np.allclose(a, b) for a, b in zip(goals, goals[1:], strict=False))
    assert switches == 1  # once, at the spur's end


def test_follower_backing_off_for_room_to_turn_is_not_a_stalled_turn():
    """A cramped turn (the circle not free for the first 0.45 m of back-off) backs off
    turn_backoff and turns: the back-off leaves the yaw alone, but is no stall."""
    prm = FollowerParams(turn_stall_s=3.0, backoff_speed=0.15, turn_radius=0.52,
                         turn_backoff=0.4)  # fmt: skip
    f = PathFollower(prm)
    f.set_path([[-1.0, 0.0], [-2.0, 0.0]])
    p, yaw, dt, backed = np.zeros(2), 0.0, prm.period_s, 0.0
    for _ in range(int(20.0 / dt)):
        v, w = f.update(p, yaw, dt, turn_free=bool(np.linalg.norm(p) >= 0.45))
        p = p + v * dt * np.array([np.cos(yaw), np.sin(yaw)])
        yaw = wrap_angle(yaw + w * dt)
        backed += max(-v, 0.0) * dt
    assert f.stalled_turns == 0 and f.cramped_turns == 1
    assert backed == pytest.approx(0.4, abs=0.02)  # turn_backoff, nothing more
    assert abs(wrap_angle(yaw - np.pi)) < 0.3


def test_a_cheaper_goal_chosen_at_a_relay_does_not_blacklist_the_far_waypoint():
    """At its relay the explorer replans; a new waypoint inside the window wins: the far one
    still has a relay (the corridor goes on), so it is not a dead end and stays selectable."""
    world = np.full((400, 60), T, dtype=np.uint8)  # 40 x 6 m of free ground
    prm = PlannerParams(relay_margin_m=0.5, relay_replan_m=0.5)
    ex = Explorer(prm)
    far, p = np.array([35.05, 3.05]), np.array([2.05, 3.05])
    layers = window_of(world, np.floor(p / RES).astype(int), 25)
    s = ex.step(ex.initial_state(), snapshot(layers, [far]), p, 0.0)
    assert s.relay is not None and np.allclose(s.goal, far)
    p = s.relay.copy()  # at the relay, a second on
    layers = window_of(world, np.floor(p / RES).astype(int), 25)
    near = p + np.array([0.0, 1.0])  # a new frontier beside it, inside the window
    s = ex.step(s, snapshot(layers, [far, near]), p, 2.0)
    assert s.event.startswith("relay reached") and np.allclose(s.goal, near)
    assert s.blacklist.entries == []
    assert not s.blacklist.mask([far], 2.0).any()
