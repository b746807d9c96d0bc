"""Loop closure for a drifting odometry: depth-cloud ICP against places seen long ago, a pose
graph over the travelled path, and the corrected pose of every stored scan (so the map can be
rebuilt). Not in the thesis, which maps with the raw T265 pose; `localization.loop_closure`.

Why: the T265-like odometry drifts about 1 % of the distance (docs/localization.md). A wall first
seen 10 m into a run lands 10 cm off, two map cells, and a ground cell beside it takes the wall's
height. No mapping rule can tell that from a real wall; only a better pose can. When the robot
comes back to a place it mapped earlier (exploration does, to reach the next frontier), the new
depth cloud registered on the old ones measures the drift accumulated since; the pose graph
spreads that over the path in between, and the map is rebuilt with the corrected poses, so even
the wall seen before the revisit moves back.

Method (numpy/scipy, vectorised; about 30-60 ms per attempt on one core):
1. Every scan is kept as a voxel-downsampled cloud in the camera frame with its odometry pose and
   the node of the path it belongs to (one node per `node_spacing` metres travelled).
2. Every `attempt_period_s`, the current cloud is registered on the clouds of one earlier visit
   (scans more than `min_age` metres of path ago whose camera stood within `search_radius` and
   looked the same way): point-to-plane ICP over (yaw about the robot, x, y, z) with Huber weights
   and a shrinking correspondence distance. Roll and pitch are not estimated (the tracking camera
   holds them with its IMU). Its covariance comes from the Gauss-Newton information, so a
   corridor's axis or flat ground stay unconstrained rather than made up.
3. The pose graph (small-angle, linear; one rigid world-frame correction per node) has smoothness
   terms between consecutive nodes with the odometry's drift per metre, the start node anchored,
   and each closure as a measured difference between the correction of the current node and of
   the old one. It is solved by sparse least squares after each accepted closure; a closure that
   the drift cannot explain (chi-square gate) or a poor fit is rejected.
"""

from dataclasses import dataclass

