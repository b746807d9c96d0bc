"""Scan-to-map registration: corrects a drifting odometry (the T265's ~1 % of distance) against the
elevation map it is building. Not in the thesis, which maps with the raw tracking-camera pose;
opt-in (`localization.map_registration.enabled: true`), because on our scenarios it does not yet
lower the map error reliably (docs/localization.md, "Scan-to-map registration").

Why: a 2.5D map built in a drifting frame puts a wall's top onto the ground beside it once the
drift passes a cell (7.5 cm), and a revisit with a different drift blurs every step edge. The map
itself is the best reference the robot has: cells seen earlier (with less drift) anchor the new
scan, as a laser SLAM matches a scan to its occupancy grid (Hector SLAM, Kohlbrecher 2011) and as
2.5D map-based localizers match height grids.

Method (vectorised/compiled, about 15 ms per depth image on one core):
1. The scan is reduced to its highest point per fine cell (res / 2), each at its own (x, y),
   placed with the current corrected pose; tops from the image's top rows (clipped walls) and
   the robot's body are dropped.
2. Candidate rigid shifts (dx, dy, dyaw about the robot) are scored by rasterising the shifted
   points onto the map lattice with the map's own highest-point rule and taking the mean
   truncated squared height difference over a fixed set of the map's confident cells that have
   relief (a cell the shifted scan no longer fills keeps its unshifted error, so running off
   difficult cells earns nothing; flat cells say nothing about x and y). A coarse xy grid over the
   search range, then a fine xy x yaw grid around its best; both smoothed over neighbouring shifts.
3. The costs become a likelihood over the candidates; its mean and covariance are the shift
   measurement, and directions spread nearly as wide as the grid (flat ground, along a wall) are
   dropped. The correction is a Kalman estimate whose uncertainty grows with the distance
   travelled like the odometry's drift; a shift the drift cannot explain is gated out. Height is
   corrected by the robust median difference.
"""

from dataclasses import dataclass

import numba
import numpy as np
from scipy import ndimage

from hexdrake.localization.params import MapRegistrationParams


@dataclass
class RegistrationResult:
    """One scan's measured shift: apply (dyaw, dx, dy) about `pivot`, then dz."""

    ok: bool
    shift: np.ndarray  # (3,) dyaw [rad], dx, dy [m]
    covariance: np.ndarray  # (3, 3)
    dz: float  # m
    overlap: int  # map cells compared at the best shift
    cost: float  # m^2, mean truncated squared difference at the best shift
    cost_zero: float  # m^2, the same with no shift
    reason: str = ""


@numba.njit(cache=True, nogil=True)
def _rasterize(px, py, pz, pivot, cand, origin, inv_res, k, best, fill, stamp):  # pragma: no cover
    """Highest point and point count per map cell of the scan shifted by cand = (dyaw, dx, dy);
    the cells touched in this pass carry stamp k."""
    ni, nj = best.shape
    c = np.cos(cand[0])
    s = np.sin(cand[0])
    tx = pivot[0] + cand[1] - origin[0]
    ty = pivot[1] + cand[2] - origin[1]
    for n in range(px.shape[0]):
        i = int(np.floor((c * px[n] - s * py[n] + tx) * inv_res))
        j = int(np.floor((s * px[n] + c * py[n] + ty) * inv_res))
        if i < 0 or j < 0 or i >= ni or j >= nj:
            continue
        if stamp[i, j] != k:
            stamp[i, j] = k
            best[i, j] = pz[n]
            fill[i, j] = 1
        else:
            fill[i, j] += 1
            if pz[n] > best[i, j]:
                best[i, j] = pz[n]


@numba.njit(cache=True, nogil=True)
def _score(px, py, pz, pivot, cands, elev, ref_i, ref_j, ref_e, origin, inv_res, dz, tau2,
           min_fill):  # fmt: skip  # pragma: no cover - compiled
    """Mean truncated squared height difference per candidate (dyaw, dx, dy) over a fixed set of
    reference cells. A cell that the shifted scan covers with fewer than min_fill fine points
    (seen in part: edge of the view, of a shadow) keeps its unshifted error ref_e, so moving the
    scan off difficult cells earns nothing."""
    ni, nj = elev.shape
    k_n = cands.shape[0]
    cost = np.empty(k_n)
    best = np.empty((ni, nj))
    fill = np.zeros((ni, nj), np.int64)
    stamp = np.full((ni, nj), -1, np.int64)
    n_ref = ref_i.shape[0]
    for k in range(k_n):
        _rasterize(px, py, pz, pivot, cands[k], origin, inv_res, k, best, fill, stamp)
        acc = 0.0
        for t in range(n_ref):
            i = ref_i[t]
            j = ref_j[t]
            if stamp[i, j] == k and fill[i, j] >= min_fill:
                r = best[i, j] - elev[i, j] - dz
                acc += min(r * r, tau2)
            else:
                acc += ref_e[t]
        cost[k] = acc / max(n_ref, 1)
    return cost


