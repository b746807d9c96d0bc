"""Point-cloud preprocessing and Kalman height fusion (thesis 4.3, eq. (22)-(23), ERRATA 3).

A cloud is filtered (non-finite, beyond range, on the robot body), reduced to its highest point per
map cell in one compiled pass, and each such point is fused into its cell with the D435 noise
model sigma = a + b (d - c)^2 + lateral d of the ETH elevation mapping, or (MapParams.noise_model
"lidar", the tracked robot's LMS151) the range error along the beam and the pointing error across
it (lidar_height_sigma).
"""

import numba
import numpy as np


def height_sigma(depth, a: float, b: float, c: float, lateral: float):
    """Standard deviation (m) of a height measured at depth `depth` (m): ERRATA 3."""
    depth = np.asarray(depth)
    return a + b * (depth - c) ** 2 + lateral * depth


NOISE_MODELS = ("d435", "lidar")
_MIN_SIGMA = 1e-3  # m: no height is known better than this


def lidar_height_sigma(
    rng, up, range_sigma: float, systematic: float, angular_sigma: float, edge_slope: float = 0.0
):
    """Standard deviation (m) of the height of a LIDAR return at range `rng` (m) whose beam's
    unit direction has the vertical component `up` (issue 12: the SICK LMS151). The range error
    lies along the beam: 1-sigma range_sigma (the datasheet's statistical error) and a bias
    within +-systematic (uniform: variance systematic^2 / 3), seen in the height as up times
    it; the pointing error (angular_sigma, rad: the pose's attitude error) moves the return
    across the beam by rng angular_sigma, seen in the height as sqrt(1 - up^2) times it. A
    beam straight down measures the height to range_sigma, a level one to rng angular_sigma.
    edge_slope k adds the return's horizontal error (the range error's horizontal part, the
    pointing error's vertical one) seen through a slope of k: on a wall's edge a return a few
    cm off lands a wall's height off, and with k = 0 a level beam's far wall top outranked the
    floor seen nearby (the map's conflict gate keeps the smaller variance: the basement's map
    error 5.40 cm, 1.81 with k = 1). k = 1 makes the variance the return's whole position
    variance, range_sigma^2 + systematic^2 / 3 + (rng angular_sigma)^2, whichever way it points."""
    rng = np.asarray(rng, dtype=np.float64)
    up = np.clip(np.asarray(up, dtype=np.float64), -1.0, 1.0)
    var_r = range_sigma * range_sigma + systematic * systematic / 3.0
    var_a = (rng * angular_sigma) ** 2
    u2 = up * up
    var = u2 * var_r + (1.0 - u2) * var_a
    if edge_slope > 0.0:
        var = var + edge_slope * edge_slope * ((1.0 - u2) * var_r + u2 * var_a)
    return np.maximum(np.sqrt(var), _MIN_SIGMA)


def cloud_height_sigma(params, p_C, R_WC) -> np.ndarray:
    """Height 1-sigma (N,) of a cloud (N, 3) in the sensor frame C seen with the world rotation
    R_WC (3, 3), by the MapParams' noise_model: "d435" the depth camera's model on the depth
    along C's z (ERRATA 3; exactly height_sigma(p_C[:, 2])), "lidar" lidar_height_sigma on the
    range |p_C| and the beam's vertical component (R_WC p_C)_z / |p_C| (a point behind the
    robot is as good as one ahead)."""
    p_C = np.asarray(p_C)
    if getattr(params, "noise_model", "d435") != "lidar":
        return height_sigma(
            p_C[:, 2], params.noise_a, params.noise_b, params.noise_c, params.noise_lateral
        )
    rng = np.linalg.norm(p_C, axis=1)
    R = np.asarray(R_WC, dtype=np.float64)
    up = (p_C @ R[2, :]) / np.maximum(rng, 1e-9)
    return lidar_height_sigma(
        rng, up, params.lidar_range_sigma, params.lidar_systematic, params.lidar_angular_sigma,
        params.lidar_edge_slope,
    )  # fmt: skip