import numba
import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve
from scipy.spatial import cKDTree
from scipy.stats import chi2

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
    eigenvalue well below the middle one): points on edges and clutter get no normal."""
    k = min(k, len(points))
    _, idx = tree.query(points, k=k)
    nb = points[idx]  # (N, k, 3)
    d = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", d, d) / k
    w, v = np.linalg.eigh(cov)
    normals = v[:, :, 0]
    planar = w[:, 0] < 0.1 * np.maximum(w[:, 1], 1e-12)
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


def _icp_core(src, tgt, tree, normals, planar, c, delta, distances, p: LoopClosureParams):
    """Gauss-Newton point-to-plane iterations from `delta` over the correspondence distances.
    Returns (delta, H, r, w, n, A) of the last iteration, or None if too few pairs."""
    delta = np.array(delta, dtype=float)
    out = None
    for dmax in distances:
        for _ in range(p.icp_iterations):
            s = apply_delta(src, delta, c)
            dist, j = tree.query(s, distance_upper_bound=dmax)
            ok = np.isfinite(dist)
            ok[ok] &= planar[j[ok]]
            if ok.sum() < p.min_pairs:
                return None
            s, q, n = s[ok], tgt[j[ok]], normals[j[ok]]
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
    tree = cKDTree(tgt)
    normals, planar = estimate_normals(tgt, tree, p.normal_neighbours)
    c = np.asarray(pivot, dtype=float)[:2]
    fit = _icp_core(src, tgt, tree, normals, planar, c, np.zeros(4), p.icp_distances, p)
    if fit is None:
        none.reason = f"fewer than {p.min_pairs} point-plane pairs"
        return none
    delta, H, r, w, n, A = fit
    n_pairs = len(r)
    rms = float(np.sqrt(np.sum(w * r * r) / max(np.sum(w), 1e-12)))
    frac = n_pairs / len(src)
    sigma2 = max(rms, p.noise_floor) ** 2 * p.point_correlation
    cov = sigma2 * np.linalg.inv(H + np.eye(4) * 1e-12)
    res = IcpResult(True, delta, cov, rms, frac, n_pairs)
    # Which directions the fit really pins down: the share of pairs whose normal faces each
    # principal horizontal direction (the Hessian alone trusts a few oblique faces too much:
    # along a corridor a handful of them lock onto the wrong box), turns (a lever arm) and z.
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
    if frac < p.min_inlier_fraction:
        res.ok, res.reason = False, f"inlier fraction {frac:.2f} < {p.min_inlier_fraction}"
    elif rms > p.max_rms:
        res.ok, res.reason = False, f"residual {rms * 100:.1f} cm > {p.max_rms * 100:.1f} cm"
    elif p.basin_check:
        res.basin = _basin(src, tgt, tree, normals, planar, c, res, p)
    return res


def _basin(src, tgt, tree, normals, planar, c, res: IcpResult, p: LoopClosureParams):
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
            fit = _icp_core(
                sub, tgt, tree, normals, planar, c, res.delta + sign * step * e, fine, p
            )
            if fit is None or abs(float(e @ (fit[0] - res.delta))) > tol:
                ok[col] = False
                break
    return ok


class PoseGraph:
    """Small-angle pose graph over the path: node i carries a rigid world-frame correction
    C_i = (yaw, tx, ty, tz) about its pivot c_i (the odometry position where it starts):
    p' = Rz(yaw) (p - c_i) + c_i + t. Consecutive nodes differ by the odometry's drift over the
    path between them; closures measure differences between two nodes' corrections."""

    def __init__(self, params: LoopClosureParams):
        self.params = params
        self.s: list[float] = []  # path length at each node, m
        self.pivot: list[np.ndarray] = []  # (2,) odometry xy
        self.C = np.zeros((0, 4))
        self.closures: list[tuple[int, int, np.ndarray, np.ndarray, np.ndarray]] = []

    def __len__(self) -> int:
        return len(self.s)

    def add_node(self, s: float, pivot_xy) -> int:
        """A new node at path length s; it starts with the previous node's correction."""
        piv = np.asarray(pivot_xy, dtype=float)[:2].copy()
        last = self.at(len(self.s) - 1, piv) if self.s else np.zeros(4)
        self.s.append(float(s))
        self.pivot.append(piv)
        self.C = np.vstack([self.C, last])
        return len(self.s) - 1

    def at(self, i: int, pivot_xy) -> np.ndarray:
        """Node i's correction expressed about another pivot (the same rigid motion)."""
        C = self.C[i].copy()
        d = np.asarray(pivot_xy, dtype=float)[:2] - self.pivot[i]
        C[1:3] += _rz(C[0])[:2, :2] @ d - d  # t + (R - I)(q - c), exact
        return C

    def transform(self, i: int) -> np.ndarray:
        """Node i's correction as a 4x4 world-frame rigid transform."""
        C = self.C[i]
        T = np.eye(4)
        T[:3, :3] = _rz(C[0])
        c = np.r_[self.pivot[i], 0.0]
        T[:3, 3] = c + C[1:4] - T[:3, :3] @ c
        return T

    def transforms(self) -> np.ndarray:
        """(n, 4, 4) every node's correction as a world-frame rigid transform."""
        n = len(self.s)
        T = np.tile(np.eye(4), (n, 1, 1))
        if n == 0:
            return T
        c, s = np.cos(self.C[:, 0]), np.sin(self.C[:, 0])
        T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
        piv = np.asarray(self.pivot)
        T[:, 0, 3] = piv[:, 0] + self.C[:, 1] - (c * piv[:, 0] - s * piv[:, 1])
        T[:, 1, 3] = piv[:, 1] + self.C[:, 2] - (s * piv[:, 0] + c * piv[:, 1])
        T[:, 2, 3] = self.C[:, 3]
        return T

    def predicted_sigma(self, a: int, o: int) -> np.ndarray:
        """1-sigma of the odometry's drift between nodes o and a (yaw, x, y, z)."""
        p = self.params
        ds = abs(self.s[a] - self.s[o])
        return np.sqrt(ds) * np.array([p.drift_yaw, p.drift_xy, p.drift_xy, p.drift_z])

    def add_closure(self, a: int, o: int, pivot_xy, measured, covariance) -> None:
        """C_a - C_o (both about pivot_xy) was measured as `measured` (4,) with covariance."""
        self.closures.append((a, o, np.asarray(pivot_xy, float)[:2].copy(),
                              np.asarray(measured, float).copy(),
                              np.asarray(covariance, float).copy()))  # fmt: skip

    def solve(self) -> None:
        """Sparse weighted least squares over every node's correction."""
        n = len(self.s)
        p = self.params
        rows, cols, vals, rhs = [], [], [], []
        k = 0

        def add(coefs, b, sigma):
            nonlocal k
            for col, v in coefs:
                rows.append(k)
                cols.append(col)
                vals.append(v / sigma)
            rhs.append(b / sigma)
            k += 1

        for d in range(4):
            add([(d, 1.0)], 0.0, 1e-6)  # the start is where the odometry starts
        for i in range(n - 1):
            ds = max(self.s[i + 1] - self.s[i], 1e-3)
            Jd = _J @ (self.pivot[i + 1] - self.pivot[i])
            sig = np.sqrt(ds) * np.array([p.drift_yaw, p.drift_xy, p.drift_xy, p.drift_z])
            add([(4 * i + 4, 1.0), (4 * i, -1.0)], 0.0, sig[0])
            for a in range(2):
                add([(4 * i + 5 + a, 1.0), (4 * i + 1 + a, -1.0), (4 * i, -Jd[a])], 0.0, sig[1 + a])
            add([(4 * i + 7, 1.0), (4 * i + 3, -1.0)], 0.0, sig[3])
        for a, o, piv, z, cov in self.closures:
            # whiten with the closure's covariance: L^-1 (M x - z) where cov = L L^T
            da, do = _J @ (piv - self.pivot[a]), _J @ (piv - self.pivot[o])
            M = np.zeros((4, 8))  # over [C_a (4), C_o (4)]
            M[:, :4] = np.eye(4)
            M[:, 4:] = -np.eye(4)
            M[1:3, 0] = da
            M[1:3, 4] = -do
            Linv = np.linalg.inv(np.linalg.cholesky(cov))
            Mw, zw = Linv @ M, Linv @ z
            idx = [4 * a + d for d in range(4)] + [4 * o + d for d in range(4)]
            for r in range(4):
                add([(idx[c], Mw[r, c]) for c in range(8) if Mw[r, c] != 0.0], zw[r], 1.0)
        A = sparse.csr_matrix((vals, (rows, cols)), shape=(k, 4 * n))
        b = np.asarray(rhs)
        x = spsolve((A.T @ A).tocsc(), A.T @ b)
        self.C = np.asarray(x).reshape(n, 4)


