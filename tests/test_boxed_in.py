"""A robot boxed in by its own map (issue 12: the tracked robot on a rubble mound whose top its
map came to call untraversable): the explorer escapes over the margin, never onto an
untraversable cell, counts the failure as its start's (no waypoint blacklisted, exploration not
done), and with no way out asks for clearing instead of declaring the exploration done. Hand-built
maps at the tracked robot's 15 cm cells, grown by its 0.35 m footprint."""

import numpy as np
import pytest

from hexdrake.mapping.layers import CellClass, DenseLayers, MapSnapshot
from hexdrake.mapping.traversability import grown_mask, squared_distance
from hexdrake.planning import PlannerParams
from hexdrake.planning.enterable import enterable_codes
from hexdrake.planning.exploration import (
    ExplorationMode,
    Explorer,
    _margin_freed,
    boxed_in,
    escape_path,
)
from hexdrake.planning.smoothing import path_is_valid

RES = 0.15
T, U, G = CellClass.TRAVERSABLE, CellClass.UNTRAVERSABLE, CellClass.GROWN
ROBOT, WAYPOINT = (12, 8), (12, 20)


def mound_map(gap: bool) -> np.ndarray:
    """24 x 24 cells of open floor; a ring of untraversable cells of radius 2.5 cells around
    the robot's cell (the top of a mound seen anew), open over 60 deg towards +i when `gap`;
    every cell within 0.35 m of it grown. The robot's cell is GROWN and so is every cell of the
    gap: no plan leaves the margin, though the robot's centre may cross it between the
    obstacles."""
    i, j = np.indices((24, 24))
    r = np.hypot(i - ROBOT[0], j - ROBOT[1])
    untrav = np.abs(r - 2.5) <= 0.5
    if gap:
        untrav &= ~(np.abs(np.degrees(np.arctan2(j - ROBOT[1], i - ROBOT[0]))) < 30)
    cls = np.full((24, 24), T, dtype=np.uint8)
    cls[grown_mask(np.ones((24, 24), bool), untrav, 0.35 / RES)] = G
    cls[untrav] = U
    return cls


def layers_of(cls) -> DenseLayers:
    z = np.zeros(cls.shape)
    return DenseLayers(z, z, np.asarray(cls, np.uint8), z, np.zeros(2), RES)


def at(L: DenseLayers, ij) -> np.ndarray:
    return L.index_to_world(np.array(ij))


@pytest.mark.timeout(30)
def test_the_hand_built_mound_boxes_the_robot_in():
    cls = mound_map(gap=True)
    L = layers_of(cls)
    assert cls[ROBOT] == G
    i0 = ROBOT[0] + 3  # the gap, between the ring's ends: grown, not untraversable
    assert cls[i0, ROBOT[1]] == G and cls[ROBOT[0] + 5, ROBOT[1]] == T
    # the margin the robot may plan over leads nowhere: every plan fails
    freed = _margin_freed(MapSnapshot(L, np.zeros((0, 2)), 0.0), at(L, ROBOT), 0.3).layers
    assert boxed_in(freed, at(L, ROBOT), [at(L, WAYPOINT)], PlannerParams().escape_max_m)
    assert not boxed_in(L, at(L, WAYPOINT), [at(L, WAYPOINT)], 1.0)  # out there: open floor


