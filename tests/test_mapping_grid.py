"""Eq. (24), growing, distance cost, frontier rules (4.3.4) and Algorithm 2 on hand-built maps,
against brute-force references."""

import numpy as np
import pytest

from hexdrake.mapping import CellClass
from hexdrake.mapping.frontiers import cluster_frontiers, cluster_waypoints, frontier_mask
from hexdrake.mapping.traversability import (
    classify,
    distance_cost,
    grown_mask,
    max_height_difference,
    squared_distance,
    untraversable,
)

U, T, X, G = (int(c) for c in (CellClass.UNKNOWN, CellClass.TRAVERSABLE,
                               CellClass.UNTRAVERSABLE, CellClass.GROWN))  # fmt: skip


def grid(text: str) -> np.ndarray:
    code = {"U": U, "T": T, "X": X, "G": G}
    return np.array([[code[c] for c in row] for row in text.split()], dtype=np.uint8)


def marks(text: str) -> np.ndarray:
    return np.array([[c == "1" for c in row] for row in text.split()])


def brute_sq_distance(feature):
    fi, fj = np.nonzero(feature)
    ii, jj = np.indices(feature.shape)
    d2 = (ii[..., None] - fi) ** 2 + (jj[..., None] - fj) ** 2
    return d2.min(axis=-1) if fi.size else np.full(feature.shape, np.inf)


def test_eq24_on_a_hand_built_block():
    h = np.zeros((8, 8))
    h[3:5, 3:5] = 0.1
    h[0, 0] = np.nan  # unknown neighbours are ignored
    g = max_height_difference(h)
    expect = np.zeros((8, 8))
    expect[3:5, 3:5] = 0.1
    expect[2, 3:5] = expect[5, 3:5] = expect[3:5, 2] = expect[3:5, 5] = 0.1
    np.testing.assert_allclose(g, expect)
    bad = untraversable(h, 0.08)
    assert np.array_equal(bad, expect > 0)
    assert not bad[0, 0]  # unknown cells are never untraversable


def test_eq24_threshold_is_inclusive_and_isolated_cells_are_traversable():
    h = np.full((3, 4), np.nan)
    h[1, 0], h[1, 1] = 0.0, 0.08  # a step of exactly g_max is traversable
    h[1, 3] = 5.0  # no known neighbour: g = 0
    cls = classify(h, 0.08, 0.0)
    assert list(cls[1]) == [T, T, U, T]


def test_squared_distance_is_exact():
    rng = np.random.default_rng(0)
    f = rng.random((23, 31)) < 0.05
    np.testing.assert_array_equal(squared_distance(f), brute_sq_distance(f))
    assert np.all(squared_distance(np.zeros((4, 5), bool)) >= 1e18)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("shape", [(1, 1), (1, 9), (9, 1), (2, 17)])
def test_squared_distance_on_single_rows_and_columns(shape):
    """The 1-D envelope of one cell (its scratch of n + 1 boundaries) and thin maps."""
    rng = np.random.default_rng(shape[1])
    for _ in range(5):
        f = rng.random(shape) < 0.3
        if f.any():
            np.testing.assert_array_equal(squared_distance(f), brute_sq_distance(f))
        else:
            assert np.all(squared_distance(f) >= 1e18)


@pytest.mark.parametrize("radius", [0.0, 1.0, 2.5, 3.3])
def test_growing_is_a_true_circle(radius):
    rng = np.random.default_rng(3)
    untrav = rng.random((30, 30)) < 0.02
    known = rng.random((30, 30)) < 0.9
    untrav &= known
    expect = known & ~untrav & (brute_sq_distance(untrav) <= radius**2)
    np.testing.assert_array_equal(grown_mask(known, untrav, radius), expect)


def test_distance_cost_against_brute_force():
    rng = np.random.default_rng(4)
    cls = rng.choice([U, T, T, T, T, T, X, G], size=(25, 40)).astype(np.uint8)
    obstacle = (cls == U) | (cls == X)
    expect = np.maximum(0.0, 0.7 - 0.07 * np.sqrt(brute_sq_distance(obstacle)))
    np.testing.assert_allclose(distance_cost(cls, 0.07, 0.7), expect, atol=1e-6)
    np.testing.assert_array_equal(distance_cost(np.full((3, 3), T, np.uint8), 0.07, 0.7), 0)


BASE = """
UUUUUUUU
UUUUUUUU
TTTTTTTT
TTTTTTTT
TTTTTTTT
TTTTTTTT
TTTTTTTT
TTTTTTTT
"""
NONE = "\n".join(["00000000"] * 8)


def test_frontier_base_map():
    expect = marks(NONE.replace("00000000", "11111111", 3).replace("11111111", "00000000", 2))
    assert np.array_equal(frontier_mask(grid(BASE), ~np.ones((8, 8), bool)), expect)


def test_frontier_rule_1_cell_and_a_neighbour_traversable():
    m = grid("UUUUUUUU UUUTUUUU UUUUUUUU UUGUUUUU UUTUUUUU UUUUUUUU UUUUUTTU UUUUUUUU")
    got = frontier_mask(m, np.zeros((8, 8), bool))
    # the isolated T (1, 3) and the T (4, 2) whose only known neighbour is GROWN fail rule 1;
    # the grown cell is not traversable itself; the pair (6, 5)-(6, 6) passes
    expect = np.zeros((8, 8), bool)
    expect[6, 5] = expect[6, 6] = True
    assert np.array_equal(got, expect)