@dataclass
class Scan:
    """One stored depth scan: its cloud in the camera frame and the poses it was taken at."""

    t: float  # s, when it was taken
    points_C: np.ndarray  # (N, 3) float16
    X_WB_odom: np.ndarray  # (4, 4), with the LoopClosure's base correction applied
    s: float  # m, odometry path length when taken
    node: int


class LoopClosure:
    """The stored scans, the pose graph, and the closures (see the module docstring)."""

    def __init__(self, params: LoopClosureParams, X_BC: np.ndarray, base: np.ndarray | None = None):
        """`base` (4x4): a correction already applied to every odometry pose (a restart that
        keeps the pose where it was, e.g. after the map was cleared)."""
        self.params = params
        self.X_BC = np.asarray(X_BC, dtype=float)
        self.base = np.eye(4) if base is None else np.asarray(base, dtype=float).copy()
        self.graph = PoseGraph(params)
        self.scans: list[Scan] = []
        self._path: list[float] = []  # path length of each scan
        self._poses, self._poses_key = np.zeros((0, 4, 4)), None  # scan_poses() cache
        self._s = 0.0
        self._last_xy: np.ndarray | None = None
        self._last_attempt_t = -np.inf
        self.attempts = 0
        self.accepted = 0
        self.rejected: dict[str, int] = {}
        self.last_result: IcpResult | None = None
        self.last_visit: list[int] = []  # the earlier visit of the last attempt (scan indices)

    # -- poses --------------------------------------------------------------------------------
    def corrected(self, X_WB_odom: np.ndarray, node: int | None = None) -> np.ndarray:
        """The corrected body pose (4x4) of a kept scan's pose (base applied; the latest node's
        correction by default)."""
        if len(self.graph) == 0:
            return np.asarray(X_WB_odom, dtype=float)
        i = len(self.graph) - 1 if node is None else node
        return self.graph.transform(i) @ X_WB_odom

    def graph_correction(self) -> np.ndarray:
        """The latest node's correction (4x4) of the kept scans' frame (base already applied)."""
        return self.graph.transform(len(self.graph) - 1) if len(self.graph) else np.eye(4)

    def correction(self) -> np.ndarray:
        """The current world-frame correction (4x4) to apply to a raw odometry pose."""
        return self.graph_correction() @ self.base

    def scan_poses(self) -> np.ndarray:
        """(K, 4, 4) corrected body pose of every stored scan (cached until a scan is added or
        the graph is solved again; do not modify)."""
        key = (len(self.scans), len(self.graph.closures))
        if self._poses_key != key:
            if not self.scans:
                self._poses = np.zeros((0, 4, 4))
            else:
                nodes = np.array([sc.node for sc in self.scans])
                odom = np.array([sc.X_WB_odom for sc in self.scans])
                self._poses = np.einsum("kij,kjl->kil", self.graph.transforms()[nodes], odom)
            self._poses_key = key
        return self._poses

    def memory_bytes(self) -> int:
        """Bytes held by the kept clouds and poses."""
        return sum(sc.points_C.nbytes + sc.X_WB_odom.nbytes for sc in self.scans)

    # -- scans --------------------------------------------------------------------------------
    def add_scan(self, t: float, X_WB_odom: np.ndarray, points_C: np.ndarray) -> np.ndarray:
        """Stores a scan (points in the camera frame) taken at odometry pose X_WB_odom; returns
        the corrected body pose to map it with."""
        X = np.asarray(X_WB_odom, dtype=float)
        if X.shape != (4, 4) or not np.all(np.isfinite(X)):
            raise ValueError("X_WB_odom must be a finite 4x4 pose")
        X = self.base @ X
        xy = X[:2, 3]
        if self._last_xy is not None:
            self._s += float(np.linalg.norm(xy - self._last_xy))
        self._last_xy = xy.copy()
        g = self.graph
        if len(g) == 0 or self._s - g.s[-1] >= self.params.node_spacing:
            g.add_node(self._s, xy)
        pts = np.zeros((0, 3))
        if len(points_C):
            # the highest point of each voxel of the world-aligned cloud (the map's rule), kept
            # in the camera frame
            p_C = np.asarray(points_C, dtype=np.float64)
            R_WC = (X @ self.X_BC)[:3, :3]
            pts = p_C[voxel_downsample(p_C @ R_WC.T, self.params.voxel, return_index=True)]
        self.scans.append(Scan(float(t), pts.astype(np.float16), X.copy(), self._s, len(g) - 1))
        self._path.append(self._s)
        return self.corrected(X)

    def _world(self, k: int, X_WB: np.ndarray | None = None) -> np.ndarray:
        sc = self.scans[k]
        X_WC = (self.corrected(sc.X_WB_odom, sc.node) if X_WB is None else X_WB) @ self.X_BC
        return sc.points_C.astype(np.float64) @ X_WC[:3, :3].T + X_WC[:3, 3]

    def _old_visit(self, k: int) -> list[int]:
        """Scans of one earlier visit that saw what scan k sees (nearest first), or []."""
        p = self.params
        sc = self.scans[k]
        n_old = int(np.searchsorted(self._path[:k], sc.s - p.min_age))
        if n_old == 0:
            return []
        poses = self.scan_poses()
        cam = np.einsum("kij,jl->kil", poses[:n_old], self.X_BC)
        here = poses[k] @ self.X_BC
        old = np.arange(n_old)
        # the same place seen the same way: view centres (view_distance ahead of the camera)
        # close together and optical axes within max_view_angle
        axis = cam[:, :2, 2] / np.maximum(np.linalg.norm(cam[:, :2, 2], axis=1)[:, None], 1e-9)
        ax = here[:2, 2] / max(float(np.linalg.norm(here[:2, 2])), 1e-9)
        centre = cam[:, :2, 3] + p.view_distance * axis
        d = np.linalg.norm(centre - (here[:2, 3] + p.view_distance * ax), axis=1)
        look = axis @ ax
        good = (d < p.search_radius) & (look > np.cos(p.max_view_angle))
        if not good.any():
            return []
        best = int(np.argmin(np.where(good, d, np.inf)))
        # its neighbours in time that also qualify: one visit, one correction
        near = good & (np.abs(old - best) <= p.visit_scans)
        return [best] + [int(j) for j in old[near] if j != best]

    def try_close(self, t: float) -> bool:
        """At most every attempt_period_s: registers the newest scan on an earlier visit and, if
        accepted, re-solves the graph. True when some stored scan's pose moved by more than
        rebuild_tolerance (the map should be rebuilt)."""
        p = self.params
        if not self.scans or t - self._last_attempt_t < p.attempt_period_s:
            return False
        k = len(self.scans) - 1
        sc = self.scans[k]
        if len(sc.points_C) < p.min_pairs:
            return False
        self._last_attempt_t = t
        visit = self._old_visit(k)
        if not visit:
            return False
        self.attempts += 1
        self.last_visit = visit
        target = voxel_downsample(np.vstack([self._world(j) for j in visit]), p.icp_voxel)
        X = self.corrected(sc.X_WB_odom, sc.node)
        src = voxel_downsample(self._world(k, X), p.icp_voxel)
        if len(src) > p.max_source_points:
            src = src[np.random.default_rng(k).choice(len(src), p.max_source_points, False)]
        res = icp_yaw_xyz(src, target, X[:2, 3], p)
        self.last_result = res
        if not res.ok:
            kinds = {"inlier": "overlap", "residual": "residual"}
            self._reject(kinds.get(res.reason.split(" ")[0], "too_few_points"))
            return False
        a, o = sc.node, self.scans[visit[0]].node
        g = self.graph
        # The ICP turned about the corrected robot position; about the kept-frame position the
        # same motion composes exactly with the node's correction (yaw adds, t adds).
        pivot = sc.X_WB_odom[:2, 3]
        # only the directions the fit pins down count (support), each at least min_sigma
        informed = res.support >= p.min_support
        if res.basin is not None:
            informed[:3] &= res.basin
        if not informed.any():
            self._reject("unconstrained")
            return False
        B = res.axes
        floor = np.array([p.min_sigma_yaw, p.min_sigma_xy, p.min_sigma_xy, p.min_sigma_z])
        cov_b = B.T @ res.covariance @ B + np.diag(floor**2)
        Bi = B[:, informed]
        z = Bi.T @ res.delta
        S = cov_b[np.ix_(informed, informed)] + Bi.T @ np.diag(g.predicted_sigma(a, o) ** 2) @ Bi
        if float(z @ np.linalg.solve(S, z)) > chi2.ppf(p.gate_probability, int(informed.sum())):
            self._reject("gate")
            return False
        cov_b[~informed, :] = 0.0
        cov_b[:, ~informed] = 0.0
        cov_b[~informed, ~informed] = 1e6
        cov = B @ cov_b @ B.T
        d = Bi @ z
        before = self.scan_poses()
        measured = g.at(a, pivot) - g.at(o, pivot) + d
        g.add_closure(a, o, pivot, measured, cov)
        g.solve()
        self.accepted += 1
        after = self.scan_poses()
        # a scan moved: its origin, or a point at the sensor's range by its turn
        shift = np.linalg.norm(after[:, :3, 3] - before[:, :3, 3], axis=1)
        turn = np.linalg.norm(after[:, :3, :3] - before[:, :3, :3], axis=(1, 2)) / np.sqrt(2)
        return bool(np.max(shift + turn * p.rebuild_lever) > p.rebuild_tolerance)

    def _reject(self, why: str) -> None:
        self.rejected[why] = self.rejected.get(why, 0) + 1