@numba.njit(cache=True, nogil=True)
def _raster(px, py, pz, pivot, shift, shape, origin, inv_res):  # pragma: no cover - compiled
    """(top, fill) per map cell of the scan shifted by (dyaw, dx, dy); top -inf where empty."""
    best = np.full(shape, -np.inf)
    fill = np.zeros(shape, np.int64)
    stamp = np.full(shape, -1, np.int64)
    _rasterize(px, py, pz, pivot, shift, origin, inv_res, 0, best, fill, stamp)
    return best, fill


def _weighted_moments(cands, cost, n_ref: int, p: MapRegistrationParams):
    """Best, mean and covariance of the candidates under the likelihood
    exp(-n_eff (c - c_min) / 2 c0) of the mean squared difference c over n_ref cells."""
    k = int(np.argmin(cost))
    c0 = max(float(cost[k]), p.noise_floor**2)  # the residual variance at the best shift
    n_eff = max(n_ref / p.cell_correlation, 1.0)
    w = np.exp(-0.5 * n_eff * (cost - cost[k]) / c0)
    w /= w.sum()
    mean = w @ cands
    d = cands - mean
    cov = (w[:, None] * d).T @ d
    return cands[k], mean, cov, float(cost[k])


def _drop_flat(mean, cov, flat_sigma):
    """Directions whose spread is nearly the search grid's own carry no information (flat
    ground, along a wall): their variance becomes huge and their shift zero."""
    ev, V = np.linalg.eigh(cov)
    info = ev < flat_sigma**2
    z = V.T @ mean
    z[~info] = 0.0
    ev = np.where(info, ev, 1e6)
    return V @ z, (V * ev) @ V.T


def _top_points(pts, sensor, robot, fres, sensor_range, body_radius, body_height, clipped=None):
    """The highest point of each fine cell, at its own (x, y): the shifted scan then crosses the
    map's cell borders point by point, so the cost varies smoothly with the shift. A cell whose
    highest point is `clipped` (from the image's top rows: the surface goes on out of view, as a
    wall does) has a view-dependent top and is dropped. (Using such a top as a lower bound of the
    map's height instead made the registration worse in the yard and the corridor.)"""
    ok = np.all(np.isfinite(pts), axis=1)
    ok &= np.sum((pts - sensor) ** 2, axis=1) <= sensor_range**2
    body = np.sum((pts[:, :2] - robot[:2]) ** 2, axis=1) < body_radius**2
    ok &= ~(body & (pts[:, 2] > sensor[2] - body_height))
    flags = np.zeros(len(pts), bool) if clipped is None else np.asarray(clipped, dtype=bool)
    pts, flags = pts[ok], flags[ok]
    if len(pts) == 0:
        return pts
    ij = np.floor(pts[:, :2] / fres).astype(np.int64)
    key = (ij[:, 0] << 32) + (ij[:, 1] & 0xFFFFFFFF)
    order = np.lexsort((pts[:, 2], key))
    k = key[order]
    last = order[np.r_[k[1:] != k[:-1], True]]
    return pts[last[~flags[last]]]


def _smooth(cost: np.ndarray, shape, axes=(0, 1)) -> np.ndarray:
    """3-point box average of a cost grid over the translation axes."""
    size = [1] * len(shape)
    for a in axes:
        size[a] = 3
    return ndimage.uniform_filter(cost.reshape(shape), size=size, mode="nearest").ravel()


def _relief(elev: np.ndarray) -> np.ndarray:
    """Height range over each cell's 3 x 3 neighbourhood (unknown cells ignored; 0 alone)."""
    hi = ndimage.maximum_filter(np.where(np.isfinite(elev), elev, -np.inf), size=3)
    lo = ndimage.minimum_filter(np.where(np.isfinite(elev), elev, np.inf), size=3)
    return np.where(np.isfinite(hi) & np.isfinite(lo), hi - lo, 0.0)


