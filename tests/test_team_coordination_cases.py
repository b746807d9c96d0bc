"""hexdrake.team.coordination on hand-built cases whose answers are counted or drawn by hand:
the expected new area (Burgard's utility's gain) cell by cell, the distance to a polyline
against dense sampling, the 45-degree rule of yielding with several teammates, standing still
in front, and where a robot steps aside (through a wall, next to a third teammate, in a narrow
corridor, on the teammate's line, the tie between the two sides). Written against the survivors
of a mutation run (tests/mutation/run.py coordination, docs/testing.md)."""

import numpy as np
import pytest

from hexdrake.mapping.layers import CellClass, DenseLayers
from hexdrake.team.coordination import (
    _segment_distance,
    expected_gain,
    give_way_spot,
    in_front,
    must_yield,
)

RES = 0.1
T, U, X = CellClass.TRAVERSABLE, CellClass.UNTRAVERSABLE, CellClass.UNKNOWN


def layers(cls, cost=None, origin=(0.0, 0.0)) -> DenseLayers:
    cls = np.asarray(cls, dtype=np.uint8)
    cost = np.zeros(cls.shape) if cost is None else np.asarray(cost, dtype=float)
    return DenseLayers(np.zeros(cls.shape), np.full(cls.shape, 1e-4), cls, cost,
                       np.asarray(origin, float), RES)  # fmt: skip


def centre(i, j):
    return np.array([(i + 0.5) * RES, (j + 0.5) * RES])


@pytest.mark.timeout(30)
def test_expected_gain_counts_the_unknown_cells_within_the_radius_inclusive():
    """A 9 x 9 grid, all known but a plus of five unknown cells around (4, 4) and one unknown
    cell two away: a goal at the centre of (4, 4) with radius exactly 2 cells sees the plus and
    the cell two away (at exactly the radius); radius 1.9 cells only the plus."""
    cls = np.full((9, 9), T, dtype=np.uint8)
    for ij in [(4, 4), (3, 4), (5, 4), (4, 3), (4, 5), (4, 6)]:
        cls[ij] = X
    L = layers(cls)
    g = centre(4, 4)
    a = RES * RES
    assert expected_gain(L, [g], 2 * RES) == pytest.approx([6 * a])
    assert expected_gain(L, [g], 1.9 * RES) == pytest.approx([5 * a])
    # a claim at (4, 6) discounts the cells within the radius of it: (4, 6) and (4, 4) at
    # exactly 2 cells, (4, 5); the other three count whole
    got = expected_gain(L, [g], 2 * RES, claims_W=[centre(4, 6)], discount=0.25)
    assert got == pytest.approx([(3 + 3 * 0.25) * a])
    # a goal off the grid: nothing to see, no crash
    assert expected_gain(L, [[-5.0, -5.0]], 2 * RES) == pytest.approx([0.0])


@pytest.mark.timeout(30)
def test_segment_distance_is_the_distance_to_the_polyline_by_dense_sampling():
    rng = np.random.default_rng(3)
    for _ in range(20):
        poly = rng.uniform(-2, 2, (rng.integers(2, 6), 2))
        q = rng.uniform(-3, 3, 2)
        s = np.linspace(0, 1, 20001)[:, None]
        dense = np.vstack([a + s * (b - a) for a, b in zip(poly[:-1], poly[1:], strict=True)])
        assert _segment_distance(poly, q) == pytest.approx(
            np.min(np.linalg.norm(dense - q, axis=1)), abs=1e-3
        )
    assert _segment_distance(np.array([[1.0, 2.0]]), np.array([4.0, 6.0])) == pytest.approx(5.0)


