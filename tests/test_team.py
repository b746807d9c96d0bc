"""The team's pure layer (issue 14): line of sight over hand-built terrain, the link's cap,
latency, loss and range, claims on a hand-built frontier set, yielding, masking, merging, the
scenario's robots, and the team systems through their ports."""

import dataclasses

import numpy as np
import pytest

from hexdrake.mapping.elevation_map import ElevationMap
from hexdrake.mapping.layers import CellClass, DenseLayers
from hexdrake.planning.goals import select_goal
from hexdrake.planning.params import PlannerParams
from hexdrake.scenarios import ScenarioError, load_scenario_text
from hexdrake.sharing.tiles import quantize
from hexdrake.team.comms import TeamComms, heading_of, path_ahead
from hexdrake.team.coordination import (
    expected_gain,
    goal_conflicts,
    must_yield,
    select_team_goal,
)
from hexdrake.team.link import Packet, RadioLink, line_of_sight
from hexdrake.team.merge import mask_teammates, merge_received
from hexdrake.team.params import LinkParams, MultiConfig
from hexdrake.team.robots import robot_scenario, team_robots
from hexdrake.terrain.heightfield import Heightfield


def _wall_world():
    """10 x 4 m flat ground at 0 with a 1 m high wall across x in [5, 5.2), y in [0, 2)."""
    h = np.zeros((100, 40))
    h[50:52, :20] = 1.0
    return Heightfield(h, 0.1)


@pytest.mark.timeout(30)
def test_line_of_sight_over_a_hand_built_wall_and_under_a_roof():
    hf = _wall_world()
    assert not line_of_sight(hf, [2.0, 1.0, 0.3], [8.0, 1.0, 0.3])  # through the wall
    assert line_of_sight(hf, [2.0, 1.0, 1.5], [8.0, 1.0, 1.5])  # over its top
    assert line_of_sight(hf, [2.0, 3.0, 0.3], [8.0, 3.0, 0.3])  # beside it
    # the ray from (2, 1, 0.3) to (8, 1, z): over the wall's far top edge (x = 5.2) at height
    # 0.3 + (z - 0.3) * 3.2 / 6 > 1 <=> z > 1.6125; the near edge (x = 5) needs z > 1.7
    assert not line_of_sight(hf, [2.0, 1.0, 0.3], [8.0, 1.0, 1.69])
    assert line_of_sight(hf, [2.0, 1.0, 0.3], [8.0, 1.0, 1.71])
    assert not line_of_sight(hf, [2.0, 1.0, -0.1], [3.0, 1.0, 0.3])  # an antenna underground
    roof = np.full(hf.heights.shape, np.nan)
    roof[10:40, 25:35] = 0.6  # a roof's underside at 0.6 m over x 1..4, y 2.5..3.5
    assert line_of_sight(hf, [1.5, 3.0, 0.3], [3.5, 3.0, 0.3], roof)  # both under it
    assert not line_of_sight(hf, [2.0, 3.0, 0.3], [2.0, 3.0, 2.0], roof)  # up through it
    assert not line_of_sight(hf, [2.0, 3.0, 0.3], [6.0, 3.0, 1.5], roof)  # out through it
    assert line_of_sight(hf, [3.0, 3.0, 0.3], [6.0, 3.0, 0.5], roof)  # out under its edge


@pytest.mark.timeout(30)
def test_the_link_drops_exactly_what_its_cap_implies():
    """1000 B every 10 ms (800 kbit/s) for 10 s through a 100 kbit/s cap with a 4000 B burst:
    the bucket pays 4000 B at once and 12 500 B/s after, so 4 + floor(12500 * t / 1000)
    messages by time t, the rest dropped at the sender."""
    p = LinkParams(bandwidth_kbps=100.0, burst_bytes=4000.0, latency_s=0.0, loss=0.0)
    link = RadioLink(["a", "b"], p)
    n = 1000
    for k in range(n):
        link.send(Packet("a", "a/pose", bytes(1000)), 0.01 * k)
    t_last = 0.01 * (n - 1)
    expected = 4 + int(np.floor(12500.0 * t_last / 1000.0 + 1e-9))
    assert link.stats.sent == expected
    assert link.stats.dropped_cap == n - expected
    assert link.stats.sent_bytes <= 4000 + 12500 * t_last
    got = link.deliver(t_last, {"a": np.zeros(3), "b": np.ones(3)})
    assert len(got["b"]) == expected and got["a"] == []
    mean, peak = link.kbps("a", 10.0)
    assert mean == pytest.approx(8.0 * expected / 10.0, rel=1e-9)  # 8 kbit per message
    assert peak <= 100.0 + 8 * 4.0 + 1e-9  # a second's worth of rate plus the burst


