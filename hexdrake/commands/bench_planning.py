"""Benchmark the planner (thesis 4.1, 4.3.5): hexdrake's compiled A* across 400 x 400 windows
(open, cluttered, maze-like, and a tunnel) against scikit-image's route_through_array on the same maps in the
same run, and select_goal on a map with 50 waypoints. Prints a table; with --json, one JSON line.
"""

import argparse
import json
import time

import numpy as np

from hexdrake.commands import int_at_least


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--size", type=int_at_least(50), default=400, help="window side in cells (400)"
    )
    parser.add_argument("--resolution", type=float, default=0.075, help="cell size, m (0.075)")
    parser.add_argument(
        "--repeats", type=int_at_least(1), default=5, help="timed runs per case (5)"
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed of the maps (0)")
    parser.add_argument("--waypoints", type=int, default=50, help="waypoints for select_goal")
    parser.add_argument("--json", action="store_true", help="print one JSON line at the end")


def make_bench_layers(kind: str, n: int, res: float, rng: np.random.Generator):
    """A window with untraversable cells of the given kind, grown by the robot radius, and the
    exact-EDT distance cost of ERRATA 4 with the Fig. 15 defaults."""
    from scipy import ndimage

    from hexdrake.mapping import CellClass, DenseLayers, MapParams

    mp = MapParams(resolution=res)
    blocked = np.zeros((n, n), dtype=bool)
    if kind == "cluttered":
        for _ in range(n * n // 1000):
            i, j = rng.integers(0, n, 2)
            s = rng.integers(2, 12)
            blocked[i : i + s, j : j + s] = True
    elif kind == "maze":
        walls = np.arange(n // 10, n - n // 20, n // 8)
        for k, w in enumerate(walls):
            blocked[w : w + 3, :] = True
            gap = slice(n - n // 5, n) if k % 2 == 0 else slice(0, n // 5)
            blocked[w : w + 3, gap] = False
    elif kind == "tunnel":  # a serpentine tunnel 1.5 m wide: no cell is far from a wall
        blocked[:] = True
        lane = max(n // 20, 6)
        for k, i0 in enumerate(range(0, n, 2 * lane)):
            blocked[i0 : i0 + lane, :] = False
            ends = slice(n - lane, n) if k % 2 == 0 else slice(0, lane)
            blocked[i0 : i0 + 2 * lane, ends] = False
    margin = max(n // 15, 8)
    blocked[:margin, :margin] = False
    blocked[-margin:, -margin:] = False
    dist = ndimage.distance_transform_edt(~blocked) * res
    cls = np.full((n, n), CellClass.TRAVERSABLE, dtype=np.uint8)
    cls[dist <= mp.robot_radius] = CellClass.GROWN
    cls[blocked] = CellClass.UNTRAVERSABLE
    d_cells = ndimage.distance_transform_edt(cls == CellClass.TRAVERSABLE)
    # d and d_obs are per cell at 10 cm (Fig. 15): scale the decrease to this resolution
    cost = np.maximum(0.0, mp.d_obs - mp.d * d_cells * res / 0.1)
    z = np.zeros((n, n))
    return DenseLayers(z, np.full((n, n), 1e-4), cls, cost, np.zeros(2), res)


def _time(fn, repeats: int):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), float(np.min(times)), out


def main(args: argparse.Namespace) -> int:
    from skimage.graph import route_through_array

    from hexdrake.mapping import CellClass
    from hexdrake.planning import PlannerParams, plan_path, select_goal, warmup

    warmup_s = warmup()
    rng = np.random.default_rng(args.seed)
    n, res = args.size, args.resolution
    unlimited = n * n + 1
    rows = []
    for kind in ("open", "cluttered", "maze", "tunnel"):
        layers = make_bench_layers(kind, n, res, rng)
        s_ij, g_ij = (3, 3), (n - 4, n - 4)
        s_W, g_W = layers.index_to_world(np.array(s_ij)), layers.index_to_world(np.array(g_ij))
        med, best, r = _time(
            lambda layers=layers, s_W=s_W, g_W=g_W: plan_path(
                layers, s_W, g_W, max_expansions=unlimited, smooth=False
            ),
            args.repeats,
        )
        med_s, _, r_s = _time(
            lambda layers=layers, s_W=s_W, g_W=g_W: plan_path(
                layers, s_W, g_W, max_expansions=unlimited
            ),
            args.repeats,
        )
        ok = layers.cell_class == CellClass.TRAVERSABLE
        costs = np.where(ok, 1.0 + layers.cost / res, np.inf)  # a step of one cell costs 1 + c/res

        def sk_route(costs=costs, s_ij=s_ij, g_ij=g_ij):
            try:
                return route_through_array(costs, s_ij, g_ij)
            except ValueError:  # no path
                return [], float("inf")

        med_sk, _, sk = _time(sk_route, args.repeats)
        rows.append(
            {
                "map": kind,
                "free_cells": int(ok.sum()),
                "astar_ms": 1e3 * med,
                "astar_min_ms": 1e3 * best,
                "astar_smoothed_ms": 1e3 * med_s,
                "expansions": r.expansions,
                "path_cells": 0 if r.path is None else len(r.path),
                "cost": r.cost,
                "window": r_s.window,
                "skimage_ms": 1e3 * med_sk,
                "skimage_path_cells": len(sk[0]),
                "speedup": med_sk / med,
                "reason_at_a_max": plan_path(layers, s_W, g_W, PlannerParams()).reason or "ok",
            }
        )
    layers = make_bench_layers("cluttered", n, res, rng)
    free = np.argwhere(layers.cell_class == CellClass.TRAVERSABLE)
    centre = np.array([n // 2, n // 2])
    near = free[np.linalg.norm(free - centre, axis=1) < 0.4 * n]
    wps = layers.index_to_world(near[rng.choice(len(near), args.waypoints, replace=False)])
    robot = layers.index_to_world(near[np.argmin(np.linalg.norm(near - centre, axis=1))])
    med_g, best_g, choice = _time(
        lambda: select_goal(layers, robot, wps, PlannerParams()), args.repeats
    )

    print(
        f"A* ({n} x {n} cells at {res} m) vs skimage.graph.route_through_array, median of "
        f"{args.repeats}; numba warm-up (cache load or compile) {warmup_s * 1e3:.0f} ms"
    )
    print(
        f"{'map':<10} {'free':>7} {'A* ms':>8} {'+smooth':>8} {'expand':>8} {'cells':>6} "
        f"{'skimage ms':>11} {'speedup':>8}  at a_max=20000"
    )
    for r in rows:
        print(
            f"{r['map']:<10} {r['free_cells']:>7} {r['astar_ms']:>8.2f} "
            f"{r['astar_smoothed_ms']:>8.2f} {r['expansions']:>8} {r['path_cells']:>6} "
            f"{r['skimage_ms']:>11.2f} {r['speedup']:>7.1f}x  {r['reason_at_a_max']}"
        )
    n_fail = 0 if choice is None else len(choice.failures)
    print(
        f"select_goal, {args.waypoints} waypoints, cluttered map: {med_g * 1e3:.2f} ms "
        f"(min {best_g * 1e3:.2f}), cost {choice.cost if choice else float('nan'):.3f}, "
        f"{n_fail} unreachable skipped"
    )
    if args.json:
        print(
            json.dumps(
                {
                    "bench": "planning",
                    "size": n,
                    "resolution": res,
                    "repeats": args.repeats,
                    "warmup_ms": 1e3 * warmup_s,
                    "astar": rows,
                    "select_goal_ms": 1e3 * med_g,
                    "select_goal_min_ms": 1e3 * best_g,
                    "select_goal_waypoints": args.waypoints,
                }
            )
        )
    return 0