@pytest.mark.timeout(30)
def test_yielding_in_the_45_degree_cone_ahead_with_several_teammates():
    """The robot at the origin heads +x (path to (3, 0)); clearance 0.2 m keeps the path rule
    out, so only the cone rule decides: a teammate 0.6 m away at 40 deg is in the cone (yield),
    at 50 deg it is not; given as the second of two teammates with headings (the first far
    away), the same."""
    path = np.array([[0.0, 0.0], [3.0, 0.0]])
    p = [0.0, 0.0]

    def at(deg, r=0.6):
        return [r * np.cos(np.radians(deg)), r * np.sin(np.radians(deg))]

    assert must_yield(p, path, [at(40)], 1.0, 0.2)
    assert not must_yield(p, path, [at(50)], 1.0, 0.2)
    far = [5.0, 5.0]
    still = [[0.0, 0.0], [0.0, 0.0]]
    assert must_yield(p, path, [far, at(40)], 1.0, 0.2, still)
    assert not must_yield(p, path, [far, at(50)], 1.0, 0.2, still)
    # 1.5 m away (dist > 1: the cone compares cos 45 * dist * |ahead|): 40 deg in, 50 out
    assert must_yield(p, path, [at(40, 1.5)], 2.0, 0.2)
    assert not must_yield(p, path, [at(50, 1.5)], 2.0, 0.2)


@pytest.mark.timeout(30)
def test_nothing_is_in_front_of_a_robot_at_its_path_s_end():
    """A robot on its path's last vertex has no direction of travel: a teammate beside it is
    not in front (it is not driving into it); 0.5 m along a path it is."""
    q = [[0.3, 0.0]]
    assert not in_front([1.0, 0.0], np.array([[0.0, 0.0], [1.0, 0.0]]), [[1.3, 0.0]], 0.6)
    assert in_front([0.0, 0.0], np.array([[0.0, 0.0], [1.0, 0.0]]), q, 0.6)


def _open(n=40):
    return np.full((n, n), T, dtype=np.uint8)


@pytest.mark.timeout(30)
def test_a_spot_behind_a_wall_or_beside_a_third_teammate_is_not_taken():
    """The robot at (2.05, 2.05), the teammate 1.5 m ahead in +x (no heading). Across the line
    one side (+y) has a wall 0.2-0.25 m away (the spots beyond it are free but the straight way
    to them crosses it); the other side (-y) is free but a third teammate stands at 0.6 m on it
    (every spot there within two footprints and 0.1 m of it). So the robot steps back, away
    from the teammate (-x), not across the wall nor next to the third one."""
    cls = _open()
    cls[:, 22] = U  # cells with centre y = 2.25: 0.2 m on the +y side of the robot
    L = layers(cls)
    p = centre(20, 20)
    q = p + [1.5, 0.0]
    third = p + [0.0, -0.6]
    spot = give_way_spot(L, p, q, [q, third], 0.15)
    assert spot is not None
    assert spot[0] < p[0] - 0.25 and abs(spot[1] - p[1]) < 1e-9


@pytest.mark.timeout(30)
def test_in_a_narrow_corridor_the_nearest_spot_across_the_line_of_travel():
    """A corridor free for y in [1.5, 2.4) (cells 15-23), the robot at y 2.05, a teammate
    coming along y = 1.55 heading +x: the robot's side of its line is +y, and the only room is
    0.3 m up (y 2.35; 0.45 is in the wall; a block ahead on that side, x >= 2.2, takes the
    diagonal spots): the spot is straight up 0.3 m."""
    cls = np.full((40, 40), U, dtype=np.uint8)
    cls[:, 15:24] = T
    cls[22:, 22:24] = U
    L = layers(cls)
    p = centre(20, 20)
    q = np.array([1.0, 1.55])
    spot = give_way_spot(L, p, q, [q], 0.1, [1.0, 0.0])
    assert spot == pytest.approx(p + [0.0, 0.3])


