"""A* of hexdrake.planning against a brute-force Dijkstra on the same cost model (ERRATA 7)."""

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from hexdrake.mapping.layers import CellClass, DenseLayers
from hexdrake.planning import PlannerParams, plan_path
from hexdrake.planning.astar import GridPlanner, path_cost
from hexdrake.planning.enterable import enterable_codes

RES = 0.1
T, U, G, F, N = (
    CellClass.TRAVERSABLE,
    CellClass.UNTRAVERSABLE,
    CellClass.GROWN,
    CellClass.FRONTIER,
    CellClass.UNKNOWN,
)


def make_layers(cls, cost=None, origin=(0.0, 0.0)):
    cls = np.asarray(cls, dtype=np.uint8)
    cost = np.zeros(cls.shape) if cost is None else np.asarray(cost, dtype=float)
    z = np.zeros(cls.shape)
    return DenseLayers(z, z, cls, cost, np.asarray(origin), RES)


def brute_force_costs(layers, start_ij):
    """Dijkstra over the explicit directed graph of the model: all start-to-cell costs."""
    codes = enterable_codes(layers.cell_class, start_ij)
    n_i, n_j = codes.shape
    rows, cols, weights = [], [], []
    for i in range(n_i):
        for j in range(n_j):
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    vi, vj = i + di, j + dj
                    if (di, dj) == (0, 0) or not (0 <= vi < n_i and 0 <= vj < n_j):
                        continue
                    c = codes[vi, vj]
                    if c == 0 or (c == 2 and codes[i, j] != 2):
                        continue
                    rows.append(i * n_j + j)
                    cols.append(vi * n_j + vj)
                    weights.append(RES * np.hypot(di, dj) + layers.cost[vi, vj])
    graph = coo_matrix((weights, (rows, cols)), shape=(n_i * n_j, n_i * n_j)).tocsr()
    return dijkstra(graph, directed=True, indices=start_ij[0] * n_j + start_ij[1]).reshape(n_i, n_j)


def centre(layers, ij):
    return layers.index_to_world(np.asarray(ij))


def check_path(layers, result, start_ij, goal_ij):
    cells = result.cells
    assert tuple(cells[0]) == tuple(start_ij) and tuple(cells[-1]) == tuple(goal_ij)
    steps = np.abs(np.diff(cells, axis=0))
    assert np.all(steps.max(axis=1) == 1)  # 8-connected, no repeats
    codes = enterable_codes(layers.cell_class, start_ij)
    assert np.all(codes[cells[1:, 0], cells[1:, 1]] != 0)  # passable
    np.testing.assert_allclose(result.path, layers.index_to_world(cells))
    assert result.cost == pytest.approx(path_cost(cells, layers.cost, RES), rel=1e-12)


@pytest.mark.parametrize("seed", range(16))
def test_astar_cost_equals_brute_force_dijkstra(seed):
    rng = np.random.default_rng(seed)
    shape = (rng.integers(8, 25), rng.integers(8, 25))
    cls = rng.choice([T, T, T, F, U, G, N], size=shape).astype(np.uint8)
    if seed % 3 == 0:  # start in unknown space: the unknown-space rule is exercised
        cls[0, 0] = N
    else:
        cls[0, 0] = T
    cost = rng.random(shape) * 0.5
    if seed >= 12:  # no cheap cell anywhere: the heuristic is scaled up by kappa > 1
        cost += 0.3
    layers = make_layers(cls, cost)
    ref = brute_force_costs(layers, (0, 0))
    codes = enterable_codes(cls, (0, 0))
    goals = np.argwhere(codes != 0)
    planner = GridPlanner(layers)  # one planner for many queries: buffers are reused
    for n, goal in enumerate(
        goals[rng.choice(len(goals), size=min(10, len(goals)), replace=False)]
    ):
        if n % 2:
            r = planner.plan(centre(layers, (0, 0)), centre(layers, goal), max_expansions=10**6)
        else:
            r = plan_path(
                layers, centre(layers, (0, 0)), centre(layers, goal), max_expansions=10**6
            )
        if np.isfinite(ref[tuple(goal)]):
            assert r.reason == "", (goal, r.reason)
            assert r.cost == pytest.approx(ref[tuple(goal)], rel=1e-9, abs=1e-12)
            check_path(layers, r, (0, 0), tuple(goal))
        else:
            assert r.reason == "unreachable" and r.path is None and r.smoothed is None


def test_open_map_straight_and_diagonal_costs():
    layers = make_layers(np.full((10, 10), T))
    r = plan_path(layers, centre(layers, (0, 0)), centre(layers, (9, 0)))
    assert r.cost == pytest.approx(9 * RES) and len(r.path) == 10
    r = plan_path(layers, centre(layers, (0, 0)), centre(layers, (9, 9)))
    assert r.cost == pytest.approx(9 * RES * np.sqrt(2))
    r = plan_path(layers, centre(layers, (3, 3)), centre(layers, (3, 3)))
    assert r.reason == "" and r.cost == 0.0 and r.path.shape == (1, 2)


