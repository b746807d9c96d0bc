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
from hexdrake.planning.params import PlannerParams

# Codes of the enterable mask handed to the kernel.
BLOCKED = 0  # UNTRAVERSABLE, GROWN, or UNKNOWN while the robot is on known ground
KNOWN = 1  # TRAVERSABLE or FRONTIER: always enterable
UNKNOWN_OK = 2  # UNKNOWN while the robot's own cell is unknown: enterable from unknown only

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

    @property
    def ok(self) -> bool:
        return self.reason == ""


def enterable_codes(cell_class: np.ndarray, start_ij) -> np.ndarray:
    """(I, J) uint8 of BLOCKED / KNOWN / UNKNOWN_OK for a search that starts at start_ij.

    UNKNOWN cells are enterable only when the start cell is UNKNOWN, and only from another
    UNKNOWN cell (the kernel enforces that), so a path never re-enters unknown space once it
    has left it (4.3.5).
    """
    cls = np.asarray(cell_class)
    codes = np.ascontiguousarray(
        (cls == CellClass.TRAVERSABLE) | (cls == CellClass.FRONTIER), dtype=np.uint8
    )
    i, j = int(start_ij[0]), int(start_ij[1])
    if cls[i, j] == CellClass.UNKNOWN:
        codes[cls == CellClass.UNKNOWN] = UNKNOWN_OK
    return codes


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
def _astar_kernel(codes, cost, si, sj, gi, gj, res, max_expansions, kappa):
    """Returns (status, expansions, total cost, path cell indices (K, 2) from start to goal).

    kappa >= 1 scales the Euclidean heuristic (admissible when every step costs at least kappa
    times its length). status 0 found, 1 open list exhausted, 2 expansion limit reached. The
    grid is copied into a flat array with a blocked one-cell border, so the inner loop needs no
    bounds checks.
    """
    n_i, n_j = codes.shape
    w = n_j + 2
    n = (n_i + 2) * w
    code = np.zeros(n, dtype=np.uint8)
    cst = np.zeros(n)
    for i in range(n_i):
        for j in range(n_j):
            code[(i + 1) * w + j + 1] = codes[i, j]
            cst[(i + 1) * w + j + 1] = cost[i, j]
    g = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int32)
    closed = np.zeros(n, dtype=np.uint8)
    # Each cell is pushed at most once per improving neighbour: 8 n + 1 bounds the heap.
    cap = 8 * n_i * n_j + 1
    heap = np.empty((cap, 2))  # rows (f, node); node ids are exact in float64
    offsets = np.array([-w - 1, -w, -w + 1, -1, 1, w - 1, w, w + 1])
    step = np.empty(8)
    for k in range(8):
        step[k] = res * (1.4142135623730951 if k in (0, 2, 5, 7) else 1.0)

    start = (si + 1) * w + sj + 1
    goal = (gi + 1) * w + gj + 1
    goal_i = gi + 1
    goal_j = gj + 1
    g[start] = 0.0
    size = _heap_push(heap, 0, kappa * res * np.hypot(si - gi, sj - gj), start)
    expansions = 0
    status = 1
    while size > 0:
        u, size = _heap_pop(heap, size)
        if closed[u]:
            continue
        if u == goal:
            status = 0
            break
        if expansions >= max_expansions:
            status = 2
            break
        closed[u] = 1
        expansions += 1
        from_unknown = code[u] == 2
        gu = g[u]
        for k in range(8):
            v = u + offsets[k]
            c = code[v]
            if c == 0 or closed[v] or (c == 2 and not from_unknown):
                continue
            gv = gu + step[k] + cst[v]
            if gv < g[v]:
                g[v] = gv
                parent[v] = u
                vi = v // w
                vj = v - vi * w
                h = kappa * res * np.sqrt((vi - goal_i) ** 2 + (vj - goal_j) ** 2)
                size = _heap_push(heap, size, gv + h, v)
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

    max_expansions overrides params.max_expansions (a_max) when given.
    """
    from hexdrake.planning.smoothing import smooth_path  # local: smoothing imports this module

    params = params or PlannerParams()
    _check_layers(layers)
    p_start = _check_point("start_W", start_W)
    p_goal = _check_point("goal_W", goal_W)
    s = layers.world_to_index(p_start)
    t = layers.world_to_index(p_goal)
    fail = PlanResult(None, None, float("inf"), 0, "")
    if not layers.contains_index(s):
        fail.reason = "start outside map"
        return fail
    if not layers.contains_index(t):
        fail.reason = "goal outside map"
        return fail
    cls = layers.cell_class
    if cls[s[0], s[1]] in (CellClass.UNTRAVERSABLE, CellClass.GROWN):
        fail.reason = "start blocked"
        return fail
    codes = enterable_codes(cls, s)
    if codes[t[0], t[1]] == BLOCKED:
        fail.reason = "goal blocked"
        return fail
    cost = np.ascontiguousarray(layers.cost, dtype=np.float64)
    bad = (codes != BLOCKED) & ~(np.isfinite(cost) & (cost >= 0.0))
    if np.any(bad):
        i, j = np.argwhere(bad)[0]
        raise ValueError(
            f"layers.cost must be finite and >= 0 on enterable cells; cell ({i}, {j}) "
            f"has {cost[i, j]}"
        )
    limit = params.max_expansions if max_expansions is None else max_expansions
    res = float(layers.resolution)
    # Every step costs at least its length plus the least distance cost c_min of the cells
    # that can be entered, i.e. at least kappa = 1 + c_min / (res sqrt 2) times its length
    # (the diagonal is the worst case): kappa * Euclidean distance is still admissible and
    # consistent, and much stronger in narrow corridors where no cell is far from a wall.
    kappa = 1.0 + float(cost[codes != BLOCKED].min()) / (res * _SQRT2)
    status, expansions, total, cells = _astar_kernel(
        codes, cost, int(s[0]), int(s[1]), int(t[0]), int(t[1]), res, limit, kappa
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


def warmup() -> float:
    """Compile (or load from numba's on-disk cache) the A* kernel; returns the seconds taken."""
    t0 = time.perf_counter()
    codes = np.ones((3, 3), dtype=np.uint8)
    _astar_kernel(codes, np.zeros((3, 3)), 0, 0, 2, 2, 0.1, 100, 1.0)
    return time.perf_counter() - t0