@pytest.mark.timeout(30)
def test_with_a_heading_the_robot_keeps_its_side_of_the_line_and_goes_farthest_from_it():
    """A teammate coming along y = 1.85 heading +x; the robot at y = 2.05, 0.2 m on its +y
    side. +y has room up to y 2.4 (a wall beyond), -y is open. The robot takes its own side
    (y 2.35, the farthest that fits: 0.45 up is in the wall), not the other side (y 1.15 would
    be farther from the line but across it). With the robot exactly on the line both sides
    are tried and the open one (-y) gives the farthest spot. On open ground on the line, the
    two sides' 0.9 m spots are equally far from the line: the distance cost (its 1 %) decides,
    here lower on +y (cost = 39 - j + 2 i)."""
    cls = _open()
    cls[:, 24:] = U
    i, j = np.mgrid[0:40, 0:40]
    cost = (39.0 - j) + 2.0 * i
    L = layers(cls, cost)
    p = centre(20, 20)
    q = np.array([1.0, 1.85])
    spot = give_way_spot(L, p, q, [q], 0.1, [1.0, 0.0])
    assert spot == pytest.approx(p + [0.0, 0.3])
    on_line = np.array([1.0, p[1]])
    spot = give_way_spot(L, p, on_line, [on_line], 0.1, [1.0, 0.0])
    assert spot == pytest.approx(p + [0.0, -0.9])
    L = layers(_open(), cost)
    spot = give_way_spot(L, p, on_line, [on_line], 0.1, [1.0, 0.0])
    assert spot == pytest.approx(p + [0.0, 0.9])


@pytest.mark.timeout(30)
def test_without_a_heading_the_side_spots_come_before_the_way_back():
    """Open ground, the distance cost lowest behind the robot (-x) and equal across: a side
    spot is taken (the way back only when neither side has room), the farthest one (0.9 m: the
    same cost, farther), and of the two sides the first, to the left of the direction from the
    teammate to the robot (a tie goes to the first found). With the teammate on the robot
    itself the direction is +x, so the left is +y."""
    cls = _open()
    cost = np.tile(np.arange(40, dtype=float)[:, None], (1, 40))  # grows with x (i) only
    L = layers(cls, cost)
    p = centre(20, 20)
    q = p + [1.5, 0.0]  # the teammate ahead in +x: from it to the robot is -x, left is -y
    spot = give_way_spot(L, p, q, [q], 0.1)
    assert spot == pytest.approx(p + [0.0, -0.9])
    spot = give_way_spot(L, p, p.copy(), [p.copy()], 0.0)
    assert spot == pytest.approx(p + [0.0, 0.9])


@pytest.mark.timeout(30)
@pytest.mark.parametrize("room, wall_j", [(0.3, 17), (0.75, 13), (0.9, 11)])
def test_with_its_own_side_blocked_the_robot_crosses_the_line_as_far_as_there_is_room(room, wall_j):
    """A teammate coming along y = 1.85 heading +x, the robot at y = 2.08 (off the cell
    centres, so no spot lies on a cell edge) on its +y side with a wall right beside it
    (y >= 2.1): its own side has no spot, so it crosses the teammate's line to the -y side, as
    far as the room there allows (the farthest from the line): the walls below y 1.7 / 1.3 /
    1.1 leave 0.3, 0.75 or 0.9 m."""
    cls = _open()
    cls[:, 21:] = U
    cls[:, :wall_j] = U
    L = layers(cls)
    p = np.array([2.05, 2.08])
    q = np.array([1.0, 1.85])
    spot = give_way_spot(L, p, q, [q], 0.1, [1.0, 0.0])
    assert spot == pytest.approx(p + [0.0, -room])


@pytest.mark.timeout(30)
def test_in_a_one_cell_corridor_a_robot_on_the_line_backs_off_as_far_as_it_can():
    """A corridor one cell wide along x (y 2.0-2.1) closed at x 1.5: the teammate comes head on
    from +x along the robot's own line, no side has room, and backing off -x has 0.45 m (0.6
    is in the wall); the distance cost (lower farther back) picks the 0.45 m spot."""
    cls = np.full((40, 40), U, dtype=np.uint8)
    cls[15:, 20] = T
    i, _ = np.mgrid[0:40, 0:40]
    L = layers(cls, i.astype(float))
    p = centre(20, 20)
    q = p + [1.0, 0.0]
    spot = give_way_spot(L, p, q, [q], 0.1, [-1.0, 0.0])
    assert spot == pytest.approx(p + [-0.45, 0.0])


