"""Benchmark the elevation map (thesis 4.3.1, Table 3): insert a 280k-point D435 cloud into a 5 cm
map, the full update (insert + the five operations on a 20 x 20 m window), building the cache
window (QPTRmatrix), the memory of the 707 x 707 m corridor map against a uniform grid, and OctoMap
(pyoctomap) inserting the same cloud. Prints a table; with --json, one JSON line last."""

import argparse
import json
import os
import time
import tracemalloc

import numpy as np

from hexdrake.commands import int_at_least, tile_sizes

MIB = 2.0**20  # the thesis's "MB" (430 MB = 7070^2 cells x 9 B in MiB)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON line last")
    parser.add_argument(
        "--repeats", type=int_at_least(1), default=15, help="timed runs per figure (median)"
    )
    parser.add_argument(
        "--points", type=int_at_least(1000), default=280_000, help="points in the cloud"
    )
    parser.add_argument(
        "--tiles",
        type=tile_sizes,
        default="4,8,16,32",
        help="comma-separated tile sizes (cells) for the tile-size table; '' to skip it",
    )
    parser.add_argument(
        "--quick", action="store_true", help="small sizes for a smoke test (not for figures)"
    )


def _median_ms(fn, repeats: int) -> float:
    fn()  # warm-up (compilation, caches)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def _scene(n_points: int):
    from hexdrake.mapping.synthetic import camera_rotation, depth_cloud, rough_height

    R_WC = camera_rotation(0.0, np.radians(30.0))
    p_WC = np.array([0.0, 0.0, float(rough_height(0.0, 0.0)) + 0.3])
    cloud = depth_cloud(p_WC, R_WC, n_points=n_points, noise=0.002)
    return cloud, p_WC, R_WC


def _prefill(m, p_WC, window: float) -> None:
    """Make the whole cache window known terrain (one point per cell, 3 x 3 m at a time within
    the sensor range), so the five operations work on a full window, the steady state of an
    exploration, rather than on the few known cells of a first cloud."""
    from hexdrake.mapping.synthetic import rough_height

    res = m.params.resolution
    xmin, ymin, xmax, ymax = m.window_bounds(p_WC)
    step = 3.0
    for x0 in np.arange(xmin, xmax, step):
        for y0 in np.arange(ymin, ymax, step):
            x, y = np.meshgrid(
                np.arange(x0, min(x0 + step, xmax) - 1e-9, res) + res / 2,
                np.arange(y0, min(y0 + step, ymax) - 1e-9, res) + res / 2,
                indexing="ij",
            )
            pts = np.column_stack([x.ravel(), y.ravel(), rough_height(x.ravel(), y.ravel())])
            c = [x0 + step / 2, y0 + step / 2, 1.0]
            m.insert(pts, c)
    assert np.isfinite(m.dense(xmin, ymin, xmax, ymax).elevation).mean() > 0.99


def _update_figures(tile_cells: int, cloud, p_WC, R_WC, repeats: int, window: float) -> dict:
    from hexdrake.mapping import ElevationMap, MapParams

    m = ElevationMap(MapParams(resolution=0.05, window_size=window, tile_cells=tile_cells))
    _prefill(m, p_WC, window)
    insert_ms = _median_ms(lambda: m.insert(cloud, p_WC, R_WC), repeats)
    split = []

    def update():
        t0 = time.perf_counter()
        m.insert(cloud, p_WC, R_WC)
        t1 = time.perf_counter()
        m.process(p_WC)
        split.append(time.perf_counter() - t1)
        return t1 - t0

    full_ms = _median_ms(update, repeats)
    process_ms = float(np.median(split[1:]) * 1e3)
    # the worst case: the whole window recomputed (first update, or the window moved a tile)
    whole_ms = _median_ms(
        lambda: (m.insert(cloud, p_WC, R_WC), m.process(p_WC, full=True)), repeats
    )
    # an update with no new cloud (the tracked robot's four of five): the robot moved 2 cm
    step = [0]

    def still():
        step[0] += 1
        m.process(p_WC + [0.02 * (step[0] % 2), 0.0, 0.0])

    still_ms = _median_ms(still, repeats)
    t0i, t0j, n = m._window_tiles(p_WC)
    names = ("elevation", "variance", "cell_class", "visited")
    cache_ms = _median_ms(lambda: m._gather(t0i, t0j, n, n, names), repeats)
    cells = n * m.params.tile_cells
    return {
        "insert_ms": insert_ms,
        "process_ms": process_ms,
        "full_update_ms": full_ms,
        "full_update_whole_window_ms": whole_ms,
        "process_no_cloud_ms": still_ms,
        "cache_build_ms": cache_ms,
        "window_cells": cells,
    }