def register_scan(
    points_W: np.ndarray,
    sensor_W: np.ndarray,
    robot_W: np.ndarray,
    elevation: np.ndarray,
    variance: np.ndarray,
    origin: np.ndarray,
    resolution: float,
    params: MapRegistrationParams,
    *,
    sensor_range: float = 3.0,
    body_radius: float = 0.2,
    body_height: float = 0.25,
    clipped: np.ndarray | None = None,
) -> RegistrationResult:
    """The shift that best lays a scan (world points placed with the current pose) onto map
    layers (elevation with NaN unknown, variance) on the lattice origin + index * resolution.
    `clipped` (N,) marks points from the image's top rows (see _top_points)."""
    p = params
    none = RegistrationResult(False, np.zeros(3), np.eye(3), 0.0, 0, np.nan, np.nan)
    pts = np.asarray(points_W, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points_W must have shape (N, 3), got {pts.shape}")
    elev = np.asarray(elevation, dtype=np.float64)
    if elev.shape != np.shape(variance) or elev.ndim != 2:
        raise ValueError(
            f"elevation {elev.shape} and variance {np.shape(variance)} must be equal 2-D shapes"
        )
    pts = _top_points(
        pts, np.asarray(sensor_W, float), np.asarray(robot_W, float),
        resolution / p.fine_cells, sensor_range, body_radius, body_height, clipped,
    )  # fmt: skip
    if len(pts) == 0:
        none.reason = "empty scan"
        return none
    pivot = np.asarray(robot_W, dtype=np.float64)[:2]
    px = np.ascontiguousarray(pts[:, 0] - pivot[0])
    py = np.ascontiguousarray(pts[:, 1] - pivot[1])
    pz = np.ascontiguousarray(pts[:, 2])
    usable = np.isfinite(elev) & (np.asarray(variance) <= p.max_variance)
    origin = np.asarray(origin, dtype=np.float64)
    inv = 1.0 / resolution
    zero = np.zeros(3)
    min_fill = int(np.ceil(p.min_cell_fill * p.fine_cells**2))
    top, fill = _raster(px, py, pz, pivot, zero, elev.shape, origin, inv)
    seen = usable & (fill >= min_fill)
    if seen.sum() < p.min_overlap:
        none.overlap = int(seen.sum())
        none.reason = f"overlap {none.overlap} < {p.min_overlap} cells"
        return none
    dz = float(np.median(top[seen] - elev[seen]))
    # Only cells with relief say where the scan lies: on flat ground every shift fits as well,
    # and the floor's millimetre texture would pull the pose along a corridor.
    ref = seen & (_relief(elev) >= p.min_relief)
    n_ref = int(ref.sum())
    if n_ref < p.min_relief_cells:
        none.overlap = n_ref
        none.dz, none.ok = dz, True  # height only
        none.covariance = np.eye(3) * 1e6
        none.reason = f"{n_ref} cells with relief < {p.min_relief_cells}: height only"
        return none
    tau2 = p.truncation**2
    ref_i, ref_j = np.nonzero(ref)
    ref_e = np.minimum((top[ref] - elev[ref] - dz) ** 2, tau2)
    args = (elev, ref_i, ref_j, ref_e, origin, inv, dz, tau2, min_fill)

    n_c = int(round(p.search_xy / p.coarse_step))
    g = np.arange(-n_c, n_c + 1) * p.coarse_step
    X, Y = np.meshgrid(g, g, indexing="ij")
    coarse = np.stack([np.zeros(X.size), X.ravel(), Y.ravel()], axis=1)
    # Smoothed over neighbouring shifts: an edge's staircase on the lattice makes narrow false
    # minima along it; the true basin is wide.
    cost_c = _score(px, py, pz, pivot, coarse, *args)
    if p.smooth_cost:
        cost_c = _smooth(cost_c, X.shape)
    best_c, _, cov_c, _ = _weighted_moments(coarse, cost_c, n_ref, p)
    if np.max(np.abs(best_c[1:])) > p.search_xy - 0.5 * p.coarse_step:
        none.overlap = n_ref
        none.reason = "best shift on the search border: no basin found"
        return none
    # the fine search is centred on the coarse best with its unconstrained directions dropped
    # (along a step every shift fits: do not wander along it)
    centre, _ = _drop_flat(best_c[1:], cov_c[1:, 1:], p.flat_sigma_xy)

    n_f = int(round(p.fine_search_xy / p.fine_step))
    f = np.arange(-n_f, n_f + 1) * p.fine_step
    n_y = int(round(p.search_yaw / p.yaw_step))
    a = np.arange(-n_y, n_y + 1) * p.yaw_step
    A, FX, FY = np.meshgrid(a, f + centre[0], f + centre[1], indexing="ij")
    fine = np.stack([A.ravel(), FX.ravel(), FY.ravel()], axis=1)
    cost_f = _score(px, py, pz, pivot, fine, *args)
    if p.smooth_cost:
        cost_f = _smooth(cost_f, A.shape, axes=(1, 2))
    _, mean, cov, cost = _weighted_moments(fine, cost_f, n_ref, p)
    # The fine grid sees one basin only: its xy spread is at least the coarse grid's.
    cov = cov.copy()
    cov[1:, 1:] += cov_c[1:, 1:]
    mean = mean.copy()
    mean[1:], cov[1:, 1:] = _drop_flat(mean[1:], cov[1:, 1:], p.flat_sigma_xy)
    if cov[0, 0] > p.flat_sigma_yaw**2:
        mean[0], cov[0, :], cov[:, 0], cov[0, 0] = 0.0, 0.0, 0.0, 1e6
    cov[1:, 1:] += np.eye(2) * p.min_sigma_xy**2
    cov[0, 0] += p.min_sigma_yaw**2
    top, fill = _raster(px, py, pz, pivot, mean, elev.shape, origin, inv)
    seen = usable & (fill >= min_fill)
    if seen.sum() >= p.min_overlap:
        dz = float(np.median(top[seen] - elev[seen]))
    return RegistrationResult(True, mean, cov, dz, n_ref, cost, float(ref_e.mean()))


class DriftCorrection:
    """The correction C of an odometry pose: p = Rz(yaw) p_odom + t, R = Rz(yaw) R_odom, a Kalman
    estimate whose uncertainty grows with the distance travelled and shrinks with each scan."""

    def __init__(self, params: MapRegistrationParams):
        self.params = params
        self.yaw = 0.0
        self.t = np.zeros(3)
        self.P = np.zeros((3, 3))  # over (yaw, x, y) of the shift about the robot
        self.var_z = 0.0
        self._last = None  # last corrected position, for the distance travelled
        self.updates = 0
        self.rejected = 0  # shifts refused by the gate

    # [yaw, t (3), P (9), var_z, last position (3), has-last flag, updates applied]
    STATE_SIZE = 19

    def state(self) -> np.ndarray:
        last = np.zeros(3) if self._last is None else self._last
        return np.r_[self.yaw, self.t, self.P.ravel(), self.var_z, last,
                     float(self._last is not None), self.updates]  # fmt: skip

    def set_state(self, x) -> None:
        x = np.asarray(x, dtype=float)
        self.yaw, self.t = float(x[0]), x[1:4].copy()
        self.P, self.var_z = x[4:13].reshape(3, 3).copy(), float(x[13])
        self._last = x[14:17].copy() if x[17] > 0 else None
        self.updates = int(x[18])

    def apply(self, p_odom, R_odom):
        """Corrected (position, rotation matrix) of an odometry pose."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return Rz @ np.asarray(p_odom, float) + self.t, Rz @ np.asarray(R_odom, float)

    def predict(self, p_corrected) -> None:
        """Grows the uncertainty by the distance travelled since the last call."""
        p_now = np.asarray(p_corrected, dtype=float)
        if self._last is not None:
            ds = float(np.linalg.norm(p_now[:2] - self._last[:2]))
            q = self.params
            self.P += np.diag([q.drift_yaw**2, q.drift_xy**2, q.drift_xy**2]) * ds
            self.var_z += q.drift_z**2 * ds
        self._last = p_now

    def update(self, result: RegistrationResult, pivot_W) -> np.ndarray:
        """Applies a scan's measured shift through the Kalman gain; returns the applied shift."""
        if not result.ok:
            return np.zeros(4)
        p = self.params
        S = self.P + result.covariance
        d2 = float(result.shift @ np.linalg.solve(S, result.shift))
        if d2 > p.gate_chi2:
            # a shift the drift so far cannot explain (a false match): only the height is used
            self.rejected += 1
            result = RegistrationResult(True, np.zeros(3), np.eye(3) * 1e6, result.dz,
                                        result.overlap, result.cost, result.cost_zero)  # fmt: skip
            S = self.P + result.covariance
        K = self.P @ np.linalg.inv(S)
        d = K @ result.shift
        # never more than max_gain of the measured shift (a wrong match moves the pose a little)
        for sl in (slice(0, 1), slice(1, 3)):
            lim = p.max_gain * np.linalg.norm(result.shift[sl])
            norm = np.linalg.norm(d[sl])
            if norm > lim:
                d[sl] *= lim / norm
        self.P = (np.eye(3) - K) @ self.P
        self.P = 0.5 * (self.P + self.P.T)
        kz = self.var_z / (self.var_z + p.sigma_z**2) if self.var_z > 0 else 0.0
        dz = min(kz, p.max_gain) * result.dz
        self.var_z *= 1.0 - kz
        # compose the shift about the pivot with the current correction
        c, s = np.cos(d[0]), np.sin(d[0])
        Rz = np.array([[c, -s], [s, c]])
        piv = np.asarray(pivot_W, dtype=float)[:2]
        self.t[:2] = Rz @ (self.t[:2] - piv) + piv + d[1:]
        self.t[2] -= dz
        self.yaw += d[0]
        self.updates += 1
        return np.r_[d, -dz]