@pytest.mark.timeout(30)
def test_with_teammates_marks_their_discs_but_the_robot_s_own_cells():
    """with_teammates: the known cells within 0.3 m of a teammate UNTRAVERSABLE (unknown ones
    stay unknown), one in the grid's corner cell included; with the robot (given as x, y, yaw)
    0.5 m away and no free radius every marked cell is marked, with free_radius 0.35 the ones
    within 0.35 m of the robot are left."""
    from hexdrake.mapping.layers import MapSnapshot
    from hexdrake.team.coordination import with_teammates

    cls = _open()
    cls[22, 20] = X  # 0.2 m from the teammate: inside its disc, stays unknown
    snap = MapSnapshot(layers(cls))
    q, corner = centre(20, 20), centre(0, 0)
    robot = np.r_[centre(20, 25), 1.2]  # 0.5 m in +y, with a yaw
    ii, jj = np.mgrid[0:40, 0:40]
    xy = np.stack([(ii + 0.5) * RES, (jj + 0.5) * RES], -1)
    disc = (np.linalg.norm(xy - q, axis=-1) <= 0.3) | (np.linalg.norm(xy - corner, axis=-1) <= 0.3)
    expect = np.where(disc, U, T).astype(np.uint8)
    expect[22, 20] = X
    got = with_teammates(snap, [q, corner], 0.3, free_W=robot).layers.cell_class
    assert np.array_equal(got, expect)
    mine = np.linalg.norm(xy - robot[:2], axis=-1) <= 0.35
    assert (disc & mine).sum() > 0
    expect2 = expect.copy()
    expect2[disc & mine & (cls != X)] = T
    got = with_teammates(snap, [q, corner], 0.3, free_W=robot, free_radius=0.35)
    assert np.array_equal(got.layers.cell_class, expect2)
    assert np.array_equal(snap.layers.cell_class, cls)  # a copy: the snapshot is unchanged


@pytest.mark.timeout(30)
def test_yielding_at_the_clearance_exactly_and_with_no_way_ahead():
    """A teammate listed before, 0.25 m beside the path (at 51 deg: outside the 45 deg cone,
    not going away): yield at clearance 0.25 (inclusive), not at 0.24. A robot at its path's
    end (no direction of travel) yields to one standing within the clearance."""
    path = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [3.0, 0.0]])
    assert must_yield([0.0, 0.0], path, [[0.2, 0.25]], 1.0, 0.25)
    assert not must_yield([0.0, 0.0], path, [[0.2, 0.25]], 1.0, 0.24)
    end = np.array([[0.0, 0.0], [1.0, 0.0]])
    assert must_yield([1.0, 0.0], end, [[1.1, 0.1]], 1.0, 0.2)


@pytest.mark.timeout(30)
def test_the_first_leg_the_cone_and_a_one_vertex_path():
    """_first_leg: the first vertex more than 0.25 m away after the nearest (one at exactly
    0.25 m is not past the lead), from the robot wherever it stands; in_front on a one-vertex
    path ahead, and at exactly the half angle (inclusive); no yielding to a teammate beyond the
    clearance when the robot has no direction of travel."""
    from hexdrake.team.coordination import _first_leg

    path = np.array([[0.0, 0.0], [0.25, 0.0], [0.25, 1.0]])
    assert _first_leg(np.zeros(2), path) == pytest.approx([0.25, 1.0])
    p = np.array([1.0, 2.0])
    assert _first_leg(p, path + p) == pytest.approx([0.25, 1.0])
    assert in_front([0.0, 0.0], np.array([[1.0, 0.0]]), [[0.3, 0.0]], 0.6)
    assert in_front([0.0, 0.0], np.array([[1.0, 0.0]]), [[0.5, 0.0]], 0.6, half_angle=0.0)
    end = np.array([[0.0, 0.0], [1.0, 0.0]])
    assert not must_yield([1.0, 0.0], end, [[1.5, 0.0]], 1.0, 0.2)