def _corridor(tile_cells: int, length: float, side: float) -> dict:
    """Thesis Fig. 12: a side x side map at 10 cm crossed diagonally by a length x 2 m corridor."""
    from hexdrake.mapping import ElevationMap, MapParams

    res = 0.1
    params = MapParams(resolution=res, sensor_range=10.0, body_radius=0.0, tile_cells=tile_cells)

    def build():
        m = ElevationMap(params)
        u = np.arange(0.0, length, res / 2)  # along the corridor (diagonal of the map)
        w = np.arange(-1.0, 1.0 + 1e-9, res / 2)  # across its 2 m width
        chunk = 5.0
        direction = np.array([1.0, 1.0]) / np.sqrt(2.0)
        normal = np.array([-1.0, 1.0]) / np.sqrt(2.0)
        for s0 in np.arange(0.0, length, chunk):
            uu, ww = np.meshgrid(u[(u >= s0) & (u < s0 + chunk)], w, indexing="ij")
            xy = uu.reshape(-1, 1) * direction + ww.reshape(-1, 1) * normal
            pts = np.column_stack([xy, np.zeros(len(xy))])
            centre = (s0 + chunk / 2) * direction
            m.insert(pts, [centre[0], centre[1], 1.0])
        return m

    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    m = build()  # its temporaries are freed on return: what remains is the map
    traced = tracemalloc.get_traced_memory()[0] - base
    tracemalloc.stop()
    built = m.memory_bytes()
    known = int(np.isfinite(m._tree.elevation[1 : m._tree.n_tiles]).sum())
    m.shrink_to_fit()
    cells_side = round(side / res)
    return {
        "corridor_map_mb": built / MIB,
        "corridor_map_shrunk_mb": m.memory_bytes() / MIB,
        "corridor_tracemalloc_mb": traced / MIB,
        "corridor_grid_mb": cells_side * cells_side * 9 / MIB,
        "corridor_known_cells": known,
        "corridor_known_grid_mb": known * 9 / MIB,
        "corridor_tiles": m.tile_count,
        "corridor_nodes": m.node_count,
    }


def _copy_figures(tile: int, length: float, repeats: int) -> dict:
    """What the Drake Context's two deep copies of the map around every update cost
    (copy-on-write: the chunks an update writes are copied, the rest shared), against a plain
    full copy of the map's storage, on the long corridor map with a local update at its end."""
    import copy

    from hexdrake.mapping import ElevationMap, MapParams

    m = ElevationMap(MapParams(resolution=0.1, tile_cells=tile, window_size=8.0))
    rng = np.random.default_rng(0)
    for s0 in np.arange(0.0, length, 2.0):
        pts = np.c_[rng.uniform(s0, s0 + 2.0, 4000), rng.uniform(0, 2.0, 4000), np.zeros(4000)]
        m.insert(pts, [s0 + 1.0, 1.0, 1.0])
    m.process([1.0, 1.0])
    local = np.c_[rng.uniform(0, 3.0, 20000), rng.uniform(0, 2.0, 20000), np.zeros(20000)]

    def update(mm):
        mm.insert(local, [1.5, 1.0, 1.0])
        mm.process([1.5, 1.0])

    update(m)
    plain = _median_ms(lambda: update(m), repeats)

    def copied():
        nonlocal m
        m = copy.deepcopy(copy.deepcopy(m))
        update(m)

    with_copies = _median_ms(copied, repeats)
    tr = m._tree
    full = _median_ms(lambda: [np.array(p[1 : tr.n_tiles]) for p in tr.pools()], repeats)
    return {
        "copy_map_mb": m.memory_bytes() / MIB,
        "state_copy_ms": max(with_copies - plain, 0.0),
        "full_map_copy_ms": full,
    }


def _octomap(cloud, p_WC, repeats: int, resolution: float, max_range: float):
    try:
        import pyoctomap
    except Exception as e:  # noqa: BLE001 - report any import failure, do not crash the bench
        return None, f"pyoctomap import failed: {e!r}"
    pts = np.ascontiguousarray(cloud[np.all(np.isfinite(cloud), axis=1)], dtype=np.float64)
    origin = np.asarray(p_WC, dtype=np.float64)

    def run():
        tree = pyoctomap.OcTree(resolution)
        tree.insertPointCloud(pts, origin, max_range=max_range)

    try:
        return _median_ms(run, repeats), None
    except Exception as e:  # noqa: BLE001
        return None, f"pyoctomap insertPointCloud failed: {e!r}"