@pytest.mark.timeout(30)
def test_a_boxed_in_robot_escapes_over_the_margin_and_explores_on():
    prm = PlannerParams()
    cls = mound_map(gap=True)
    L = layers_of(cls)
    wps = np.array([at(L, WAYPOINT)])
    ex = Explorer(prm)
    s, p, t = ex.initial_state(), at(L, ROBOT), 0.0
    # before issue 12's fix: every plan failed from the boxed-in start, the waypoint was
    # blacklisted and after done_confirm_s the exploration was declared done
    while t < 3 * prm.done_confirm_s:
        s = ex.step(s, MapSnapshot(L, wps, t), p, t)
        assert s.mode == ExplorationMode.ESCAPING, (t, s.mode, s.event)
        t += prm.map_period_s
    assert s.boxed >= 1 and s.escapes == 1  # one escape, kept while it stays valid
    assert s.blacklist.entries == []  # the waypoint did not fail: the start did
    path = s.path
    np.testing.assert_allclose(path[0], p)
    ij = L.world_to_index(path)
    assert np.all(np.abs(np.diff(ij, axis=0)).max(axis=1) == 1)  # 8-connected cells
    assert not np.any(cls[ij[:, 0], ij[:, 1]] == U)  # never onto the obstacle
    assert cls[ij[-1, 0], ij[-1, 1]] == T  # ends on open floor, out through the gap
    assert ij[-1, 0] > ROBOT[0] + 3 and len(path) <= 1 + prm.escape_max_m / RES
    # as far from the obstacle as the margin allows: along the gap's middle (j = 8)
    assert np.all(ij[1:, 1] == ROBOT[1])
    # the robot drives the escape; once on open floor it plans to the waypoint as ever
    for q in path[1:]:
        t += prm.map_period_s
        s = ex.step(s, MapSnapshot(L, wps, t), q, t)
    assert s.mode == ExplorationMode.FOLLOWING and np.allclose(s.goal, wps[0])
    # planned as the robot left the margin: grown cells only within clear_radius of its start
    ij = L.world_to_index(s.path)
    assert not np.any(cls[ij[:, 0], ij[:, 1]] == U)
    grown = cls[ij[:, 0], ij[:, 1]] == G
    assert np.all(np.linalg.norm(s.path[grown] - s.path[0], axis=1) <= prm.clear_radius + 1e-9)
    k = len(s.path) // 2
    assert path_is_valid(L, s.path[k:], enterable_codes(cls, ij[k]))


@pytest.mark.timeout(30)
def test_a_robot_boxed_in_with_no_way_out_asks_for_clearing_and_is_never_done():
    prm = PlannerParams()
    cls = mound_map(gap=False)  # the ring closed: no way out that crosses no obstacle
    L = layers_of(cls)
    wps = np.array([at(L, WAYPOINT)])
    assert escape_path(L, at(L, ROBOT), wps, prm.escape_max_m) is None
    ex = Explorer(prm)
    s, t = ex.initial_state(), 0.0
    while t < 5 * prm.done_confirm_s:
        s = ex.step(s, MapSnapshot(L, wps, t), at(L, ROBOT), t)
        assert s.mode == ExplorationMode.CLEARING and s.event.endswith("clearing")
        np.testing.assert_allclose(s.clear_request, [*at(L, ROBOT), prm.clear_radius])
        t += prm.map_period_s
    assert s.blacklist.entries == [] and s.boxed >= 10


@pytest.mark.timeout(30)
def test_a_robot_in_a_margin_plans_away_from_its_obstacle_never_towards_it():
    # a wall of untraversable cells along j = 10, its 0.35 m margin; the robot 2 cells from it
    cls = np.full((20, 24), T, dtype=np.uint8)
    untrav = np.zeros(cls.shape, bool)
    untrav[:, 10] = True
    cls[grown_mask(np.ones(cls.shape, bool), untrav, 0.35 / RES)] = G
    cls[untrav] = U
    L = layers_of(cls)
    p = at(L, (10, 8))
    freed = _margin_freed(MapSnapshot(L, np.zeros((0, 2)), 0.0), p, 0.3).layers.cell_class
    became = (cls == G) & (freed == T)
    d2 = squared_distance(untrav)
    assert became[10, 8] and np.all(d2[became] >= d2[10, 8])  # its own cell and farther ones
    assert not np.any(became[:, 9])  # the cells between it and the wall stay out
    # a waypoint along the wall: the plan leaves the margin, it does not hug the wall
    ex = Explorer(PlannerParams())
    goal = at(L, (2, 4))
    s = ex.step(ex.initial_state(), MapSnapshot(L, np.array([goal]), 0.0), p, 0.0)
    assert s.mode == ExplorationMode.FOLLOWING
    ij = L.world_to_index(s.path)
    assert np.all(ij[:, 1] <= 8)
