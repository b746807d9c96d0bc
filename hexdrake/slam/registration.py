"""Registration of depth clouds for loop closure (not in the thesis): a voxel filter, PCA normals
and point-to-plane ICP over (yaw, x, y, z) with the checks that tell which directions a fit really
pins down (support share, basin restarts); and the same registration through small_gicp, the
library made for it (6-DoF point-to-plane / GICP, multi-threaded), reduced to the same
(yaw, x, y, z) correction. `hexdrake bench slam` measures both side by side.

Roll and pitch are not estimated: the tracking camera holds them with its IMU.
"""

import copy
from dataclasses import dataclass

import numba
import numpy as np
from scipy.spatial import cKDTree

from hexdrake.localization.params import LoopClosureParams

_J = np.array([[0.0, -1.0], [1.0, 0.0]])  # d/dyaw of a planar vector: J v


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def voxel_downsample(points: np.ndarray, voxel: float, return_index: bool = False) -> np.ndarray:
    """One point per voxel: its highest along z (a real point, so in a world-aligned frame the
    highest point of a map cell, the map's own rule, survives the reduction); non-finite points
    are dropped. return_index: the indices of the kept points instead."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    if not voxel > 0:
        raise ValueError(f"voxel must be > 0, got {voxel}")
    if pts.dtype not in (np.float32, np.float64):
        pts = pts.astype(np.float64)
    if len(pts) == 0:
        return np.zeros(0, np.int64) if return_index else np.zeros((0, 3), pts.dtype)
    idx = _highest_per_voxel(pts, 1.0 / float(voxel))
    return idx if return_index else pts[idx]


def voxel_mean(points: np.ndarray, voxel: float) -> np.ndarray:
    """(M, 3) float64 the mean of the points in each voxel (non-finite points dropped). What a
    registration should pair: a voxel's highest point (voxel_downsample, the map's rule) sits
    above the surface by about the depth noise, more at long range, while submaps hold means,
    so highest-against-mean biases the fit's height and, through the range, its yaw."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    if not voxel > 0:
        raise ValueError(f"voxel must be > 0, got {voxel}")
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        return np.zeros((0, 3))
    k = np.floor(pts / voxel).astype(np.int64)
    k -= k.min(axis=0)
    dims = k.max(axis=0) + 1
    key = (k[:, 0] * dims[1] + k[:, 1]) * dims[2] + k[:, 2]
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    out = np.empty((len(cnt), 3))
    for d in range(3):
        out[:, d] = np.bincount(inv, weights=pts[:, d], minlength=len(cnt)) / cnt
    return out


def near_points(target: np.ndarray, source: np.ndarray, margin: float) -> np.ndarray:
    """The target points that can pair with a source point moved by up to `margin`: those in
    the cubes of side `margin` that touch a cube holding a source point (so at least every
    target point within `margin` of one). A k-d tree and normals over only these are what the
    registration needs; the rest of a submap is work for nothing."""
    tgt = np.asarray(target)
    return tgt[near_mask(tgt, source, margin)]


def near_mask(target: np.ndarray, source: np.ndarray, margin: float) -> np.ndarray:
    """near_points as a boolean mask over the target points."""
    tgt = np.asarray(target)
    src = np.asarray(source)
    if len(tgt) == 0 or len(src) == 0:
        return np.zeros(len(tgt), dtype=bool)
    if not margin > 0:
        raise ValueError(f"margin must be > 0, got {margin}")
    lo = np.minimum(src.min(axis=0), tgt.min(axis=0)) - margin
    ks = np.floor((src - lo) / margin).astype(np.int64)
    kt = np.floor((tgt - lo) / margin).astype(np.int64)
    dims = np.maximum(ks.max(axis=0), kt.max(axis=0)) + 2
    occ = np.unique(ks[:, 0] * (dims[1] * dims[2]) + ks[:, 1] * dims[2] + ks[:, 2])
    ox, rem = np.divmod(occ, dims[1] * dims[2])
    oy, oz = np.divmod(rem, dims[2])
    d = np.array([-1, 0, 1])
    dx, dy, dz = (a.ravel() for a in np.meshgrid(d, d, d, indexing="ij"))
    grown = np.unique(((ox[:, None] + dx) * dims[1] + (oy[:, None] + dy)) * dims[2]
                      + (oz[:, None] + dz))  # fmt: skip
    key = (kt[:, 0] * dims[1] + kt[:, 1]) * dims[2] + kt[:, 2]
    return np.isin(key, grown)