def fuse(h_prior, var_prior, z, var_z, conflict_gate: float = 0.0):
    """Eq. (22)-(23): fuse measurements z (variance var_z) into priors (h, var); unknown priors
    (var inf or h NaN) take the measurement. Returns (h, var) as new arrays.

    conflict_gate > 0 (not in the thesis): a measurement farther than conflict_gate combined
    standard deviations from its cell is not averaged in; the better of the two (smaller
    variance) is kept. Two views that disagree by a wall's height are not both right: averaging
    them gives a height neither saw, and the nearer view is the one to believe."""
    h_prior = np.asarray(h_prior)
    var_prior = np.asarray(var_prior)
    known = np.isfinite(var_prior) & np.isfinite(h_prior)
    vp = np.where(known, var_prior, 0.0)
    hp = np.where(known, h_prior, 0.0)
    s = var_z + vp
    h = np.where(known, (var_z * hp + vp * z) / s, z)  # eq. (22)
    var = np.where(known, var_z * vp / s, var_z)  # eq. (23)
    if conflict_gate > 0:
        conflict = known & ((z - hp) ** 2 > conflict_gate**2 * s)
        take = conflict & (var_z < vp)
        keep = conflict & ~take
        h = np.where(take, z, np.where(keep, hp, h))
        var = np.where(take, var_z, np.where(keep, vp, var))
    return h, var


@numba.njit(cache=True, nogil=True)
def _kept(range_sq, bx, by, z, range2, body_r2, body_zmin):  # pragma: no cover - compiled
    """The map's point filter: within sensor range (range_sq, the squared distance from the
    sensor) and not on the robot's body (bx, by from its centre, z above body_zmin)."""
    return range_sq <= range2 and not (bx * bx + by * by < body_r2 and z > body_zmin)


@numba.njit(cache=True, nogil=True)
def _highest_per_cell(
    points, origin, axis, use_axis, range2, body_xy, body_r2, body_zmin, inv_res
):  # pragma: no cover - compiled
    n = points.shape[0]
    ci = np.empty(n, np.int64)
    cj = np.empty(n, np.int64)
    keep = np.zeros(n, np.bool_)
    imin = jmin = 1 << 62
    imax = jmax = -(1 << 62)
    for k in range(n):
        x = points[k, 0]
        y = points[k, 1]
        z = points[k, 2]
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
            continue
        dx = x - origin[0]
        dy = y - origin[1]
        dz = z - origin[2]
        if not _kept(dx * dx + dy * dy + dz * dz, x - body_xy[0], y - body_xy[1], z, range2,
                     body_r2, body_zmin):  # fmt: skip
            continue
        i = np.int64(np.floor(x * inv_res))
        j = np.int64(np.floor(y * inv_res))
        ci[k] = i
        cj[k] = j
        keep[k] = True
        imin = min(imin, i)
        imax = max(imax, i)
        jmin = min(jmin, j)
        jmax = max(jmax, j)
    if imax < imin:
        e = np.empty(0, np.int64)
        return e, e.copy(), np.empty(0, np.float64), np.empty(0, np.float64), 0, e.copy()
    ni = imax - imin + 1
    nj = jmax - jmin + 1
    n_kept = 0
    for k in range(n):
        if keep[k]:
            n_kept += 1
    if ni * nj <= max(8 * n_kept, 1 << 20):  # a dense scratch grid over the cloud's extent
        best = np.full(ni * nj, -1, np.int64)
        for k in range(n):
            if not keep[k]:
                continue
            key = (ci[k] - imin) * nj + (cj[k] - jmin)
            b = best[key]
            if b < 0 or points[k, 2] > points[b, 2]:
                best[key] = k
        winners = best[best >= 0]
    else:  # a sparse cloud over a huge extent: sort the kept points by cell instead
        idx = np.flatnonzero(keep)
        keys = (ci[idx] - imin) * nj + (cj[idx] - jmin)
        order = np.argsort(keys, kind="mergesort")
        winners = np.empty(idx.size, np.int64)
        m = 0
        start = 0
        while start < idx.size:
            stop = start
            top = idx[order[start]]
            while stop < idx.size and keys[order[stop]] == keys[order[start]]:
                k = idx[order[stop]]
                if points[k, 2] > points[top, 2]:
                    top = k
                stop += 1
            winners[m] = top
            m += 1
            start = stop
        winners = winners[:m]
    m = winners.size
    out_i = np.empty(m, np.int64)
    out_j = np.empty(m, np.int64)
    out_z = np.empty(m, np.float64)
    out_d = np.empty(m, np.float64)
    for m in range(winners.size):
        k = winners[m]
        out_i[m] = ci[k]
        out_j[m] = cj[k]
        out_z[m] = points[k, 2]
        dx = points[k, 0] - origin[0]
        dy = points[k, 1] - origin[1]
        dz = points[k, 2] - origin[2]
        if use_axis:
            out_d[m] = dx * axis[0] + dy * axis[1] + dz * axis[2]
        else:
            out_d[m] = np.sqrt(dx * dx + dy * dy + dz * dz)
    return out_i, out_j, out_z, out_d, n_kept, winners


