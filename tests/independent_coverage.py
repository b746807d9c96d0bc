"""An independent scoring of an explore run's coverage, written from the README's definition
alone (issue 16: a run's reported coverage was 0.06 below an independent scoring): known map
cells among the truly reachable ones, i.e. cells whose highest terrain point differs from each
4-neighbour's by at most g_max (eq. (24); the outside of the terrain is no ground), farther than
the robot radius from any other cell, 8-connected to the start cell. It shares no code with
hexdrake.evaluation: its own resampling (the max over every heightfield sample overlapping a
cell), its own step test and growth. No slope filter: compare on terrains it does not change
(the chimney's flat panels).

    python tests/independent_coverage.py OUT_DIR   # reported vs independent coverage of a run
"""

import json
import sys

import numpy as np
from scipy import ndimage


def cell_max_heights(H: np.ndarray, h_res: float, h_origin, extent, res: float):
    """(heights (I, J), origin (2,)) of the map lattice cells inside extent: each the max over
    the heightfield samples (squares of h_res from h_origin) that overlap the cell."""
    lo = np.ceil(np.array(extent[:2]) / res - 1e-9).astype(int)
    hi = np.floor(np.array(extent[2:]) / res + 1e-9).astype(int)
    ni, nj = hi - lo
    out = np.empty((ni, nj))
    for a in range(ni):
        x = (lo[0] + a) * res
        ka = max(0, int(np.floor((x - h_origin[0]) / h_res + 1e-9)))
        kb = min(H.shape[0], int(np.ceil((x + res - h_origin[0]) / h_res - 1e-9)))
        row = H[ka:kb].max(axis=0)
        for b in range(nj):
            y = (lo[1] + b) * res
            la = max(0, int(np.floor((y - h_origin[1]) / h_res + 1e-9)))
            lb = min(H.shape[1], int(np.ceil((y + res - h_origin[1]) / h_res - 1e-9)))
            out[a, b] = row[la:lb].max()
    return out, lo * res


def reachable(heights: np.ndarray, origin, res: float, g_max: float, radius: float, start):
    ni, nj = heights.shape
    P = np.pad(heights, 1, constant_values=np.nan)
    step = np.zeros_like(heights)
    for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        n = P[1 + di : 1 + di + ni, 1 + dj : 1 + dj + nj]
        step = np.maximum(step, np.where(np.isnan(n), 0.0, np.abs(n - heights)))
    ok = step <= g_max
    ground = np.pad(ok, 1, constant_values=False)  # nothing to stand on outside
    dist = ndimage.distance_transform_edt(ground)[1:-1, 1:-1] * res
    clear = ok & (dist > radius)
    labels, _ = ndimage.label(clear, structure=np.ones((3, 3), bool))
    i, j = (np.floor((np.asarray(start[:2]) - origin) / res)).astype(int)
    return labels == labels[i, j] if labels[i, j] else np.zeros_like(clear)


def known_on_lattice(cell_class: np.ndarray, map_origin, origin, shape, res: float):
    """The map's known cells (class != UNKNOWN = 0) placed on the truth lattice."""
    out = np.zeros(shape, bool)
    off = np.round((np.asarray(map_origin) - origin) / res).astype(int)
    ii, jj = np.nonzero(cell_class != 0)
    ii, jj = ii + off[0], jj + off[1]
    keep = (ii >= 0) & (ii < shape[0]) & (jj >= 0) & (jj < shape[1])
    out[ii[keep], jj[keep]] = True
    return out


def score_run(out_dir: str) -> dict:
    from hexdrake.mapping import ElevationMap
    from hexdrake.scenarios import load_scenario
    from hexdrake.terrain.generators import make_terrain

    s = load_scenario(f"{out_dir}/scenario.yaml")
    hf = make_terrain(s.terrain)
    m = s.mapping
    h, origin = cell_max_heights(hf.heights, hf.resolution, hf.origin, hf.extent, m.resolution)
    reach = reachable(h, origin, m.resolution, m.max_step, m.robot_radius, s.robot.start)
    L = ElevationMap.load(f"{out_dir}/map.npz").dense_all()
    known = known_on_lattice(L.cell_class, L.origin, origin, h.shape, m.resolution)
    reported = json.load(open(f"{out_dir}/metrics.json"))
    return {
        "reported_coverage": reported["coverage"],
        "reported_reachable_m2": reported.get("reachable_area_m2"),
        "independent_coverage": round(float((known & reach).sum() / reach.sum()), 4),
        "independent_reachable_m2": round(float(reach.sum()) * m.resolution**2, 3),
    }


if __name__ == "__main__":
    print(json.dumps(score_run(sys.argv[1]), indent=1))
