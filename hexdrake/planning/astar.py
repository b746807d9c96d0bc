"""A* over the dense map layers with the distance cost (thesis 4.3.5, ERRATA 7).

A step from a cell to one of its 8 neighbours costs the centre-to-centre distance (m) plus the
distance cost of the cell entered; the heuristic is the Euclidean distance to the goal. The
search is compiled by numba (4-ary heap, lazy deletion) and cached on disk (cache=True).
"""

import time
from dataclasses import dataclass

import numba
import numpy as np

from hexdrake.mapping.layers import CellClass, DenseLayers
from hexdrake.planning.enterable import BLOCKED, KNOWN, UNKNOWN_OK, enterable_codes
from hexdrake.planning.params import PlannerParams
from hexdrake.planning.smoothing import smooth_path

_STATUS_REASON = {0: "", 1: "unreachable", 2: "expansion limit"}
_SQRT2 = float(np.sqrt(2.0))


@dataclass
class PlanResult:
    """The outcome of one A* query. path/smoothed are None exactly when reason is not ''."""

    path: np.ndarray | None  # (K, 2) world centres of the cells from start to goal, m
    smoothed: np.ndarray | None  # (K, 2) sliding-average path, validity-checked, m
    cost: float  # cost of `path` under the ERRATA 7 model (inf when there is none)
    expansions: int  # nodes taken from the open list and expanded
    reason: str  # '' on success, else 'goal blocked', 'unreachable', 'expansion limit', ...
    cells: np.ndarray | None = None  # (K, 2) int cell indices of `path`
    window: int = 0  # smoothing window actually used (cells)
    view: bool = False  # planned to a view point of the goal (goals.plan_to_waypoint)

    @property
    def ok(self) -> bool:
        return self.reason == ""


@numba.njit(cache=True, nogil=True)
def _heap_push(heap, size, key, node):
    """4-ary min-heap of (key, node) rows; sifts a hole up instead of swapping."""
    k = size
    while k > 0:
        p = (k - 1) >> 2
        if heap[p, 0] <= key:
            break
        heap[k, 0] = heap[p, 0]
        heap[k, 1] = heap[p, 1]
        k = p
    heap[k, 0] = key
    heap[k, 1] = node
    return size + 1


@numba.njit(cache=True, nogil=True)
def _heap_pop(heap, size):
    node = heap[0, 1]
    size -= 1
    key = heap[size, 0]
    last = heap[size, 1]
    k = 0
    while True:
        c = 4 * k + 1
        if c >= size:
            break
        best = c
        best_key = heap[c, 0]
        for q in range(c + 1, min(c + 4, size)):
            if heap[q, 0] < best_key:
                best_key = heap[q, 0]
                best = q
        if key <= best_key:
            break
        heap[k, 0] = heap[best, 0]
        heap[k, 1] = heap[best, 1]
        k = best
    heap[k, 0] = key
    heap[k, 1] = last
    return int(node), size


@numba.njit(cache=True, nogil=True)
def _astar_kernel(
    cst, w, start, goal, res, max_expansions, kappa, g, parent, seen, closed, qid, heap
):
    """A* on a padded flat grid; returns (status, expansions, total cost, path cells (K, 2)).

    cst[v] is the distance cost of entering v (>= 0), -(cost + 1) for an UNKNOWN cell that may
    be entered from another UNKNOWN cell only, or inf when v cannot be entered; the one-cell
    border is inf, so the inner loop needs no bounds checks. g and parent are valid where
    seen == qid and a node is closed where closed == qid, so buffers are reused across queries
    without clearing. kappa >= 1 scales the Euclidean heuristic (admissible when every step
    costs at least kappa times its length). status 0 found, 1 open list exhausted, 2 expansion
    limit reached.
    """
    offsets = np.array([-w - 1, -w, -w + 1, -1, 1, w - 1, w, w + 1])
    di = np.array([-1, -1, -1, 0, 0, 1, 1, 1])
    dj = np.array([-1, 0, 1, -1, 1, -1, 0, 1])
    step = np.empty(8)
    for k in range(8):
        step[k] = res * (1.4142135623730951 if di[k] != 0 and dj[k] != 0 else 1.0)
    hres = kappa * res
    gi = goal // w
    gj = goal - gi * w
    si = start // w
    sj = start - si * w
    g[start] = 0.0
    parent[start] = -1
    seen[start] = qid
    size = _heap_push(heap, 0, hres * np.hypot(si - gi, sj - gj), start)
    expansions = 0
    status = 1
    while size > 0:
        u, size = _heap_pop(heap, size)
        if closed[u] == qid:
            continue
        if u == goal:
            status = 0
            break
        if expansions >= max_expansions:
            status = 2
            break
        closed[u] = qid
        expansions += 1
        from_unknown = cst[u] < 0.0
        gu = g[u]
        ui = u // w
        ri = ui - gi
        rj = u - ui * w - gj
        for k in range(8):
            v = u + offsets[k]
            c = cst[v]
            if c < 0.0:
                if not from_unknown:
                    continue
                c = -c - 1.0
            gv = gu + step[k] + c  # inf for a cell that cannot be entered
            if seen[v] != qid:
                if gv == np.inf:
                    continue
                seen[v] = qid
            elif gv >= g[v] or closed[v] == qid:
                continue
            g[v] = gv
            parent[v] = u
            a = ri + di[k]
            b = rj + dj[k]
            size = _heap_push(heap, size, gv + hres * np.sqrt(a * a + b * b), v)
    if status != 0:
        return status, expansions, np.inf, np.empty((0, 2), dtype=np.int64)
    count = 1
    v = goal
    while v != start:
        v = parent[v]
        count += 1
    cells = np.empty((count, 2), dtype=np.int64)
    v = goal
    for k in range(count - 1, -1, -1):
        cells[k, 0] = v // w - 1
        cells[k, 1] = v % w - 1
        v = parent[v]
    return status, expansions, g[goal], cells