@pytest.mark.timeout(30)
def test_latency_loss_range_and_down_windows():
    hf = _wall_world()
    p = LinkParams(latency_s=0.2, loss=0.3, seed=4, range_m=5.0, down=[10.0, 20.0],
                   burst_bytes=1e6)  # fmt: skip
    link = RadioLink(["a", "b", "c"], p, hf)
    pos = {"a": np.array([1.0, 3.0, 0.3]), "b": np.array([4.0, 3.0, 0.3]),
           "c": np.array([1.0, 1.0, 0.3])}  # fmt: skip
    link.send(Packet("a", "a/pose", b"x" * 10), 0.0)
    assert link.deliver(0.19, pos) == {"a": [], "b": [], "c": []}  # not yet: latency
    n = 2000
    for _k in range(n):
        link.send(Packet("a", "a/pose", b"x" * 10), 1.0)
    got = link.deliver(1.2, pos)
    for who in ("b", "c"):  # each receiver draws its own losses: binomial(2001, 0.7)
        sd = np.sqrt((n + 1) * 0.3 * 0.7)
        assert abs(len(got[who]) - 0.7 * (n + 1)) < 4 * sd
    assert link.stats.lost_random == 2 * (n + 1) - len(got["b"]) - len(got["c"])
    pos["b"] = np.array([8.0, 3.0, 0.3])  # 7 m away: beyond range
    pos["c"] = np.array([4.0, 1.0, 0.3])  # 3 m, but behind... no wall between x 1 and 4: heard
    link.params = dataclasses.replace(p, loss=0.0)
    link.send(Packet("a", "a/pose", b"y"), 2.0)
    got = link.deliver(2.5, pos)
    assert got["b"] == [] and len(got["c"]) == 1 and link.stats.lost_range == 1
    pos["a"], pos["c"] = np.array([4.0, 1.0, 0.3]), np.array([6.0, 1.0, 0.3])  # wall between
    link.send(Packet("a", "a/pose", b"z", dst="c"), 3.0)
    assert link.deliver(3.5, pos)["c"] == [] and link.stats.lost_sight == 1
    pos["c"] = np.array([4.5, 3.5, 0.3])
    link.send(Packet("a", "a/pose", b"w", dst="c"), 12.0)
    assert link.deliver(12.5, pos)["c"] == [] and link.stats.lost_down == 1


def _frontier_layers():
    """4 x 4 m at 0.1 m: known traversable for x in [1.2, 2.8), unknown beyond on both sides."""
    shape = (40, 40)
    cls = np.full(shape, CellClass.UNKNOWN, dtype=np.uint8)
    cls[12:28, :] = CellClass.TRAVERSABLE
    elev = np.where(cls == CellClass.TRAVERSABLE, 0.0, np.nan)
    var = np.where(cls == CellClass.TRAVERSABLE, 1e-4, np.inf)
    return DenseLayers(elev, var, cls, np.zeros(shape), np.zeros(2), 0.1)