def test_frontier_rule_2_an_unknown_neighbour():
    m = np.full((8, 8), T, np.uint8)
    m[4, 4] = U
    got = frontier_mask(m, np.zeros((8, 8), bool))
    expect = np.zeros((8, 8), bool)
    expect[3, 4] = expect[5, 4] = expect[4, 3] = expect[4, 5] = True
    assert np.array_equal(got, expect)


def test_frontier_rule_3_no_untraversable_or_grown_neighbour():
    m = grid(BASE)
    m[2, 4] = X
    m[2, 1] = G
    got = frontier_mask(m, np.zeros((8, 8), bool))
    expect = np.zeros((8, 8), bool)
    expect[2, [6, 7]] = True  # (2, 0), (2, 2) touch G; (2, 3), (2, 5) touch X
    assert np.array_equal(got, expect)


def test_frontier_rule_4_not_visited():
    visited = np.zeros((8, 8), bool)
    visited[1:4, 5:8] = True
    got = frontier_mask(grid(BASE), visited)
    expect = np.zeros((8, 8), bool)
    expect[2, :5] = True
    assert np.array_equal(got, expect)


def test_algorithm2_on_a_line_by_hand():
    ij = np.stack([np.zeros(20), np.arange(20)], axis=1)
    label = cluster_frontiers(ij, radius_cells=2.5, c_min=3)
    # first cells 0, 3, 6, ..., 18; the last cluster {18, 19} is too small
    expect = np.r_[np.repeat(np.arange(6), 3), [-1, -1]]
    np.testing.assert_array_equal(label, expect)
    np.testing.assert_array_equal(cluster_waypoints(ij, label)[:, 1], [1, 4, 7, 10, 13, 16])


def test_algorithm2_bounds_and_minimum_size():
    rng = np.random.default_rng(5)
    ij = rng.integers(0, 60, size=(600, 2)).astype(float)
    radius, c_min = 4.0, 5
    label = cluster_frontiers(ij, radius, c_min)
    assert np.array_equal(label, cluster_frontiers(ij, radius, c_min))  # deterministic
    kept = label[label >= 0]
    assert kept.size and np.all(np.bincount(kept) >= c_min)
    for c in np.unique(kept):
        pts = ij[label == c]
        assert np.linalg.norm(pts - pts[0], axis=1).max() <= radius + 1e-9
        pair = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
        assert pair.max() <= 2 * radius + 1e-9
    wp = cluster_waypoints(ij, label)
    for c in np.unique(kept):
        pts = ij[label == c]
        d = np.linalg.norm(pts - pts.mean(axis=0), axis=1)
        assert np.linalg.norm(pts[np.argmin(d)] - wp[c]) == 0
    assert cluster_frontiers(np.zeros((0, 2)), radius, c_min).size == 0


@pytest.mark.timeout(30)
def test_frontier_unknown_neighbours_on_every_edge_line():
    """Unknown cells on row 0, the last row, column 0 and the last column: the traversable cells
    next to them are frontiers (the edge test must not drop the first or last line)."""
    for sl in (np.s_[0, :], np.s_[-1, :], np.s_[:, 0], np.s_[:, -1]):
        m = np.full((6, 7), T, np.uint8)
        m[sl] = U
        got = frontier_mask(m, np.zeros(m.shape, bool))
        expect = np.zeros(m.shape, bool)
        expect[tuple(s + 1 if s == 0 else s - 1 if s == -1 else s for s in sl)] = True
        assert np.array_equal(got, expect), sl


@pytest.mark.timeout(30)
@pytest.mark.parametrize("axis", [0, 1])
def test_algorithm2_radius_is_inclusive_along_either_axis(axis):
    """Cells 0..9 on a line along i or j: with c_radius = 3 a cell 3 away joins (first cells 0,
    4, 8); with c_radius = 4 the first cells are 0 and 5."""
    line = np.zeros((10, 2))
    line[:, axis] = np.arange(10)
    np.testing.assert_array_equal(cluster_frontiers(line, 3.0, 1), [0, 0, 0, 0, 1, 1, 1, 1, 2, 2])
    np.testing.assert_array_equal(cluster_frontiers(line, 4.0, 1), [0] * 5 + [1] * 5)
    # shifted away from the origin: only differences count
    np.testing.assert_array_equal(cluster_frontiers(line + 7.0, 4.0, 1), [0] * 5 + [1] * 5)


@pytest.mark.timeout(30)
def test_algorithm2_ties_go_to_the_first_cluster_and_one_cluster_has_a_waypoint():
    # (0, 2) is 2 cells from the first cells of both clusters: it joins the first one
    ij = np.array([[0.0, 0.0], [0.0, 4.0], [0.0, 2.0]])
    np.testing.assert_array_equal(cluster_frontiers(ij, 2.5, 1), [0, 1, 0])
    # (0, 3) is within 3 of both first cells but nearer the second: it joins the nearer one
    ij = np.array([[0.0, 0.0], [0.0, 4.0], [0.0, 3.0]])
    np.testing.assert_array_equal(cluster_frontiers(ij, 3.0, 1), [0, 1, 1])
    # every cluster dropped: no waypoint, as a (0, 2) array
    assert cluster_waypoints(ij, np.array([-1, -1, -1])).shape == (0, 2)
    one = np.array([[3.0, 3.0], [3.0, 4.0], [3.0, 5.0]])
    label = cluster_frontiers(one, 2.5, 1)
    np.testing.assert_array_equal(label, [0, 0, 0])
    np.testing.assert_array_equal(cluster_waypoints(one, label), [[3.0, 4.0]])