GOAL_OUTSIDE = "goal outside map"  # the reason of a goal beyond the layers (the map window)


class GridPlanner:
    """A* queries on one map: the padded grid and the search buffers are built once and reused
    (select_goal runs several searches from one start). plan_path is GridPlanner(...).plan."""

    def __init__(self, layers: DenseLayers, params: PlannerParams | None = None):
        _check_layers(layers)
        self.layers = layers
        self.params = params or PlannerParams()
        n_i, n_j = layers.shape
        self._w = n_j + 2
        n = (n_i + 2) * self._w
        self._g = np.empty(n)
        self._parent = np.empty(n, dtype=np.int32)
        self._seen = np.zeros(n, dtype=np.int32)
        self._closed = np.zeros(n, dtype=np.int32)
        # Each cell is pushed at most once per improving neighbour: 8 n + 1 bounds the heap.
        self._heap = np.empty((8 * n_i * n_j + 1, 2))  # rows (f, node); exact in float64
        self._qid = 0
        self._grids: dict[bool, tuple[np.ndarray, np.ndarray, float]] = {}
        # what its callers derive once per map and reuse over a query series (goals' relay
        # cells per start), dropped with the planner
        self.memo: dict = {}

    def _grid(self, start_ij) -> tuple[np.ndarray, np.ndarray, float]:
        """(codes, padded flat cst, kappa) for a search from start_ij (two regimes: the robot
        on known ground, or on unknown ground)."""
        cls = self.layers.cell_class
        regime = bool(cls[start_ij[0], start_ij[1]] == CellClass.UNKNOWN)
        if regime not in self._grids:
            codes = enterable_codes(cls, start_ij)
            cost = np.asarray(self.layers.cost, dtype=np.float64)
            enter = codes != BLOCKED
            bad = enter & ~(np.isfinite(cost) & (cost >= 0.0))
            if np.any(bad):
                i, j = np.argwhere(bad)[0]
                raise ValueError(
                    f"layers.cost must be finite and >= 0 on enterable cells; cell ({i}, {j}) "
                    f"has {cost[i, j]}"
                )
            cst = np.full((cls.shape[0] + 2, cls.shape[1] + 2), np.inf)
            inner = np.where(codes == KNOWN, cost, np.inf)
            if regime:
                inner = np.where(codes == UNKNOWN_OK, -cost - 1.0, inner)
            cst[1:-1, 1:-1] = inner
            res = float(self.layers.resolution)
            # Every step costs at least its length plus the least distance cost c_min of the
            # cells that can be entered, i.e. at least kappa = 1 + c_min / (res sqrt 2) times its
            # length (the diagonal is the worst case): kappa * Euclidean distance is still
            # admissible and consistent, and stronger where no cell is far from a wall.
            c_min = float(cost[enter].min()) if np.any(enter) else 0.0
            self._grids[regime] = (codes, cst.reshape(-1), 1.0 + c_min / (res * _SQRT2))
        return self._grids[regime]

    def codes(self, start_W) -> np.ndarray:
        """The enterable codes (BLOCKED / KNOWN / UNKNOWN_OK) of a search from start_W."""
        return self._grid(self.layers.world_to_index(_check_point("start_W", start_W)))[0]

    def plan(
        self, start_W, goal_W, *, smooth: bool = True, max_expansions: int | None = None
    ) -> PlanResult:
        """Optimal A* path from the cell of start_W to the cell of goal_W (world metres)."""
        layers, params = self.layers, self.params
        s = layers.world_to_index(_check_point("start_W", start_W))
        t = layers.world_to_index(_check_point("goal_W", goal_W))
        fail = PlanResult(None, None, float("inf"), 0, "")
        if not layers.contains_index(s):
            fail.reason = "start outside map"
            return fail
        if not layers.contains_index(t):
            fail.reason = GOAL_OUTSIDE
            return fail
        if layers.cell_class[s[0], s[1]] in (CellClass.UNTRAVERSABLE, CellClass.GROWN):
            fail.reason = "start blocked"
            return fail
        codes, cst, kappa = self._grid(s)
        if codes[t[0], t[1]] == BLOCKED:
            fail.reason = "goal blocked"
            return fail
        limit = params.max_expansions if max_expansions is None else max_expansions
        self._qid += 1
        if self._qid >= np.iinfo(np.int32).max:
            self._seen[:] = 0
            self._closed[:] = 0
            self._qid = 1
        w = self._w
        status, expansions, total, cells = _astar_kernel(
            cst,
            w,
            int((s[0] + 1) * w + s[1] + 1),
            int((t[0] + 1) * w + t[1] + 1),
            float(layers.resolution),
            int(limit),
            kappa,
            self._g,
            self._parent,
            self._seen,
            self._closed,
            self._qid,
            self._heap,
        )
        if status != 0:
            return PlanResult(None, None, float("inf"), int(expansions), _STATUS_REASON[status])
        path = layers.index_to_world(cells)
        result = PlanResult(path, path.copy(), float(total), int(expansions), "", cells, 1)
        if smooth:
            result.smoothed, result.window = smooth_path(
                layers, path, params.smoothing_window, codes=codes
            )
        return result


