"""Pose graphs of the SLAM back end (hexdrake.slam.pose_graph): closed forms on straight chains,
one rigid motion per node, loose directions ignored, GTSAM and ours agreeing, and the iSAM2
cache never used for a state it was not built from."""

import copy

import numpy as np
import pytest

from hexdrake.localization.params import LoopClosureParams
from hexdrake.slam.pose_graph import (
    GtsamPoseGraph,
    PoseGraph,
    correction_about,
    delta_transform,
    make_pose_graph,
)

pytestmark = pytest.mark.timeout(60)


def _pose(x, y, yaw=0.0, z=0.25):
    c, s = np.cos(yaw), np.sin(yaw)
    X = np.eye(4)
    X[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    X[:3, 3] = [x, y, z]
    return X


def _chain(n, cls=PoseGraph, p=None):
    g = cls(p or LoopClosureParams())
    for i in range(n):
        g.add_node(float(i), _pose(float(i), 0.0))
    return g


def test_pose_graph_spreads_a_closure_evenly_along_a_straight_chain():
    """Equal drift per metre, start anchored, one exact closure C_4 - C_0 = 0.1 m in y and no
    heading drift: the least-squares answer grows linearly along the chain (a Brownian bridge)."""
    g = _chain(5, p=LoopClosureParams(drift_yaw=1e-7))
    g.add_difference(4, 0, [4.0, 0.0], [0.0, 0.0, 0.1, 0.0], np.eye(4) * 1e-10)
    g.solve()
    assert np.allclose(g.C[:, 2], 0.1 * np.arange(5) / 4, atol=1e-6)
    assert np.allclose(g.C[:, [0, 1, 3]], 0.0, atol=1e-6)
    # with heading drift, part of a sideways error at the end of a straight leg is a turn along
    # it: the middle moves less than linearly, the end still meets the closure
    g = _chain(5)
    g.add_difference(4, 0, [4.0, 0.0], [0.0, 0.0, 0.1, 0.0], np.eye(4) * 1e-10)
    g.solve()
    assert g.C[4, 2] == pytest.approx(0.1, abs=1e-6) and g.C[4, 0] == pytest.approx(0.0, abs=1e-6)
    assert np.all(g.C[1:4, 2] < 0.1 * np.arange(1, 4) / 4) and np.all(np.diff(g.C[:, 2]) > 0)


def test_pose_graph_turn_about_a_pivot_is_one_rigid_motion():
    g = _chain(3)
    g.add_difference(2, 0, [2.0, 0.0], [0.02, 0.0, 0.0, 0.0], np.eye(4) * 1e-10)
    g.solve()
    T = g.transforms()
    for i in range(3):
        assert np.allclose(T[i], g.transform(i))
    # node i's correction seen about another point is the same motion of that point
    q = np.array([3.0, 1.0])
    Ci = g.at(1, q)
    moved = T[1] @ np.r_[q, 0.0, 1.0]
    assert np.allclose(moved[:2], q + Ci[1:3], atol=1e-12)
    assert np.allclose(correction_about(T[1], q), Ci, atol=1e-12)
    # a loose direction (huge variance) is ignored: the graph stays at zero there
    g2 = _chain(3)
    g2.add_difference(2, 0, [2.0, 0.0], [0.0, 0.5, 0.0, 0.0], np.diag([1e-8, 1e6, 1e-8, 1e-8]))
    g2.solve()
    assert np.allclose(g2.C, 0.0, atol=1e-5)


def test_delta_transform_turns_about_the_pivot():
    D = delta_transform([np.pi / 2, 0.1, 0.0, 0.02], [1.0, 1.0])
    # the pivot itself only translates; a point 1 m east of it goes 1 m north of it
    assert np.allclose(D @ [1.0, 1.0, 0.0, 1.0], [1.1, 1.0, 0.02, 1.0])
    assert np.allclose(D @ [2.0, 1.0, 0.0, 1.0], [1.1, 2.0, 0.02, 1.0])
    assert np.allclose(correction_about(D, [1.0, 1.0]), [np.pi / 2, 0.1, 0.0, 0.02])


def test_gtsam_graph_spreads_a_closure_like_the_closed_form():
    """The same straight chain in GTSAM (Pose3 nodes, body-frame odometry edges): an exact
    closure moving the last node 0.1 m sideways relative to the first, no heading drift, spreads
    linearly along the chain; the start stays where the odometry put it."""
    p = LoopClosureParams(drift_yaw=1e-7, drift_tilt=1e-7)
    g = _chain(5, GtsamPoseGraph, p)
    X4 = g.odom[4]
    g.add_closure(4, 0, X4, [0.0, 0.0, 0.1, 0.0], np.eye(4) * 1e-10)
    g.solve()
    C = g.transforms()
    assert np.allclose(C[:, 1, 3], 0.1 * np.arange(5) / 4, atol=1e-4)
    assert np.allclose(C[:, 0, 3], 0.0, atol=1e-4) and np.allclose(C[:, 2, 3], 0.0, atol=1e-4)
    assert np.allclose(C[0], np.eye(4), atol=1e-6)
    assert np.allclose([g.at(i, g.odom[i][:2, 3])[0] for i in range(5)], 0.0, atol=1e-4)


def test_gtsam_and_ours_agree_on_a_turning_loop():
    """A square loop whose last node is measured 6 cm / 1 deg off the start: both solvers move
    the end to meet the closure and agree on every node within a few mm."""
    p = LoopClosureParams()
    xy = [(0, 0), (1, 0), (2, 0), (2, 1), (2, 2), (1, 2), (0, 2), (0, 1), (0.02, 0.1)]
    yaw = [0, 0, np.pi / 2, np.pi / 2, np.pi, np.pi, -np.pi / 2, -np.pi / 2, -np.pi / 2]
    graphs = [PoseGraph(p), GtsamPoseGraph(p)]
    for g in graphs:
        s = 0.0
        for k, ((x, y), a) in enumerate(zip(xy, yaw, strict=True)):
            if k:
                s += float(np.hypot(x - xy[k - 1][0], y - xy[k - 1][1]))
            g.add_node(s, _pose(x, y, a))
        g.add_closure(8, 0, g_odom(xy[8], yaw[8]), [0.017, -0.06, 0.01, 0.0], np.eye(4) * 1e-8)
        g.solve()
    ours, lib = (g.transforms() for g in graphs)
    end = [T @ np.r_[0.02, 0.1, 0.25, 1.0] for T in (ours[8], lib[8])]
    assert np.allclose(end[0], end[1], atol=2e-3)
    for i in range(9):
        q = np.r_[xy[i], 0.25, 1.0]
        assert np.linalg.norm((ours[i] - lib[i]) @ q) < 5e-3, i


def g_odom(xy, yaw):
    return _pose(xy[0], xy[1], yaw)


def test_gtsam_cache_is_rebuilt_for_a_state_it_was_not_built_from():
    """Two copies of one graph state go different ways (two Drake contexts): each solve must
    give what a fresh solve of its own factors gives, whatever the shared iSAM2 cache holds."""
    p = LoopClosureParams()
    g = _chain(6, GtsamPoseGraph, p)
    g.solve()
    a, b = copy.deepcopy(g), copy.deepcopy(g)
    a.add_closure(5, 0, a.odom[5], [0.0, 0.0, 0.05, 0.0], np.eye(4) * 1e-6)
    b.add_closure(5, 0, b.odom[5], [0.0, 0.0, -0.05, 0.0], np.eye(4) * 1e-6)
    a.solve()
    b.solve()  # the cache now holds a's factors: b must not add its closure onto them
    fresh_b = _chain(6, GtsamPoseGraph, p)
    fresh_b.add_closure(5, 0, fresh_b.odom[5], [0.0, 0.0, -0.05, 0.0], np.eye(4) * 1e-6)
    fresh_b.solve()
    assert np.allclose(b.transforms(), fresh_b.transforms(), atol=1e-6)
    assert b.transforms()[5][1, 3] < -0.04 < 0.04 < a.transforms()[5][1, 3]
    a.solve()  # and back to a (rebuilt again, same answer)
    assert a.transforms()[5][1, 3] > 0.04
    # the original was never changed by its copies
    assert len(g.closures) == 0 and np.allclose(g.transforms(), np.eye(4), atol=1e-9)


def test_make_pose_graph_names_the_choices():
    assert isinstance(make_pose_graph(LoopClosureParams()), GtsamPoseGraph)
    assert isinstance(make_pose_graph(LoopClosureParams(pose_graph="ours")), PoseGraph)
    with pytest.raises(ValueError, match="gtsam or ours"):
        make_pose_graph(LoopClosureParams(pose_graph="g2o"))
    with pytest.raises(ValueError, match="4x4"):
        GtsamPoseGraph(LoopClosureParams()).add_node(0.0, [1.0, 2.0])


@pytest.mark.parametrize("cls", [PoseGraph, GtsamPoseGraph])
def test_a_node_joined_to_an_earlier_parent_moves_with_its_own_branch(cls):
    """Node 1 and node 2 both hang off node 0 (the start, anchored): a reused node's branch. An
    exact closure moving node 2 by 0.1 m in y relative to node 0 moves node 2 alone; chained
    (node 2 the child of node 1) the same closure drags node 1 along half way (equal drift)."""
    p = LoopClosureParams(drift_yaw=1e-7)
    g = cls(p)
    g.add_node(0.0, _pose(0.0, 0.0))
    g.add_node(1.0, _pose(1.0, 0.0))
    g.add_node(2.0, _pose(-1.0, 0.0), parent=0, ds=1.0)
    assert g.parent == [-1, 0, 0] and g.ds == [0.0, 1.0, 1.0]
    g.add_closure(2, 0, _pose(-1.0, 0.0), [0.0, 0.0, 0.1, 0.0], np.eye(4) * 1e-10)
    g.solve()
    y = g.positions_xy()[:, 1]
    assert y[2] == pytest.approx(0.1, abs=2e-3) and abs(y[1]) < 1e-4 and abs(y[0]) < 1e-4
    chained = cls(p)
    for i, x in enumerate([0.0, 1.0, 2.0]):
        chained.add_node(float(i), _pose(x, 0.0))
    assert chained.parent == [-1, 0, 1] and chained.ds == [0.0, 1.0, 1.0]
    chained.add_closure(2, 0, _pose(2.0, 0.0), [0.0, 0.0, 0.1, 0.0], np.eye(4) * 1e-10)
    chained.solve()
    assert chained.positions_xy()[1, 1] == pytest.approx(0.05, abs=2e-3)


def test_a_node_with_no_such_parent_or_a_negative_path_is_refused():
    g = _chain(3)
    with pytest.raises(ValueError, match="parent must be one of the 3 nodes"):
        g.add_node(3.0, _pose(3.0, 0.0), parent=5)
    with pytest.raises(ValueError, match="parent must be one of the 3 nodes"):
        g.add_node(3.0, _pose(3.0, 0.0), parent=-1)
    with pytest.raises(ValueError, match="path length >= 0"):
        g.add_node(3.0, _pose(3.0, 0.0), parent=0, ds=float("nan"))
    assert len(g) == 3  # nothing added