@pytest.mark.timeout(60)
def test_a_claimed_frontier_is_left_to_the_teammate():
    L = _frontier_layers()
    wps = np.array([[1.25, 2.0], [2.75, 2.0]])  # on the known edge of either unknown side
    robot = [1.9, 2.0]  # nearer the first: 0.65 m against 0.85 m
    params = PlannerParams()
    multi = MultiConfig()
    # the same unknown area (up to the map's edge) lies within reach of both
    g = expected_gain(L, wps, multi.gain_radius_m)
    assert g[0] == pytest.approx(g[1], rel=0.05) and g[0] > 1.0
    assert np.allclose(select_goal(L, robot, wps, params).goal, wps[0])
    alone = select_team_goal(L, robot, wps, params, multi)
    assert np.allclose(alone.goal, wps[0])  # utility: equal gains, the lower path cost
    claimed = select_team_goal(L, robot, wps, params, multi, claims_W=[[1.0, 2.0]])
    assert np.allclose(claimed.goal, wps[1])
    # a teammate nearer the first frontier than this robot has it too
    nearer = select_team_goal(L, robot, wps, params, multi, teammates_W=[[1.5, 2.0]])
    assert np.allclose(nearer.goal, wps[1])
    # ... but not when it is farther from it than this robot
    farther = select_team_goal(L, robot, wps, params, multi, teammates_W=[[2.6, 3.9]])
    assert np.allclose(farther.goal, wps[0])
    # one candidate only: the nearest untaken waypoint is it (a goal taken by a teammate
    # listed before pushes its waypoints behind all others, even with no discount at all)
    one = dataclasses.replace(params, n_candidates=1)
    flat = dataclasses.replace(multi, claim_discount=1.0, closer_discount=1.0)
    assert np.allclose(select_team_goal(L, robot, wps, one, flat).goal, wps[0])
    taken = select_team_goal(L, robot, wps, one, flat, taken_W=[[1.0, 2.2]])
    assert np.allclose(taken.goal, wps[1])
    everything = select_team_goal(L, robot, wps, one, flat, taken_W=[[1.0, 2.2], [2.9, 2.0]])
    assert np.allclose(everything.goal, wps[0])  # all taken: the nearest again


@pytest.mark.timeout(30)
def test_yielding_to_a_teammate_ahead_but_not_behind_or_far():
    path = np.array([[1.0, 0.0], [3.0, 0.0]])
    p = [0.0, 0.0]
    assert must_yield(p, path, [[0.8, 0.1]], 1.2, 0.7)  # just ahead
    assert not must_yield(p, path, [[-0.8, 0.0]], 1.2, 0.7)  # behind, off the path
    assert not must_yield(p, path, [[2.5, 0.0]], 1.2, 0.7)  # ahead but far
    assert not must_yield(p, path, np.zeros((0, 2)), 1.2, 0.7)
    assert not must_yield(p, np.zeros((0, 2)), [[0.5, 0.0]], 1.2, 0.7)  # standing: no path


@pytest.mark.timeout(30)
def test_no_yielding_while_the_two_draw_apart():
    """A column going the same way: neither the one behind (the leader goes away from it)
    nor, with the priorities swapped, the one ahead (its path leaves the other behind)
    yields; head on and across it does."""
    path = np.array([[1.0, 0.0], [3.0, 0.0]])
    p = [0.0, 0.0]
    ahead_going_on = [[1.0, 0.0]]  # heading +x, away from the robot
    assert must_yield(p, path, [[0.8, 0.0]], 1.2, 0.6)  # heading unknown: as before
    assert not must_yield(p, path, [[0.8, 0.0]], 1.2, 0.6, ahead_going_on)
    assert must_yield(p, path, [[0.8, 0.0]], 1.2, 0.6, [[-1.0, 0.0]])  # head on
    assert must_yield(p, path, [[0.8, 0.1]], 1.2, 0.6, [[0.0, -1.0]])  # across the path
    # the teammate behind, 0.5 m (within the clearance), coming after it: the robot's path
    # leaves it behind, no yielding; standing still on the path (no heading) ahead: yield
    assert not must_yield(p, path, [[-0.5, 0.0]], 1.2, 0.6, ahead_going_on)
    assert must_yield(p, path, [[0.5, 0.0]], 1.2, 0.6, [[0.0, 0.0]])
    # a claim's path ahead, resampled, and the heading it gives
    pts = path_ahead([0.0, 0.1], np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 3.0]]))
    assert np.allclose(pts[0], [0.0, 0.0]) and np.allclose(pts[-1], [1.0, 1.0])
    assert np.allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1), 0.25)
    assert np.allclose(heading_of([0.0, 0.1], pts), np.array([0.5, -0.1]) / np.hypot(0.5, 0.1))
    assert np.allclose(heading_of([0.0, 0.0], np.zeros((0, 2))), 0.0)


