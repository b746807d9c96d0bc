"""Traversability eq. (24), the slope and roughness filters, growing untraversable cells and the
distance cost (thesis 4.3.2-4.3.3).

Eq. (24) bounds the step between neighbouring cells only, so with 7.5 cm cells it admits slopes
up to atan(g_max / res) (47 deg at 80 mm), more than the gait holds. As in ETH's traversability
filters, a least-squares plane is also fitted over the robot's footprint (a square window of
2 k + 1 cells) at every cell, from box sums of the moments of z, x z, y z (O(cells)); a cell whose
plane is steeper than max_slope_deg, or whose heights leave that plane by more than
max_roughness (RMS), is untraversable too (not in the thesis; docs/mapping.md).

Growing and the distance cost both use one exact Euclidean distance transform (Felzenszwalb and
Huttenlocher, compiled), so obstacles grow by a true circle and the cost of Algorithm 1 has no D8
octagon artefacts (ERRATA 4). All functions work on dense arrays indexed [i, j].
"""

import math
from dataclasses import dataclass

import numba
import numpy as np

from hexdrake.mapping.layers import CellClass

_INF = 1e18


@numba.njit(cache=True, nogil=True)
def _edt_1d(f, d, v, z, n):  # pragma: no cover - compiled
    k = 0
    v[0] = 0
    z[0] = -_INF
    z[1] = _INF
    for q in range(1, n):
        s = ((f[q] + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * q - 2.0 * v[k])
        while s <= z[k]:
            k -= 1
            s = ((f[q] + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * q - 2.0 * v[k])
        k += 1
        v[k] = q
        z[k] = s
        z[k + 1] = _INF
    k = 0
    for q in range(n):
        while z[k + 1] < q:
            k += 1
        d[q] = (q - v[k]) * (q - v[k]) + f[v[k]]


@numba.njit(cache=True, nogil=True)
def _edt_sq(feature):  # pragma: no cover - compiled
    ni, nj = feature.shape
    g = np.empty((ni, nj), np.float64)
    dist = np.full(nj, _INF)
    for i in range(ni):  # exact 1-D distances along each column, swept row by row (cache)
        for j in range(nj):
            if feature[i, j]:
                dist[j] = 0.0
            elif dist[j] < _INF:
                dist[j] += 1.0
            g[i, j] = dist[j]
    dist[:] = _INF
    for i in range(ni - 1, -1, -1):
        for j in range(nj):
            if feature[i, j]:
                dist[j] = 0.0
            elif dist[j] < _INF:
                dist[j] += 1.0
            best = min(dist[j], g[i, j])
            g[i, j] = best * best if best < _INF else _INF
    out = np.empty((ni, nj), np.float64)
    n = max(ni, nj)
    f = np.empty(n, np.float64)
    d = np.empty(n, np.float64)
    v = np.empty(n, np.int64)
    z = np.empty(n + 1, np.float64)
    for i in range(ni):  # lower envelope of parabolas along each row
        for j in range(nj):
            f[j] = g[i, j]
        _edt_1d(f, d, v, z, nj)
        for j in range(nj):
            out[i, j] = d[j]
    return out


def squared_distance(feature: np.ndarray) -> np.ndarray:
    """Squared Euclidean distance, in cells, from each cell to the nearest True cell of
    `feature` (0 on them; >= 1e18 when there is none)."""
    return _edt_sq(np.ascontiguousarray(feature, dtype=np.bool_))


def max_height_difference(elevation: np.ndarray) -> np.ndarray:
    """Eq. (24): g_h(i, j), the largest |h(i, j) - h(n)| over the known 4-neighbours n; 0 for a
    cell with no known neighbour and for unknown cells."""
    h = elevation
    g = np.zeros(h.shape, dtype=h.dtype)
    with np.errstate(invalid="ignore"):
        di = np.abs(h[1:, :] - h[:-1, :])
        dj = np.abs(h[:, 1:] - h[:, :-1])
    np.fmax(g[1:, :], di, out=g[1:, :])  # fmax ignores the NaN of unknown neighbours
    np.fmax(g[:-1, :], di, out=g[:-1, :])
    np.fmax(g[:, 1:], dj, out=g[:, 1:])
    np.fmax(g[:, :-1], dj, out=g[:, :-1])
    return g


def untraversable(elevation: np.ndarray, max_step: float) -> np.ndarray:
    """Known cells whose eq. (24) height difference exceeds g_max."""
    return np.isfinite(elevation) & (max_height_difference(elevation) > max_step)


@dataclass(frozen=True)
class SlopeRule:
    """The footprint plane-fit filter: window half-side in cells and the limits."""

    half_cells: int  # k: the window is (2 k + 1)^2 cells around the cell
    resolution: float  # m, cell size
    max_slope_deg: float = 90.0  # deg; 90 = no slope limit
    max_roughness: float = math.inf  # m, RMS residual of the plane; inf = no limit
    min_known: float = 0.5  # fraction of the window that must be known to judge a cell
    margin: float = 0.0  # m, such cells grow by this (not by the robot radius)

    @property
    def active(self) -> bool:
        return self.half_cells > 0 and (self.max_slope_deg < 90.0 or self.max_roughness < math.inf)


def slope_rule(params) -> SlopeRule | None:
    """The SlopeRule of a MapParams (None when its slope filter is off). The window never
    reaches beyond the grown circle (k res sqrt(2) <= robot_radius): see slope_untraversable."""
    if not params.slope_filter:
        return None
    res = params.resolution
    k = min(
        math.floor(params.slope_radius / res + 1e-9),
        math.floor(params.robot_radius / (res * math.sqrt(2.0)) + 1e-9),
    )
    rule = SlopeRule(
        k,
        res,
        params.max_slope_deg,
        params.max_roughness,
        params.slope_min_known,
        params.slope_margin,
    )
    return rule if rule.active else None


def class_reach_cells(params) -> int:
    """Cells away whose heights a cell's class may depend on (frontier rules included): eq. (24)
    1, growing ceil(robot_radius / res), frontier rules 1; with the slope filter, its window k,
    the step check of that window 1 and its margin ceil(slope_margin / res)."""
    res = params.resolution
    reach = math.ceil(params.robot_radius / res - 1e-9)
    rule = slope_rule(params)
    if rule is not None:
        reach = max(reach, rule.half_cells + math.ceil(rule.margin / res - 1e-9))
    return reach + 2


@numba.njit(cache=True, nogil=True)
def _box_sums(a, k):  # pragma: no cover - compiled
    """Sums of a (C, I, J) stack over the (2k+1)^2 window of every cell (zero outside), by
    prefix sums along each axis."""
    nc, ni, nj = a.shape
    out = np.empty_like(a)
    pre = np.empty((ni + 1, nj))
    row = np.empty(nj + 1)
    for c in range(nc):
        pre[0, :] = 0.0
        for i in range(ni):  # along i, row by row (contiguous)
            for j in range(nj):
                pre[i + 1, j] = pre[i, j] + a[c, i, j]
        for i in range(ni):
            lo, hi = max(i - k, 0), min(i + k + 1, ni)
            for j in range(nj):
                out[c, i, j] = pre[hi, j] - pre[lo, j]
        for i in range(ni):  # along j
            row[0] = 0.0
            for j in range(nj):
                row[j + 1] = row[j] + out[c, i, j]
            for j in range(nj):
                out[c, i, j] = row[min(j + k + 1, nj)] - row[max(j - k, 0)]
    return out


@numba.njit(cache=True, nogil=True)
def _plane_fit(h, use, k):  # pragma: no cover - compiled
    ni, nj = h.shape
    zsum, n = 0.0, 0
    for i in range(ni):
        for j in range(nj):
            if use[i, j]:
                zsum += h[i, j]
                n += 1
    zref = zsum / n if n else 0.0  # small numbers in the moments
    m = np.zeros((10, ni, nj))
    for i in range(ni):
        for j in range(nj):
            if use[i, j]:
                x, y, z = i - 0.5 * ni, j - 0.5 * nj, h[i, j] - zref
                m[0, i, j] = 1.0
                m[1, i, j] = x
                m[2, i, j] = y
                m[3, i, j] = z
                m[4, i, j] = x * x
                m[5, i, j] = x * y
                m[6, i, j] = y * y
                m[7, i, j] = x * z
                m[8, i, j] = y * z
                m[9, i, j] = z * z
    s = _box_sums(m, k)
    full = (2 * k + 1) ** 2
    gi = np.full((ni, nj), np.nan)
    gj = np.full((ni, nj), np.nan)
    resid = np.full((ni, nj), np.nan)
    frac = np.empty((ni, nj))
    for i in range(ni):
        for j in range(nj):
            w = s[0, i, j]
            frac[i, j] = w / full
            if w < 2.5:
                continue
            mx, my, mz = s[1, i, j] / w, s[2, i, j] / w, s[3, i, j] / w
            cxx = s[4, i, j] / w - mx * mx
            cxy = s[5, i, j] / w - mx * my
            cyy = s[6, i, j] / w - my * my
            cxz = s[7, i, j] / w - mx * mz
            cyz = s[8, i, j] / w - my * mz
            czz = s[9, i, j] / w - mz * mz
            det = cxx * cyy - cxy * cxy
            if not det > 1e-6 * (cxx + cyy) ** 2 + 1e-12:  # the cells lie on a line
                continue
            b = (cyy * cxz - cxy * cyz) / det
            c = (cxx * cyz - cxy * cxz) / det
            gi[i, j] = b
            gj[i, j] = c
            resid[i, j] = np.sqrt(max(czz - b * cxz - c * cyz, 0.0))
    return gi, gj, resid, frac


def plane_fit(elevation: np.ndarray, k: int, use: np.ndarray | None = None):
    """Least-squares plane z = a + b x + c y over the (2 k + 1)^2 window of every cell, from the
    known cells of the window (and `use`, when given). Returns (gradient (I, J, 2) in height per
    cell, rms residual (I, J) in height units, fraction of the window used (I, J)); NaN where
    the window's cells do not pin a plane down (fewer than 3, or all on a line). The window sums
    are prefix sums along each axis: O(cells) whatever k."""
    h = np.ascontiguousarray(elevation, dtype=np.float64)
    w = np.isfinite(h)
    if use is not None:
        w &= use
    gi, gj, resid, frac = _plane_fit(h, w, int(k))
    return np.stack([gi, gj], axis=-1), resid, frac


def _box_count(mask: np.ndarray, k: int) -> np.ndarray:
    """Number of True cells in the (2k+1)^2 window of every cell."""
    return _box_sums(mask.astype(np.float64)[None], int(k))[0]


def slope_untraversable(
    elevation: np.ndarray, step_untrav: np.ndarray, rule: SlopeRule
) -> np.ndarray:
    """Known cells whose footprint plane is too steep or too rough (SlopeRule), and whose own
    3 x 3 neighbourhood is too (the ground under the centre, not only somewhere in the window).

    A window holding an eq. (24) step face is not judged: the plane would span two levels (a
    floor and a wall top), and a cell that close to a step face lies within the robot radius of
    it, so growing takes it out already (slope_rule keeps k res sqrt(2) <= robot_radius). The
    3 x 3 test does the same for two levels that an unseen gap separates (a floor behind a box's
    shadow and the box top: no step face is known there, but the floor cell is flat).
    Too steep or rough cells grow by rule.margin only: their judgement spans the footprint."""
    if rule is None or not rule.active:
        return np.zeros(np.shape(elevation), dtype=bool)
    k = rule.half_cells
    near_step = _box_count(step_untrav, k) > 0.5
    judged = np.isfinite(elevation) & ~near_step
    if not judged.any():
        return judged
    bad = None
    for half in (k, 1) if k > 1 else (k,):
        grad, resid, frac = plane_fit(elevation, half)
        if half == k:
            judged &= (frac >= rule.min_known - 1e-9) & np.isfinite(resid)
        worse = np.zeros(judged.shape, dtype=bool)
        with np.errstate(invalid="ignore"):
            if rule.max_slope_deg < 90.0:
                tan_max = math.tan(math.radians(rule.max_slope_deg)) * rule.resolution
                worse |= grad[..., 0] ** 2 + grad[..., 1] ** 2 > tan_max * tan_max
            if rule.max_roughness < math.inf:
                worse |= resid > rule.max_roughness
        bad = worse if bad is None else bad & worse
    return judged & bad


def untraversable_cells(
    elevation: np.ndarray, max_step: float, rule: SlopeRule | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(eq. (24) step cells, slope or roughness cells of `rule`): the untraversable cells."""
    step = untraversable(elevation, max_step)
    if rule is None or not rule.active:
        return step, np.zeros(step.shape, dtype=bool)
    return step, slope_untraversable(elevation, step, rule) & ~step


def grown_mask(known: np.ndarray, untrav: np.ndarray, radius_cells: float) -> np.ndarray:
    """Known, traversable cells whose centre lies within `radius_cells` (Euclidean, cell centres)
    of an untraversable cell's centre: the true circle of ERRATA 4."""
    if not untrav.any():
        return np.zeros(untrav.shape, dtype=bool)
    d2 = squared_distance(untrav)
    return known & ~untrav & (d2 <= radius_cells * radius_cells + 1e-9)


def classify(
    elevation: np.ndarray,
    max_step: float,
    grow_radius_cells: float,
    rule: SlopeRule | None = None,
    low_roof: np.ndarray | None = None,
) -> np.ndarray:
    """Cell classes UNKNOWN / TRAVERSABLE / UNTRAVERSABLE / GROWN of a dense elevation array
    (eq. (24), plus the slope and roughness filters of `rule`). low_roof: (same shape) bool,
    known cells whose clearance is below the robot's: untraversable, grown as steps."""
    known = np.isfinite(elevation)
    step, steep = untraversable_cells(elevation, max_step, rule)
    if low_roof is not None:
        step = step | (low_roof & known)
    untrav = step | steep
    grown = grown_mask(known, step, grow_radius_cells)
    if steep.any():
        grown |= grown_mask(known, steep, rule.margin / rule.resolution)
    grown &= ~untrav
    cls = known.astype(np.uint8)  # TRAVERSABLE = 1, UNKNOWN = 0
    cls[untrav] = CellClass.UNTRAVERSABLE
    cls[grown] = CellClass.GROWN
    return cls


def distance_cost(cell_class: np.ndarray, d: float, d_obs: float) -> np.ndarray:
    """Algorithm 1 with the exact Euclidean distance (ERRATA 4): max(0, d_obs - d dist), dist in
    cells to the nearest UNTRAVERSABLE or UNKNOWN cell; d_obs on those cells. float32."""
    obstacle = (cell_class == CellClass.UNTRAVERSABLE) | (cell_class == CellClass.UNKNOWN)
    if not obstacle.any():
        return np.zeros(cell_class.shape, dtype=np.float32)
    dist = np.sqrt(squared_distance(obstacle))
    return np.maximum(0.0, d_obs - d * dist).astype(np.float32)