def highest_per_cell(
    points_W: np.ndarray,
    p_WS: np.ndarray,
    resolution: float,
    sensor_range: float,
    *,
    optical_axis_W: np.ndarray | None = None,
    p_WR: np.ndarray | None = None,
    body_radius: float = 0.0,
    body_height: float = 0.0,
    return_index: bool = False,
):
    """Filter a cloud and keep its highest point per cell.

    Drops non-finite points, points farther than `sensor_range` from the sensor p_WS, and points
    within `body_radius` (horizontally) of the robot p_WR (default: the sensor) that are higher
    than `body_height` below the sensor. Returns (i, j, z, depth, n_kept): global cell indices,
    the height of the highest point per touched cell (row-major order of (i, j)) and its depth,
    along `optical_axis_W` if given, else the range. return_index: a sixth array, the index
    of each cell's highest point in points_W.
    """
    p_WS = np.asarray(p_WS, dtype=np.float64)
    body_xy = p_WS[:2] if p_WR is None else np.asarray(p_WR, dtype=np.float64)[:2]
    use_axis = optical_axis_W is not None
    axis = np.zeros(3) if optical_axis_W is None else np.asarray(optical_axis_W, dtype=np.float64)
    if points_W.dtype not in (np.float32, np.float64):
        points_W = points_W.astype(np.float64)
    out = _highest_per_cell(
        points_W,
        p_WS,
        axis,
        use_axis,
        float(sensor_range) ** 2,
        np.ascontiguousarray(body_xy),
        float(body_radius) ** 2,
        float(p_WS[2] - body_height),
        1.0 / float(resolution),
    )
    return out if return_index else out[:5]


@numba.njit(cache=True, nogil=True)
def _place_cloud(p_C, R, t, range2, body_xy, body_r2, body_zmin):  # pragma: no cover - compiled
    n = p_C.shape[0]
    p_W = np.empty((n, 3))
    keep = np.empty(n, np.bool_)
    for k in range(n):
        x, y, z = p_C[k, 0], p_C[k, 1], p_C[k, 2]
        for d in range(3):
            p_W[k, d] = R[d, 0] * x + R[d, 1] * y + R[d, 2] * z + t[d]
        keep[k] = _kept(x * x + y * y + z * z, p_W[k, 0] - body_xy[0], p_W[k, 1] - body_xy[1],
                        p_W[k, 2], range2, body_r2, body_zmin)  # fmt: skip
    return p_W, keep


def place_cloud(points_C, X_WC, sensor_range: float, robot_xy, body_radius: float,
                body_height: float):  # fmt: skip
    """A cloud (N, 3) in the sensor frame placed in the world by X_WC (4, 4), and which points
    the map keeps (highest_per_cell's rule): within sensor_range of the sensor and not on the
    robot body (within body_radius of robot_xy and higher than body_height below the sensor).
    Returns (p_W (N, 3), keep (N,) bool) in one compiled pass."""
    X = np.asarray(X_WC, dtype=np.float64)
    return _place_cloud(
        np.ascontiguousarray(points_C, dtype=np.float64), np.ascontiguousarray(X[:3, :3]),
        np.ascontiguousarray(X[:3, 3]), float(sensor_range) ** 2,
        np.ascontiguousarray(np.asarray(robot_xy, dtype=np.float64)[:2]), float(body_radius) ** 2,
        float(X[2, 3] - body_height),
    )  # fmt: skip