@numba.njit(cache=True, nogil=True)
def _highest_per_voxel(pts, inv):  # pragma: no cover - compiled
    n = pts.shape[0]
    ok = np.zeros(n, np.bool_)
    v = np.empty((n, 3), np.int64)
    lo = np.full(3, 1 << 62, np.int64)
    hi = np.full(3, -(1 << 62), np.int64)
    for k in range(n):
        if not (np.isfinite(pts[k, 0]) and np.isfinite(pts[k, 1]) and np.isfinite(pts[k, 2])):
            continue
        ok[k] = True
        for d in range(3):
            v[k, d] = np.int64(np.floor(pts[k, d] * inv))
            lo[d] = min(lo[d], v[k, d])
            hi[d] = max(hi[d], v[k, d])
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return idx
    d1 = hi[1] - lo[1] + 1
    d2 = hi[2] - lo[2] + 1
    key = np.empty(idx.size, np.int64)
    for m in range(idx.size):
        k = idx[m]
        key[m] = ((v[k, 0] - lo[0]) * d1 + (v[k, 1] - lo[1])) * d2 + (v[k, 2] - lo[2])
    order = np.argsort(key)
    out = np.empty(idx.size, np.int64)
    m = 0
    i = 0
    while i < order.size:
        best = idx[order[i]]
        j = i + 1
        while j < order.size and key[order[j]] == key[order[i]]:
            if pts[idx[order[j]], 2] > pts[best, 2]:
                best = idx[order[j]]
            j += 1
        out[m] = best
        m += 1
        i = j
    return out[:m]