@pytest.mark.timeout(30)
def test_a_goal_claimed_by_a_teammate_listed_before_is_given_up():
    hit = goal_conflicts([2.0, 2.0], [[2.5, 3.0], [5.0, 2.0], [np.nan, np.nan]], 1.5)
    assert hit.tolist() == [True, False, False]


@pytest.mark.timeout(30)
def test_a_claim_carries_the_path_ahead_and_the_higher_teammate_its_heading():
    """Robot b hears a's claim (goal and the next 2 m of its path): a is listed before b, so
    b's higher row has a's position, its heading along the path, and its goal."""
    from hexdrake.sharing import SharingParams

    multi = MultiConfig()
    starts = {"a": [0.0, 0.0, 0.1], "b": [3.0, 0.0, 0.1]}
    ca = TeamComms("a", ["a", "b"], multi, SharingParams(), 0.075, 32, starts)
    cb = TeamComms("b", ["a", "b"], multi, SharingParams(), 0.075, 32, starts)
    sa, sb = ca.initial_state(), cb.initial_state()
    path = np.array([[0.0, 0.0], [0.0, 4.0]])
    out = ca.send(sa, 0.0, None, np.array([0.0, 0.0, 0.1]), np.array([0.0, 4.0]), path)
    assert cb.receive(sb, out, 0.05) == []
    row = cb.higher_now(sb, 0.1)
    assert row.shape == (1, 7)
    assert np.allclose(row[0, :3], [0.0, 0.0, 0.1])
    assert np.allclose(row[0, 3:5], [0.0, 1.0]) and np.allclose(row[0, 5:], [0.0, 4.0])
    assert ca.higher_now(sa, 0.1).shape == (0, 7)  # a yields to nobody


@pytest.mark.timeout(60)
def test_a_teammate_gets_the_tiles_mapped_far_behind_the_sender():
    """The sender mapped a cell at the origin and walked 20 m on. Its map updates carry the
    tiles of the window about it: with the operator's 18 m window (multi.share_window_m 18)
    the origin's tile never goes out again, and a teammate that missed it never gets it (on
    the full corridor one walked 14 m back to map it itself); with the team's default window
    (the whole world: team_share_window) it does."""
    from hexdrake.sharing import SharingParams
    from hexdrake.team.comms import team_share_window

    m = ElevationMap()
    res = m.params.resolution
    m.insert_fused(np.array([[0.5 * res, 0.5 * res, 0.1]]), np.array([1e-4]))
    starts = {"a": np.zeros(3), "b": np.array([1.0, 0.0, 0.0])}
    far = np.array([20.0, 0.0, 0.1])
    got = {}
    for w in (18.0, team_share_window(MultiConfig(), (0.0, 0.0, 24.0, 9.0), 0.6)):
        multi = MultiConfig(share_window_m=w)
        ca = TeamComms("a", ["a", "b"], multi, SharingParams(), res, m.params.tile_cells, starts)
        cb = TeamComms("b", ["a", "b"], multi, SharingParams(), res, m.params.tile_cells, starts)
        sa, sb = ca.initial_state(), cb.initial_state()
        tiles = cb.receive(sb, ca.send(sa, 0.0, m, far, np.array([21.0, 0.0])), 0.05)
        got[w] = {tuple(c) for r in tiles for c in r.q.coords.tolist()}
    assert team_share_window(MultiConfig(), (0.0, 0.0, 24.0, 9.0), 0.6) == 48.0
    assert team_share_window(MultiConfig(), (0.0, 0.0, 1000.0, 9.0), 0.6) == 512 * 0.6
    assert team_share_window(MultiConfig(share_window_m=18.0), (0.0, 0.0, 24.0, 9.0), 0.6) == 18
    with pytest.raises(ValueError, match="multi.share_window_m 310 m is more than 512 tiles"):
        team_share_window(MultiConfig(share_window_m=310.0), (0.0, 0.0, 24.0, 9.0), 0.6)
    assert got[18.0] == set() and got[48.0] == {(0, 0)}
    assert TeamComms("a", ["a"], MultiConfig(), SharingParams(window_m=30.0), res, 8,
                     window_m=None).sharing.window_m == 30.0  # fmt: skip