def path_cost(cells: np.ndarray, cost: np.ndarray, resolution: float) -> float:
    """Cost of an 8-connected cell path (K, 2) under the ERRATA 7 model."""
    cells = np.asarray(cells, dtype=np.int64)
    if len(cells) < 2:
        return 0.0
    d = np.abs(np.diff(cells, axis=0))
    if np.any(d > 1) or np.any(d.sum(axis=1) == 0):
        raise ValueError("path_cost needs an 8-connected path of distinct consecutive cells")
    steps = np.where(d.sum(axis=1) == 2, resolution * _SQRT2, resolution)
    return float(np.sum(steps + cost[cells[1:, 0], cells[1:, 1]]))


def _check_point(name: str, p) -> np.ndarray:
    p = np.asarray(p, dtype=float).reshape(-1)
    if p.shape[0] < 2 or not np.all(np.isfinite(p[:2])):
        raise ValueError(f"{name} must be a finite world point (x, y) in metres, got {p!r}")
    return p[:2]


def _check_layers(layers: DenseLayers) -> None:
    if not isinstance(layers, DenseLayers):
        raise ValueError(f"layers must be a hexdrake.mapping.DenseLayers, got {type(layers)}")


def plan_path(
    layers: DenseLayers,
    start_W,
    goal_W,
    params: PlannerParams | None = None,
    *,
    smooth: bool = True,
    max_expansions: int | None = None,
) -> PlanResult:
    """Optimal A* path from the cell of start_W to the cell of goal_W (world metres).

    max_expansions overrides params.max_expansions (a_max) when given. For several queries on
    one map, build a GridPlanner once and call its plan method.
    """
    return GridPlanner(layers, params).plan(
        start_W, goal_W, smooth=smooth, max_expansions=max_expansions
    )


def warmup() -> float:
    """Compile (or load from numba's on-disk cache) the A* kernel; returns the seconds taken."""
    t0 = time.perf_counter()
    z = np.zeros((3, 3))
    GridPlanner(DenseLayers(z, z, np.ones((3, 3), np.uint8), z, np.zeros(2), 0.1)).plan(
        (0.05, 0.05), (0.25, 0.25), smooth=False
    )
    return time.perf_counter() - t0