def estimate_normals(points: np.ndarray, tree: cKDTree, k: int = 10):
    """Unit normals by PCA over the k nearest neighbours and a planarity flag (the smallest
    eigenvalue below a tenth of the middle one): points on edges and clutter get no normal.
    The neighbours come from the k-d tree; each neighbourhood's covariance and its smallest
    eigenvector are one compiled pass (`_pca_normals`, closed-form 3x3 eigen-decomposition:
    2 ms against 26 for numpy's einsum and batched eigh over 14 k points; docs/slam.md)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    k = min(k, len(points))
    if k == 0:
        return np.zeros((0, 3)), np.zeros(0, bool)
    _, idx = tree.query(points, k=k)
    idx = np.ascontiguousarray(np.asarray(idx, dtype=np.int64).reshape(len(points), k))
    return _pca_normals(points, idx)


class LazyNormals:
    """The normals and planarity flags of a target cloud (as estimate_normals gives them, bit for
    bit), each computed the first time a correspondence asks for it. An ICP's source pairs with a
    few thousand of a LIDAR submap's 25-50 k target points: computing all of them was 60-130 ms
    of a closure's first step; the points a registration never reaches are never computed."""

    def __init__(self, points: np.ndarray, tree: cKDTree, k: int = 10):
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.tree = tree
        self.k = min(int(k), len(self.points))
        n = len(self.points)
        self.normals = np.zeros((n, 3))
        self.planar = np.zeros(n, bool)
        self.known = np.zeros(n, bool)

    def take(self, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(normals (M, 3), planar (M,)) of the target points j (M,) of indices."""
        j = np.asarray(j, dtype=np.int64)
        new = np.unique(j[~self.known[j]])
        if len(new) and self.k:
            _, idx = self.tree.query(self.points[new], k=self.k)
            idx = np.ascontiguousarray(np.asarray(idx, dtype=np.int64).reshape(len(new), self.k))
            nrm, pl = _pca_normals(self.points, idx)
            self.normals[new], self.planar[new] = nrm, pl
        self.known[new] = True
        return self.normals[j], self.planar[j]

    @property
    def computed(self) -> int:
        """How many target points have had their normal computed."""
        return int(self.known.sum())


@numba.njit(cache=True, nogil=True)
def _pca_normals(points, idx):  # pragma: no cover - compiled
    n, k = idx.shape
    normals = np.zeros((n, 3))
    planar = np.zeros(n, np.bool_)
    for i in range(n):
        m0 = m1 = m2 = 0.0
        for j in range(k):
            q = idx[i, j]
            m0 += points[q, 0]
            m1 += points[q, 1]
            m2 += points[q, 2]
        m0 /= k
        m1 /= k
        m2 /= k
        a00 = a01 = a02 = a11 = a12 = a22 = 0.0
        for j in range(k):
            q = idx[i, j]
            d0 = points[q, 0] - m0
            d1 = points[q, 1] - m1
            d2 = points[q, 2] - m2
            a00 += d0 * d0
            a01 += d0 * d1
            a02 += d0 * d2
            a11 += d1 * d1
            a12 += d1 * d2
            a22 += d2 * d2
        a00 /= k
        a01 /= k
        a02 /= k
        a11 /= k
        a12 /= k
        a22 /= k
        # eigenvalues of a symmetric 3x3 in closed form (Smith 1961): l1 >= l2 >= l3
        off = a01 * a01 + a02 * a02 + a12 * a12
        q3 = (a00 + a11 + a22) / 3.0
        b00 = a00 - q3
        b11 = a11 - q3
        b22 = a22 - q3
        p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * off
        if p2 <= 1e-300:  # isotropic (or one point): no plane
            normals[i, 2] = 1.0
            continue
        p = np.sqrt(p2 / 6.0)
        det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02)
               + a02 * (a01 * a12 - b11 * a02))  # fmt: skip
        r = det / (2.0 * p * p * p)
        r = min(1.0, max(-1.0, r))
        phi = np.arccos(r) / 3.0
        l1 = q3 + 2.0 * p * np.cos(phi)
        l3 = q3 + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
        l2 = 3.0 * q3 - l1 - l3
        planar[i] = l3 < 0.1 * max(l2, 1e-12)
        # the eigenvector of l3: the largest cross product of two rows of A - l3 I
        r00 = a00 - l3
        r11 = a11 - l3
        r22 = a22 - l3
        c0x = a01 * a12 - a02 * r11
        c0y = a02 * a01 - r00 * a12
        c0z = r00 * r11 - a01 * a01
        c1x = a01 * r22 - a02 * a12
        c1y = a02 * a02 - r00 * r22
        c1z = r00 * a12 - a01 * a02
        c2x = r11 * r22 - a12 * a12
        c2y = a12 * a02 - a01 * r22
        c2z = a01 * a12 - r11 * a02
        n0 = c0x * c0x + c0y * c0y + c0z * c0z
        n1 = c1x * c1x + c1y * c1y + c1z * c1z
        n2 = c2x * c2x + c2y * c2y + c2z * c2z
        if n0 >= n1 and n0 >= n2:
            vx, vy, vz, nn = c0x, c0y, c0z, n0
        elif n1 >= n2:
            vx, vy, vz, nn = c1x, c1y, c1z, n1
        else:
            vx, vy, vz, nn = c2x, c2y, c2z, n2
        if nn <= 0.0:  # two equal smallest eigenvalues: a line, no normal
            planar[i] = False
            normals[i, 2] = 1.0
            continue
        s = 1.0 / np.sqrt(nn)
        normals[i, 0] = vx * s
        normals[i, 1] = vy * s
        normals[i, 2] = vz * s
    return normals, planar


@dataclass
class IcpResult:
    ok: bool
    delta: np.ndarray  # (4,) yaw about the pivot [rad], x, y, z [m]: apply to the source
    covariance: np.ndarray  # (4, 4)
    rms: float  # m, point-to-plane residual of the inliers at the end
    inlier_fraction: float
    pairs: int
    reason: str = ""
    support: np.ndarray | None = None  # (4,) share of pairs informing each column of `axes`
    axes: np.ndarray | None = None  # (4, 4) yaw, horizontal principal directions, z
    basin: np.ndarray | None = None  # (3,) yaw and the two horizontal axes: the fit came back


def apply_delta(points: np.ndarray, delta, pivot) -> np.ndarray:
    """Points moved by delta = (yaw about the pivot's vertical axis, x, y, z)."""
    c = np.r_[np.asarray(pivot, dtype=float)[:2], 0.0]
    return (points - c) @ _rz(delta[0]).T + c + np.asarray(delta[1:4], dtype=float)


def _pairs(s, target: LazyNormals, dmax: float):
    """The point-plane pairs of the moved source s: (indices into s, target points, their
    normals), nearest neighbours within dmax whose target point is planar."""
    dist, j = target.tree.query(s, distance_upper_bound=dmax)
    i = np.flatnonzero(np.isfinite(dist))
    n, planar = target.take(j[i])
    return i[planar], target.points[j[i[planar]]], n[planar]


def _icp_core(src, target: LazyNormals, c, delta, distances, p: LoopClosureParams):
    """Gauss-Newton point-to-plane iterations from `delta` over the correspondence distances.
    Returns (delta, H, r, w, n, A) of the last iteration, or None if too few pairs."""
    delta = np.array(delta, dtype=float)
    out = None
    for dmax in distances:
        for _ in range(p.icp_iterations):
            s = apply_delta(src, delta, c)
            i, q, n = _pairs(s, target, dmax)
            if len(i) < p.min_pairs:
                return None
            s = s[i]
            r = np.einsum("ij,ij->i", n, s - q)
            A = np.empty((len(r), 4))
            A[:, 0] = np.einsum("ij,ij->i", n[:, :2], (s[:, :2] - c) @ _J.T)
            A[:, 1:] = n
            a = np.abs(r)
            w = np.where(a <= p.huber, 1.0, p.huber / np.maximum(a, 1e-12))
            H = (A * w[:, None]).T @ A
            g = (A * w[:, None]).T @ r
            step = -np.linalg.solve(H + np.eye(4) * 1e-9 * np.trace(H), g)
            # compose: R(dyaw) about c after the current delta
            delta[1:3] = _rz(step[0])[:2, :2] @ delta[1:3] + step[1:3]
            delta[0] += step[0]
            delta[3] += step[3]
            out = (delta.copy(), H, r, w, n, A)
            if np.abs(step[0]) < 1e-5 and np.linalg.norm(step[1:]) < 1e-4:
                break
    return out


def icp_yaw_xyz(
    source: np.ndarray,
    target: np.ndarray,
    pivot,
    params: LoopClosureParams,
) -> IcpResult:
    """Point-to-plane ICP of source on target (both (N, 3) world points) over yaw about `pivot`
    (2,) and a translation. Returns the correction that lays the source onto the target, with
    the directions it really determines (`support`, `axes`; see LoopClosureParams.min_support
    and the basin check)."""
    p = params
    none = IcpResult(False, np.zeros(4), np.eye(4) * 1e6, np.nan, 0.0, 0)
    src = np.asarray(source, dtype=np.float64)
    tgt = np.asarray(target, dtype=np.float64)
    if len(src) < p.min_pairs or len(tgt) < p.min_pairs:
        none.reason = f"too few points ({len(src)} source, {len(tgt)} target)"
        return none
    target = LazyNormals(tgt, cKDTree(tgt), p.normal_neighbours)
    c = np.asarray(pivot, dtype=float)[:2]
    fit = _icp_core(src, target, c, np.zeros(4), p.icp_distances, p)
    if fit is None:
        none.reason = f"fewer than {p.min_pairs} point-plane pairs"
        return none
    res = _result(src, fit, p)
    if not res.ok:
        return res
    if p.basin_check:
        res.basin = _basin(src, target, c, res, p)
    return res


def _basin(src, target: LazyNormals, c, res: IcpResult, p: LoopClosureParams):
    """(3,) True where the fit comes back to its answer when started basin_step off along yaw
    and the two horizontal axes (fine stages only): a flat or many-valleyed cost does not."""
    sub = src[:: max(1, len(src) // p.basin_points)]
    fine = p.icp_distances[-2:]
    ok = np.ones(3, bool)
    for col, (step, tol) in enumerate(
        (
            (p.basin_step_yaw, p.basin_tol_yaw),
            (p.basin_step_xy, p.basin_tol_xy),
            (p.basin_step_xy, p.basin_tol_xy),
        )  # fmt: skip
    ):
        e = res.axes[:, col]
        for sign in (1.0, -1.0):
            fit = _icp_core(sub, target, c, res.delta + sign * step * e, fine, p)
            if fit is None or abs(float(e @ (fit[0] - res.delta))) > tol:
                ok[col] = False
                break
    return ok


def icp_small_gicp(
    source: np.ndarray,
    target: np.ndarray,
    pivot,
    params: LoopClosureParams,
    *,
    registration_type: str = "PLANE_ICP",
    num_threads: int = 1,
) -> IcpResult:
    """The same registration as icp_yaw_xyz through small_gicp (6-DoF point-to-plane ICP or
    GICP over the same correspondence-distance stages), reduced to (yaw about `pivot`, x, y, z):
    roll and pitch of its answer are dropped. Its Hessian gives the covariance; `support`
    and `axes` are computed from the final pairs as icp_yaw_xyz does (no basin restarts)."""
    import small_gicp

    p = params
    none = IcpResult(False, np.zeros(4), np.eye(4) * 1e6, np.nan, 0.0, 0)
    src = np.asarray(source, dtype=np.float64)
    tgt = np.asarray(target, dtype=np.float64)
    if len(src) < p.min_pairs or len(tgt) < p.min_pairs:
        none.reason = f"too few points ({len(src)} source, {len(tgt)} target)"
        return none
    c = np.r_[np.asarray(pivot, dtype=float)[:2], 0.0]
    # registered about the pivot, so the rotation is the yaw of icp_yaw_xyz
    t_cloud = small_gicp.PointCloud(tgt - c)
    s_cloud = small_gicp.PointCloud(src - c)
    t_tree = small_gicp.KdTree(t_cloud, num_threads=num_threads)
    small_gicp.estimate_normals_covariances(t_cloud, t_tree, p.normal_neighbours, num_threads)
    s_tree = small_gicp.KdTree(s_cloud, num_threads=num_threads)
    small_gicp.estimate_normals_covariances(s_cloud, s_tree, p.normal_neighbours, num_threads)
    T = np.eye(4)
    result = None
    for dmax in p.icp_distances:
        result = small_gicp.align(
            t_cloud,
            s_cloud,
            t_tree,
            T,
            registration_type=registration_type,
            max_correspondence_distance=float(dmax),
            num_threads=num_threads,
            max_iterations=p.icp_iterations * 2,
        )
        T = np.asarray(result.T_target_source)
    yaw = float(np.arctan2(T[1, 0], T[0, 0]))
    delta = np.r_[yaw, T[:3, 3]]
    # the pairs of the answer, reduced to yaw/x/y/z, for the residual, covariance and support
    target = LazyNormals(tgt, cKDTree(tgt), p.normal_neighbours)
    s = apply_delta(src, delta, c[:2])
    i, q, n = _pairs(s, target, p.icp_distances[-1])
    if len(i) < p.min_pairs:
        none.reason = f"fewer than {p.min_pairs} point-plane pairs"
        return none
    s = s[i]
    r = np.einsum("ij,ij->i", n, s - q)
    A = np.empty((len(r), 4))
    A[:, 0] = np.einsum("ij,ij->i", n[:, :2], (s[:, :2] - c[:2]) @ _J.T)
    A[:, 1:] = n
    w = np.where(np.abs(r) <= p.huber, 1.0, p.huber / np.maximum(np.abs(r), 1e-12))
    H = (A * w[:, None]).T @ A
    rms = float(np.sqrt(np.sum(w * r * r) / max(np.sum(w), 1e-12)))
    frac = len(r) / len(src)
    sigma2 = max(rms, p.noise_floor) ** 2 * p.point_correlation
    res = IcpResult(True, delta, sigma2 * np.linalg.inv(H + np.eye(4) * 1e-12), rms, frac, len(r))
    _support(res, A, n, w, p)
    if frac < p.min_inlier_fraction:
        res.ok, res.reason = False, f"inlier fraction {frac:.2f} < {p.min_inlier_fraction}"
    elif rms > p.max_rms:
        res.ok, res.reason = False, f"residual {rms * 100:.1f} cm > {p.max_rms * 100:.1f} cm"
    return res


def register(source, target, pivot, params: LoopClosureParams) -> IcpResult:
    """The registration `params.registration` names: "ours" (icp_yaw_xyz, with the basin check)
    or "small_gicp" (icp_small_gicp)."""
    if params.registration == "small_gicp":
        return icp_small_gicp(source, target, pivot, params)
    if params.registration != "ours":
        raise ValueError(
            f"localization.loop_closure.registration must be ours or small_gicp, got "
            f"{params.registration!r}"
        )
    return icp_yaw_xyz(source, target, pivot, params)


def _support(res: IcpResult, A, n, w, p: LoopClosureParams) -> None:
    """Which directions the fit really pins down: the share of pairs whose normal faces each
    principal horizontal direction (the Hessian alone trusts a few oblique faces too much: along
    a corridor a handful of them lock onto the wrong box), turns (a lever arm) and z."""
    Hxy = (n[:, :2] * w[:, None]).T @ n[:, :2]
    _, Vxy = np.linalg.eigh(Hxy)
    res.support = np.r_[
        np.mean(np.abs(A[:, 0]) > p.min_lever),  # a face turned by a yaw: normal x lever arm
        np.mean(np.abs(n[:, :2] @ Vxy) > 0.5, axis=0),
        np.mean(np.abs(n[:, 2]) > 0.7),
    ]
    res.axes = np.zeros((4, 4))  # columns: yaw, the two horizontal principal directions, z
    res.axes[0, 0] = 1.0
    res.axes[1:3, 1:3] = Vxy
    res.axes[3, 3] = 1.0


class RegistrationJob:
    """icp_yaw_xyz spread over several calls of `step()`, each a bounded piece of work (the
    k-d tree; one correspondence-distance stage, with the normals of the target points its pairs
    reach; one basin direction), so a map update that starts a registration never stalls
    (docs/slam.md). Its state (the clouds, the current delta, the last fit) is plain data and
    deep-copies; the k-d tree and normals (`_tree()`: a LazyNormals) are a cache of the
    read-only target, shared by the copies made after it was built (a copy made before builds
    its own; what it fills in is a function of the target alone). `result` is set when done."""

    def __init__(self, source, target, pivot, params: LoopClosureParams):
        self.src = np.ascontiguousarray(source, dtype=np.float64)
        self.tgt = np.ascontiguousarray(target, dtype=np.float64)
        self.src.flags.writeable = False
        self.tgt.flags.writeable = False
        self.c = np.asarray(pivot, dtype=float)[:2].copy()
        self.p = params
        self.stage = 0  # 0: tree; 1..len(distances): ICP stages; then basin columns 0-2
        self.delta = np.zeros(4)
        self.fit = None
        self.result: IcpResult | None = None
        # the k-d tree of tgt and its normals (LazyNormals: computed as pairs ask): a cache of
        # the read-only target, shared by copies (what it fills in is a function of tgt alone)
        self._cache = None

    def __deepcopy__(self, memo):
        new = RegistrationJob.__new__(RegistrationJob)
        new.__dict__.update(self.__dict__)  # the clouds are read-only: shared
        new.delta = self.delta.copy()
        new.result = copy.copy(self.result)
        if self.result is not None and self.result.basin is not None:
            new.result.basin = self.result.basin.copy()
        return new

    @property
    def done(self) -> bool:
        return self.result is not None and (
            not self.result.ok or not self.p.basin_check or self.stage >= self._last_stage
        )

    @property
    def _last_stage(self) -> int:
        return len(self.p.icp_distances) + 4  # after the third basin direction

    def _tree(self):
        if self._cache is None:
            self._cache = LazyNormals(self.tgt, cKDTree(self.tgt), self.p.normal_neighbours)
        return self._cache

    def step(self) -> bool:
        """Does the next piece of work; True when the result is final."""
        p = self.p
        if self.done:
            return True
        none = IcpResult(False, np.zeros(4), np.eye(4) * 1e6, np.nan, 0.0, 0)
        if self.stage == 0:
            self.stage = 1
            if len(self.src) < p.min_pairs or len(self.tgt) < p.min_pairs:
                none.reason = f"too few points ({len(self.src)} source, {len(self.tgt)} target)"
                self.result = none
                return True
            self._tree()
            return False
        target = self._tree()
        n_stages = len(p.icp_distances)
        if self.stage <= n_stages:
            d = p.icp_distances[self.stage - 1]
            fit = _icp_core(self.src, target, self.c, self.delta, [d], p)
            self.stage += 1
            if fit is None:
                none.reason = f"fewer than {p.min_pairs} point-plane pairs"
                self.result = none
                return True
            self.delta = fit[0]
            if self.stage <= n_stages:
                return False
            self.result = _result(self.src, fit, p)
            if self.result.ok and p.basin_check:
                self.result.basin = np.ones(3, bool)
            return self.done
        col = self.stage - n_stages - 1  # a basin direction
        res = self.result
        self.stage += 1
        step, tol = ((p.basin_step_yaw, p.basin_tol_yaw), (p.basin_step_xy, p.basin_tol_xy),
                     (p.basin_step_xy, p.basin_tol_xy))[col]  # fmt: skip
        sub = self.src[:: max(1, len(self.src) // p.basin_points)]
        e = res.axes[:, col]
        for sign in (1.0, -1.0):
            fit = _icp_core(sub, target, self.c,
                            res.delta + sign * step * e, p.icp_distances[-2:], p)  # fmt: skip
            if fit is None or abs(float(e @ (fit[0] - res.delta))) > tol:
                res.basin[col] = False
                break
        return self.done


def _result(src, fit, p: LoopClosureParams) -> IcpResult:
    """The IcpResult of a finished fit (delta, H, r, w, n, A), with support and checks."""
    delta, H, r, w, n, A = fit
    rms = float(np.sqrt(np.sum(w * r * r) / max(np.sum(w), 1e-12)))
    frac = len(r) / len(src)
    sigma2 = max(rms, p.noise_floor) ** 2 * p.point_correlation
    res = IcpResult(True, delta, sigma2 * np.linalg.inv(H + np.eye(4) * 1e-12), rms, frac, len(r))
    _support(res, A, n, w, p)
    if frac < p.min_inlier_fraction:
        res.ok, res.reason = False, f"inlier fraction {frac:.2f} < {p.min_inlier_fraction}"
    elif rms > p.max_rms:
        res.ok, res.reason = False, f"residual {rms * 100:.1f} cm > {p.max_rms * 100:.1f} cm"
    return res