@pytest.mark.timeout(30)
def test_masking_removes_a_teammate_and_nothing_else():
    pts = np.array([[1.0, 1.0, 0.1], [1.2, 1.0, 0.3], [1.0, 1.0, 1.5], [2.0, 1.0, 0.1]])
    keep = mask_teammates(pts, [[1.05, 1.0, 0.12]], 0.35, 0.6)
    assert keep.tolist() == [False, False, True, True]
    assert mask_teammates(pts, np.zeros((0, 3)), 0.35, 0.6).all()


@pytest.mark.timeout(60)
def test_merging_fills_only_what_the_robot_does_not_know():
    own = ElevationMap()
    res = own.params.resolution
    a = np.array([[0.5 * res, 0.5 * res, 0.10]])  # cell (0, 0)
    own.insert_fused(a, np.array([1e-4]))
    other = ElevationMap()
    b = np.array([[0.5 * res, 0.5 * res, 0.30], [1.5 * res, 0.5 * res, 0.20]])  # (0, 0), (1, 0)
    other.insert_fused(b, np.array([1e-4, 1e-4]))
    other.mark_visited_cells([1], [0])
    coords, elev, var, cls, vis = other.read_tiles(0, 0, 1, 1)
    q = quantize(coords, elev, var, cls, vis, 0.005)
    assert merge_received(own, q, 0.005) == 1
    _, e2, _, _, v2 = own.read_tiles(0, 0, 1, 1)
    assert e2[0, 0, 0] == pytest.approx(0.10, abs=1e-6)  # its own measurement kept
    assert e2[0, 1, 0] == pytest.approx(0.20, abs=0.0025)  # filled, within the 5 mm quantum
    assert v2[0, 1, 0] == 1 and v2[0, 0, 0] == 0  # the teammate's visited mark copied
    assert merge_received(own, q, 0.005) == 0  # nothing new the second time


@pytest.mark.timeout(30)
def test_scenario_robots_and_the_documented_offsets():
    s = load_scenario_text("name: x\nrobot:\n  start: [2.0, 3.0, 1.5707963267948966]\n")
    rs = team_robots(s, 3)
    assert [r.name for r in rs] == ["robot", "robot2", "robot3"]
    # offsets [0.8, 0] and [1.6, 0] in the start's frame (ahead), yaw 90 deg: +y in the world
    assert np.allclose(rs[1].start, [2.0, 3.8, np.pi / 2])
    assert np.allclose(rs[2].start, [2.0, 4.6, np.pi / 2])
    assert team_robots(s)[0] is s.robot  # no robots: the one robot as before
    s2 = load_scenario_text(
        "name: x\nrobots:\n  - {name: a, start: [1, 1, 0]}\n  - {name: b, start: [2, 1, 0]}\n"
    )
    assert [r.name for r in team_robots(s2, 2)] == ["a", "b"]
    with pytest.raises(ValueError, match="lists 2 robots"):
        team_robots(s2, 3)
    one = robot_scenario(s2, s2.robots[1], 1)
    assert one.robot.name == "b" and one.sensors.tracking.seed == s2.sensors.tracking.seed + 100
    with pytest.raises(ScenarioError, match=r"robots\[1\].name' 'a' is given twice"):
        load_scenario_text("robots:\n  - {name: a}\n  - {name: a}\n")
    with pytest.raises(ScenarioError, match=r"robots\[0\].start"):
        load_scenario_text("robots:\n  - {name: a, start: [1, 2]}\n")
    with pytest.raises(ScenarioError, match="multi.coordination"):
        load_scenario_text("multi: {coordination: greedy}\n")
    with pytest.raises(ScenarioError, match="multi.link.loss"):
        load_scenario_text("multi: {link: {loss: 1.5}}\n")
    with pytest.raises(ScenarioError, match="multi.standing_wait_s"):
        load_scenario_text("multi: {standing_wait_s: -1}\n")
    assert load_scenario_text("multi: {standing_wait_s: 5}\n").multi.standing_wait_s == 5
    with pytest.raises(ScenarioError, match="multi.share_window_m"):
        load_scenario_text("multi: {share_window_m: 0}\n")