def test_distance_cost_pushes_path_away_from_costly_cells():
    cls = np.full((5, 9), T)
    cost = np.zeros((5, 9))
    cost[2, 1:8] = 1.0  # the straight row is expensive, a detour of 2 diagonals is cheaper
    layers = make_layers(cls, cost)
    r = plan_path(layers, centre(layers, (2, 0)), centre(layers, (2, 8)))
    assert np.all(r.cells[1:-1, 0] != 2)
    assert r.cost == pytest.approx(RES * (6 + 2 * np.sqrt(2)))


def test_goal_blocked_walled_off_and_outside():
    cls = np.full((8, 8), T)
    cls[5, 5] = U
    layers = make_layers(cls)
    s = centre(layers, (0, 0))
    assert plan_path(layers, s, centre(layers, (5, 5))).reason == "goal blocked"
    cls[5, 5] = G
    assert plan_path(make_layers(cls), s, centre(layers, (5, 5))).reason == "goal blocked"
    walled = np.full((8, 8), T)
    walled[4, :] = U  # a full wall across the map
    r = plan_path(make_layers(walled), s, centre(layers, (7, 7)))
    assert r.reason == "unreachable" and r.path is None and r.cost == np.inf
    assert r.expansions == 4 * 8  # every cell on the start side, then the open list is empty
    assert plan_path(layers, s, (5.0, 0.0)).reason == "goal outside map"
    assert plan_path(layers, (-1.0, 0.0), s).reason == "start outside map"
    cls = np.full((8, 8), T)
    cls[0, 0] = U
    assert plan_path(make_layers(cls), s, centre(layers, (7, 7))).reason == "start blocked"


def test_expansion_limit():
    cls = np.full((3, 60), U)
    cls[1, :] = T  # a corridor: the path needs 59 expansions
    layers = make_layers(cls)
    s, g = centre(layers, (1, 0)), centre(layers, (1, 59))
    r = plan_path(layers, s, g, PlannerParams(max_expansions=30))
    assert r.reason == "expansion limit" and r.expansions == 30 and r.path is None
    r = plan_path(layers, s, g, PlannerParams(max_expansions=59))
    assert r.reason == "" and r.expansions == 59


def test_unknown_space_rule():
    # Robot on known ground: unknown cells are never entered, even as a shortcut.
    cls = np.full((7, 7), T)
    cls[3, :] = N  # an unknown strip across the map
    layers = make_layers(cls)
    r = plan_path(layers, centre(layers, (0, 3)), centre(layers, (6, 3)))
    assert r.reason == "unreachable"
    assert plan_path(layers, centre(layers, (0, 3)), centre(layers, (3, 3))).reason == (
        "goal blocked"
    )
    # Robot in unknown space (start of a run): it may leave through unknown cells ...
    cls = np.full((7, 7), N)
    cls[5:, :] = T
    layers = make_layers(cls)
    r = plan_path(layers, centre(layers, (0, 3)), centre(layers, (6, 3)))
    assert r.reason == "" and r.cost == pytest.approx(6 * RES)
    # ... but not re-enter unknown space once it has left it.
    cls[6, :] = N
    cls[4, :] = T  # unknown - known - known... the goal row is unknown again
    r = plan_path(make_layers(cls), centre(layers, (0, 3)), centre(layers, (6, 3)))
    assert r.reason == "unreachable"


def test_bad_inputs_raise():
    layers = make_layers(np.full((4, 4), T))
    with pytest.raises(ValueError, match="start_W"):
        plan_path(layers, (np.nan, 0.0), (0.1, 0.1))
    with pytest.raises(ValueError, match="DenseLayers"):
        plan_path(np.zeros((4, 4)), (0.0, 0.0), (0.1, 0.1))
    cost = np.zeros((4, 4))
    cost[2, 2] = np.nan
    with pytest.raises(ValueError, match="layers.cost"):
        plan_path(make_layers(np.full((4, 4), T), cost), (0.05, 0.05), (0.35, 0.35))


def test_world_origin_offset():
    layers = make_layers(np.full((5, 5), T), origin=(-2.0, 3.0))
    r = plan_path(layers, (-1.95, 3.05), (-1.55, 3.05))
    np.testing.assert_allclose(r.path[[0, -1]], [[-1.95, 3.05], [-1.55, 3.05]])


def test_grid_planner_query_ids_wrap_around():
    cls = np.full((8, 8), T)
    cls[4, 1:] = U
    layers = make_layers(cls)
    planner = GridPlanner(layers)
    s, g = centre(layers, (0, 7)), centre(layers, (7, 7))
    first = planner.plan(s, g)
    planner._qid = np.iinfo(np.int32).max - 1
    for _ in range(3):  # the stamps are reset when the query id would overflow
        r = planner.plan(s, g)
        assert r.cost == pytest.approx(first.cost) and r.expansions == first.expansions