def main(args: argparse.Namespace) -> int:
    from hexdrake.mapping import MapParams

    quick = args.quick
    repeats = 2 if quick else max(1, args.repeats)
    n_points = 20_000 if quick else args.points
    window = 4.0 if quick else 20.0
    length, side = (20.0, 14.14) if quick else (1000.0, 707.0)
    cloud, p_WC, R_WC = _scene(n_points)
    tile = MapParams().tile_cells
    result = {"points": n_points, "tile_cells": tile}
    result.update(_update_figures(tile, cloud, p_WC, R_WC, repeats, window))
    result.update(_corridor(tile, length, side))
    result.update(_copy_figures(tile, length, repeats))
    # the plain call a Python user would write (rays of any length), and with our 3 m range
    oct_ms, oct_err = _octomap(cloud, p_WC, 1 if quick else 3, 0.05, -1.0)
    oct_range_ms, _ = _octomap(cloud, p_WC, 1 if quick else 3, 0.05, MapParams().sensor_range)
    result["octomap_insert_ms"] = oct_ms
    result["octomap_insert_3m_ms"] = oct_range_ms
    if oct_err:
        result["octomap_error"] = oct_err

    tiles = list(args.tiles)
    table_tiles = []
    for t in tiles:
        row = {"tile_cells": t}
        row.update(_update_figures(t, cloud, p_WC, R_WC, max(2, repeats // 3), window))
        row.update(_corridor(t, length, side))
        table_tiles.append(row)

    result["load_average_1min"] = os.getloadavg()[0]  # other processes skew every figure
    w = result["window_cells"]
    print(f"Elevation map benchmark ({n_points} points, 5 cm, window {w} x {w} cells, T={tile})")
    print(f"{'figure':<42}{'value':>12}  target / thesis")
    rows = [
        ("insert_ms (280k cloud -> 5 cm map)", result["insert_ms"], ""),
        ("process_ms (five operations, after insert)", result["process_ms"], ""),
        ("full_update_ms (insert + process)", result["full_update_ms"], "<= 33"),
        ("  same, whole window recomputed", result["full_update_whole_window_ms"], ""),
        ("process_no_cloud_ms (moved 2 cm, no cloud)", result["process_no_cloud_ms"], ""),
        ("cache_build_ms (QPTRmatrix + gather)", result["cache_build_ms"], "<= 5 (thesis ~10)"),
        ("corridor_map_mb (as built)", result["corridor_map_mb"], "<= 5 (thesis 11)"),
        ("corridor map after shrink_to_fit, MB", result["corridor_map_shrunk_mb"], ""),
        ("corridor map by tracemalloc, MB", result["corridor_tracemalloc_mb"], ""),
        ("corridor_grid_mb (uniform grid, 9 B)", result["corridor_grid_mb"], "thesis 430"),
        ("corridor known cells as grid, MB", result["corridor_known_grid_mb"], "thesis 2"),
        ("state_copy_ms (2 Context copies + COW)", result["state_copy_ms"], ""),
        ("  a full copy of that map's tiles, ms", result["full_map_copy_ms"], ""),
        ("octomap_insert_ms (pyoctomap, same cloud)", oct_ms, "DESIGN.md ~1100"),
        ("octomap insert, max_range 3 m", oct_range_ms, ""),
    ]
    for name, value, note in rows:
        text = "n/a" if value is None else f"{value:12.2f}"
        print(f"{name:<42}{text:>12}  {note}")
    if oct_err:
        print(f"  octomap: {oct_err}")
    print(f"(medians of {repeats} runs; 1-min load average {result['load_average_1min']:.2f})")
    if table_tiles:
        print("\nTile size (cells per side): update time and corridor memory")
        print(f"{'T':>4}{'insert ms':>11}{'process ms':>12}{'full ms':>10}{'cache ms':>10}"
              f"{'corridor MB':>13}{'tiles':>9}")  # fmt: skip
        for r in table_tiles:
            print(
                f"{r['tile_cells']:>4}{r['insert_ms']:>11.2f}{r['process_ms']:>12.2f}"
                f"{r['full_update_ms']:>10.2f}{r['cache_build_ms']:>10.2f}"
                f"{r['corridor_map_mb']:>13.2f}{r['corridor_tiles']:>9}"
            )
        result["tile_table"] = table_tiles
    if args.json:
        print(json.dumps(result))
    return 0