@pytest.mark.timeout(60)
def test_a_robot_that_hears_no_teammate_explores_as_one_robot():
    """claims with no teammate heard is the single robot's rule (the nearest frontier), not
    the utility: here the nearer frontier opens 0.15 m of unknown ground and the farther one
    all the rest, and the utility alone takes the farther one. With a teammate heard the
    utility is used."""
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator

    from hexdrake.mapping.layers import MapSnapshot
    from hexdrake.systems.team_exploration_system import TeamExplorationSystem

    L = _frontier_layers()
    cls = L.cell_class.copy()
    cls[:10] = CellClass.UNTRAVERSABLE  # known wall beyond a 0.2 m unknown strip on the left
    known = cls != CellClass.UNKNOWN
    L = DenseLayers(np.where(known, 0.0, np.nan), np.where(known, 1e-4, np.inf), cls,
                    np.zeros(cls.shape), np.zeros(2), 0.1)  # fmt: skip
    wps = np.array([[1.25, 2.0], [2.75, 2.0]])
    robot = [1.9, 2.0]
    assert np.allclose(select_goal(L, robot, wps, PlannerParams()).goal, wps[0])
    assert np.allclose(select_team_goal(L, robot, wps, PlannerParams(), MultiConfig()).goal,
                       wps[1])  # fmt: skip

    def goal(mates):
        ex = TeamExplorationSystem(PlannerParams())
        ctx = ex.CreateDefaultContext()
        ex.GetInputPort("map").FixValue(ctx, MapSnapshot(L, wps, 0.0))
        ex.GetInputPort("pose_estimate").FixValue(ctx, RigidTransform([*robot, 0.0]))
        ex.GetInputPort("teammates").FixValue(ctx, mates)
        ex.GetInputPort("claims").FixValue(ctx, np.zeros((0, 2)))
        ex.GetInputPort("higher").FixValue(ctx, np.zeros((0, 7)))
        Simulator(ex, ctx).AdvanceTo(0.1)
        return ex.GetOutputPort("goal").Eval(ctx)

    assert np.allclose(goal(np.zeros((0, 4))), wps[0])  # alone: the nearest
    assert np.allclose(goal(np.array([[2.0, 0.5, 0.1, 1.0]])), wps[1])  # a teammate: utility


@pytest.mark.timeout(60)
def test_the_robot_listed_later_gives_up_a_goal_a_teammate_claims():
    """Through the explorer system's ports: alone the robot goes to the nearer frontier; once
    a teammate listed before it claims that one, it chooses again at once (not at the next
    periodic replan, 8 s on) and takes the other; the same claim does not make it choose again."""
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator

    from hexdrake.mapping.layers import MapSnapshot
    from hexdrake.systems.team_exploration_system import TeamExplorationSystem

    wps = np.array([[1.25, 2.0], [2.75, 2.0]])
    ex = TeamExplorationSystem(PlannerParams())
    ctx = ex.CreateDefaultContext()
    sim = Simulator(ex, ctx)
    ex.GetInputPort("map").FixValue(ctx, MapSnapshot(_frontier_layers(), wps, 0.0))
    ex.GetInputPort("pose_estimate").FixValue(ctx, RigidTransform([1.9, 2.0, 0.0]))
    ex.GetInputPort("teammates").FixValue(ctx, np.zeros((0, 4)))
    ex.GetInputPort("claims").FixValue(ctx, np.zeros((0, 2)))
    ex.GetInputPort("higher").FixValue(ctx, np.zeros((0, 7)))
    sim.AdvanceTo(0.1)
    assert np.allclose(ex.GetOutputPort("goal").Eval(ctx), wps[0])
    mate = [2.0, 3.6, 0.1]  # in the known band, as near to either frontier
    ex.GetInputPort("teammates").FixValue(ctx, np.array([[*mate, 1.0]]))
    ex.GetInputPort("claims").FixValue(ctx, np.array([[1.3, 2.1]]))
    ex.GetInputPort("higher").FixValue(ctx, np.array([[*mate, 0.0, -1.0, 1.3, 2.1]]))
    sim.AdvanceTo(0.3)
    assert np.allclose(ex.GetOutputPort("goal").Eval(ctx), wps[1])
    assert ex.exploration_state(ctx).conflicts == 1
    sim.AdvanceTo(1.3)
    assert ex.exploration_state(ctx).conflicts == 1
    assert np.allclose(ex.GetOutputPort("goal").Eval(ctx), wps[1])
    # the memory of that claim is the context's: a fresh context of the same system gives the
    # goal up again
    ctx2 = ex.CreateDefaultContext()
    for name in ("map", "pose_estimate", "teammates", "claims", "higher"):
        ex.GetInputPort(name).FixValue(ctx2, ex.GetInputPort(name).Eval(ctx))
    sim2 = Simulator(ex, ctx2)
    sim2.AdvanceTo(0.3)
    assert ex.exploration_state(ctx2).conflicts == 1
    assert np.allclose(ex.GetOutputPort("goal").Eval(ctx2), wps[1])