@pytest.mark.timeout(30)
def test_without_a_heading_backing_off_room_cost_and_teammates_decide():
    """No heading. In a one-cell corridor along x closed at x 1.4 the robot backs off the full
    0.6 m. On open ground with the teammate at 45 deg the spot is across the line between
    them, first side (left of the direction from the teammate to the robot), 0.9 m. A cost
    growing 0.1 a cell away from the robot's row makes the near 0.3 m spot the best (room
    first, distance only a tie-break). A third teammate 0.45 m from the first-side 0.9 m spot
    (two 0.15 m footprints and 0.1 m: 0.4) leaves it allowed."""
    cls = np.full((40, 40), U, dtype=np.uint8)
    cls[14:, 20] = T
    L = layers(cls)
    p = centre(20, 20)
    q = p + [1.0, 0.0]
    assert give_way_spot(L, p, q, [q], 0.1) == pytest.approx(p + [-0.6, 0.0])
    L = layers(_open())
    q = p + 1.5 * np.array([0.6, 0.8])
    side = np.array([0.8, -0.6])  # u = (p - q) / |p - q| = (-0.6, -0.8); left of u
    assert give_way_spot(L, p, q, [q], 0.1) == pytest.approx(p + 0.9 * side)
    _, j = np.mgrid[0:40, 0:40]
    L = layers(_open(), 0.1 * np.abs(j - 20.0))
    q = p + [1.5, 0.0]
    assert give_way_spot(L, p, q, [q], 0.1) == pytest.approx(p + [0.0, -0.3])
    L = layers(_open())
    third = p + [0.45, -0.9]
    assert give_way_spot(L, p, q, [q, third], 0.15) == pytest.approx(p + [0.0, -0.9])


@pytest.mark.timeout(30)
def test_select_team_goal_runs_at_most_max_goal_attempts_a_stars():
    """The nearest waypoint lies in a pocket walled off all round (A* fails: no path), the
    next one on open ground: with one attempt allowed there is no goal, with two the open one;
    the pocket's failure is reported either way."""
    import dataclasses

    from hexdrake.planning.params import PlannerParams
    from hexdrake.team.coordination import select_team_goal
    from hexdrake.team.params import MultiConfig

    cls = _open()
    cls[24:31, 14:21] = U
    cls[26:29, 16:19] = T  # the pocket: 3 x 3 free cells inside a 2-cell wall
    L = layers(cls, np.zeros((40, 40)))
    robot = centre(20, 10)
    pocket, open_ = centre(27, 17), centre(10, 30)
    params = PlannerParams()
    one = dataclasses.replace(params, max_goal_attempts=1)
    failures = []
    assert select_team_goal(L, robot, [pocket, open_], one, MultiConfig(),
                            failures=failures) is None  # fmt: skip
    assert len(failures) == 1 and np.allclose(failures[0][0], pocket)
    two = dataclasses.replace(params, max_goal_attempts=2)
    failures = []
    got = select_team_goal(L, robot, [pocket, open_], two, MultiConfig(), failures=failures)
    assert got is not None and np.allclose(got.goal, open_)
    assert len(failures) == 1 and np.allclose(failures[0][0], pocket)