@pytest.mark.timeout(30)
def test_the_direction_of_travel_is_along_the_path_ahead_not_its_stale_start():
    """A path starts where the robot stood when it was planned; 6 cm on (it drifted, or
    walked), its first vertex lies behind the robot. The robot going +x along it neither
    yields to a teammate 0.8 m behind it nor holds for one 0.5 m behind: it leaves them behind
    (taking the first vertex 5 cm away for its heading, it held for both, at the corridor's
    start, 30 s of three robots' first minute). Ahead, it still yields and holds."""
    from hexdrake.team.coordination import in_front

    p = [0.0, 0.0]
    path = np.array([[-0.06, 0.0], [0.3, 0.0], [1.0, 0.0], [2.0, 0.0]])
    assert not must_yield(p, path, [[-0.8, 0.05]], 1.2, 0.7)
    assert not must_yield(p, path, [[-0.8, 0.05]], 1.2, 0.7, [[0.13, -0.99]])
    assert not in_front(p, path, [[-0.5, 0.0]], 0.7)
    assert must_yield(p, path, [[0.8, 0.05]], 1.2, 0.7)
    assert in_front(p, path, [[0.5, 0.0]], 0.7)
    # the robot past a vertex: the direction from there on (here: turned to +y)
    bend = np.array([[-1.0, 0.0], [0.0, 0.0], [0.02, 0.3], [0.0, 1.0]])
    assert in_front([0.01, 0.05], bend, [[0.0, 0.6]], 0.7)
    assert not in_front([0.01, 0.05], bend, [[-0.6, 0.0]], 0.7)


def _dead_end_corridor():
    """6 x 2 m at 0.1 m: a 1.2 m wide corridor (y in [0.4, 1.6)) known and traversable for x
    in [0, 5.5), unknown beyond (its frontier)."""
    shape = (60, 20)
    cls = np.full(shape, CellClass.UNTRAVERSABLE, dtype=np.uint8)
    cls[:55, 4:16] = CellClass.TRAVERSABLE
    cls[55:, 4:16] = CellClass.UNKNOWN
    known = cls != CellClass.UNKNOWN
    elev = np.where(known, 0.0, np.nan)
    var = np.where(known, 1e-4, np.inf)
    return DenseLayers(elev, var, cls, np.zeros(shape), np.zeros(2), 0.1)


@pytest.mark.timeout(60)
def test_a_teammate_standing_in_the_only_way_out_is_waited_for_then_done():
    """The robot's only frontier lies beyond a teammate that stands with no goal in a
    corridor too narrow to pass it (its footprint's keep-out fills the width). Before, the
    robot was done after done_confirm_s (2 s) and stayed done after the teammate went on (on
    the full corridor: one robot of three out of the mission at 68 s). Now it waits
    multi.standing_wait_s, and goes the moment the teammate is out of the way; a teammate
    that stays is waited for that long and no longer."""
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator

    from hexdrake.mapping.layers import MapSnapshot
    from hexdrake.planning import ExplorationMode
    from hexdrake.systems.team_exploration_system import TeamExplorationSystem

    wps = np.array([[5.45, 1.0]])
    mate = np.array([[2.5, 1.0, 0.1, 0.0]])  # standing: its last claim has no goal

    def run(wait_s):
        ex = TeamExplorationSystem(PlannerParams(), multi=MultiConfig(standing_wait_s=wait_s))
        ctx = ex.CreateDefaultContext()
        ex.GetInputPort("map").FixValue(ctx, MapSnapshot(_dead_end_corridor(), wps, 0.0))
        ex.GetInputPort("pose_estimate").FixValue(ctx, RigidTransform([0.8, 1.0, 0.0]))
        ex.GetInputPort("teammates").FixValue(ctx, mate)
        ex.GetInputPort("claims").FixValue(ctx, np.zeros((0, 2)))
        ex.GetInputPort("higher").FixValue(ctx, np.zeros((0, 7)))
        return ex, ctx, Simulator(ex, ctx)

    ex, ctx, sim = run(5.0)
    sim.AdvanceTo(4.0)  # past done_confirm_s
    st = ex.exploration_state(ctx)
    assert st.mode == ExplorationMode.SELECTING and st.goal is None
    assert st.event == "teammate standing in the way"
    sim.AdvanceTo(5.5)  # the wait over: done
    assert ex.exploration_state(ctx).mode == ExplorationMode.DONE

    ex, ctx, sim = run(60.0)
    sim.AdvanceTo(10.0)
    assert ex.exploration_state(ctx).mode == ExplorationMode.SELECTING
    ex.GetInputPort("teammates").FixValue(ctx, np.zeros((0, 4)))  # it went on
    sim.AdvanceTo(11.0)
    st = ex.exploration_state(ctx)
    assert st.mode == ExplorationMode.FOLLOWING and np.allclose(st.goal, wps[0])