@pytest.mark.timeout(30)
def test_more_hand_built_cases_of_the_yield_and_front_rules():
    """The utility's closer discount only for a teammate strictly nearer (a tie keeps the
    gain); a goal conflict at exactly the radius; _first_leg's fallbacks (the first far vertex,
    not the last; the last when none is far; none within 5 cm); in_front from a robot off the
    origin; yielding: a teammate behind at 110 deg within the clearance is yielded to (the
    robot's way does not leave it behind), one behind that it leaves is not but the next one in
    the way still is, and the cone on a path shorter than 1 m."""
    from hexdrake.team.coordination import _first_leg, goal_conflicts, utilities
    from hexdrake.team.params import MultiConfig

    m = MultiConfig()
    u = utilities([1.0], [0.0], [[1.0, 0.0]], [0.0, 0.0], [[2.0, 0.0]], m)
    assert u == pytest.approx([1.0])
    u = utilities([1.0], [0.0], [[1.0, 0.0]], [0.0, 0.0], [[1.9, 0.0]], m)
    assert u == pytest.approx([m.closer_discount])
    assert goal_conflicts([0.0, 0.0], [[1.5, 0.0]], 1.5).tolist() == [True]
    z = np.zeros(2)
    assert _first_leg(z, np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])) == pytest.approx([1, 0])
    assert _first_leg(z, np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]])) == pytest.approx([0.2, 0])
    assert _first_leg(z, np.array([[0.0, 0.0], [0.04, 0.0]])) == pytest.approx([0.0, 0.0])
    p = np.array([1.0, 2.0])
    assert in_front(p, np.array([p, p + [1.0, 0.0]]), [p + [0.3, 0.0]], 0.6)
    assert not in_front(p, np.array([p, p + [1.0, 0.0]]), [p + [-0.3, 0.0]], 0.6)
    path = np.array([[0.0, 0.0], [3.0, 0.0]])
    a110 = [0.3 * np.cos(np.radians(110)), 0.3 * np.sin(np.radians(110))]
    assert must_yield([0.0, 0.0], path, [a110], 1.0, 0.35)
    behind, ahead = [-0.5, 0.0], [0.5, 0.0]
    assert not must_yield([0.0, 0.0], path, [behind], 1.0, 0.6)
    assert must_yield([0.0, 0.0], path, [behind, ahead], 1.0, 0.6)
    short = np.array([[0.0, 0.0], [0.5, 0.0]])
    a40 = [0.6 * np.cos(np.radians(40)), 0.6 * np.sin(np.radians(40))]
    assert must_yield([0.0, 0.0], short, [a40], 1.0, 0.2)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("blocked_from, d", [(23, 0.3), (24, 0.45)])
def test_the_diagonal_spot_as_far_as_it_fits(blocked_from, d):
    """Straight up blocked (x 2.0-2.2, y >= 2.3) and everything beyond x, y >= 2.3 (2.4): the
    diagonal spot ahead on the robot's side at 0.3 (0.45) m."""
    cls = _open()
    cls[20:22, 23:] = U
    cls[blocked_from:, blocked_from:] = U
    L = layers(cls)
    p = centre(20, 20)
    q = np.array([1.0, 1.85])
    spot = give_way_spot(L, p, q, [q], 0.1, [1.0, 0.0])
    assert spot == pytest.approx(p + d * np.array([1.0, 1.0]) / np.sqrt(2))


@pytest.mark.timeout(30)
def test_a_diagonal_heading_and_the_second_side():
    """A teammate heading (0.6, 0.8) passes 0.2 m to the robot's right: the robot steps 0.9 m
    along the left normal (-0.8, 0.6) of its line, the farthest on its own side. Without a
    heading, the first side (-y for a teammate in +x) walled off: the other side, 0.9 m."""
    L = layers(_open())
    p = centre(20, 20)
    h = np.array([0.6, 0.8])
    left = np.array([-0.8, 0.6])
    q = p - h - 0.2 * left
    assert give_way_spot(L, p, q, [q], 0.1, h) == pytest.approx(p + 0.9 * left)
    cls = _open()
    cls[:, :20] = U
    L = layers(cls)
    q = p + [1.5, 0.0]
    assert give_way_spot(L, p, q, [q], 0.1) == pytest.approx(p + [0.0, 0.9])