@pytest.mark.timeout(30)
def test_giving_way_moves_off_the_teammate_s_line_of_travel():
    """In a corridor (free for y in [0.6, 2.0)), a teammate coming along y = 1.6 heading +x:
    the robot at y = 1.0 steps towards the lower wall, off its line, not into the middle."""
    from hexdrake.team.coordination import give_way_spot

    shape = (80, 26)
    cls = np.full(shape, CellClass.UNTRAVERSABLE, dtype=np.uint8)
    cls[:, 6:20] = CellClass.TRAVERSABLE
    y = (np.arange(shape[1]) + 0.5) * 0.1
    cost = np.tile(1.0 / np.maximum(np.minimum(y - 0.6, 2.0 - y), 0.05), (shape[0], 1))
    L = DenseLayers(np.zeros(shape), np.full(shape, 1e-4), cls, cost, np.zeros(2), 0.1)
    p, q = np.array([3.6, 1.0]), np.array([3.0, 1.6])
    spot = give_way_spot(L, p, q, [q], 0.25, [1.0, 0.0])
    assert spot is not None and spot[1] < p[1] - 0.2  # towards the wall it is nearer
    assert abs(spot[1] - 1.6) > abs(p[1] - 1.6)  # farther from the teammate's line
    # without a heading the old rule: the cell farthest from obstacles, across the line
    # between the two
    old = give_way_spot(L, p, q, [q], 0.25)
    assert old is not None


@pytest.mark.timeout(60)
def test_the_robot_holds_while_a_teammate_listed_before_is_not_registered():
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator

    from hexdrake.mapping.layers import MapSnapshot
    from hexdrake.systems.team_exploration_system import TeamExplorationSystem

    multi = MultiConfig(known_start_poses=False, register_wait_s=1.0)
    ex = TeamExplorationSystem(PlannerParams(), multi=multi)
    ctx = ex.CreateDefaultContext()
    sim = Simulator(ex, ctx)
    wps = np.array([[1.25, 2.0], [2.75, 2.0]])
    ex.GetInputPort("map").FixValue(ctx, MapSnapshot(_frontier_layers(), wps, 0.0))
    ex.GetInputPort("pose_estimate").FixValue(ctx, RigidTransform([1.9, 2.0, 0.0]))
    ex.GetInputPort("frames_pending").FixValue(ctx, [1.0])
    sim.AdvanceTo(0.5)
    assert len(ex.GetOutputPort("path").Eval(ctx)) == 0  # holds: a teammate not found yet
    ex.GetInputPort("frames_pending").FixValue(ctx, [0.0])
    sim.AdvanceTo(0.7)
    assert len(ex.GetOutputPort("path").Eval(ctx)) >= 2  # found: goes
    ex.GetInputPort("frames_pending").FixValue(ctx, [1.0])
    sim.AdvanceTo(1.5)  # past register_wait_s: explores, teammate or not
    assert len(ex.GetOutputPort("path").Eval(ctx)) >= 2
