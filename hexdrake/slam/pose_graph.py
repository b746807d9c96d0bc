"""Pose graphs over the travelled path for loop closure (not in the thesis): one node per
`node_spacing` metres of new ground, odometry edges whose noise is the drift per sqrt(metre),
and closures that measure how the current node should move relative to an earlier one.

Each node has a parent (the node the robot was on when it was added: the previous one, or an
earlier visit's node the back end reused on a revisit, the reduced pose graph of Johannsson et
al. 2013), and its odometry edge joins it to that parent over `ds` metres of path. A revisited
place then adds no nodes, so the graph grows with the area covered, not with the time.

Two solvers with one interface, measured side by side by `hexdrake bench slam`:
- `GtsamPoseGraph` (default): GTSAM's Pose3 graph (BetweenFactorPose3 odometry edges, Huber-
  robust closures) solved incrementally by iSAM2. The factors and values live in the graph as
  plain arrays (the Drake Context's state, deep-copyable); the ISAM2 object is a cache rebuilt
  from them when the state it was built for is not the state being solved.
- `PoseGraph` ("ours"): a small-angle linear model (one rigid world-frame correction per node)
  solved by scipy.sparse least squares.

Both give each node's world-frame correction C_i (4x4): the node's corrected pose is C_i X_odom.
"""

import math

import gtsam
import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve

from hexdrake.localization.params import LoopClosureParams
from hexdrake.slam.registration import _J, _rz


class PoseGraph:
    """Small-angle pose graph over the path: node i carries a rigid world-frame correction
    C_i = (yaw, tx, ty, tz) about its pivot c_i (the odometry position where it starts):
    p' = Rz(yaw) (p - c_i) + c_i + t. Consecutive nodes differ by the odometry's drift over the
    path between them; closures measure differences between two nodes' corrections."""

    def __init__(self, params: LoopClosureParams):
        self.params = params
        self.s: list[float] = []  # path length at each node, m
        self.parent: list[int] = []  # the node each one's odometry edge starts from (-1: none)
        self.ds: list[float] = []  # m of path along that edge
        self.pivot: list[np.ndarray] = []  # (2,) odometry xy
        self.C = np.zeros((0, 4))
        self.closures: list[tuple[int, int, np.ndarray, np.ndarray, np.ndarray]] = []

    def __len__(self) -> int:
        return len(self.s)

    def memory_bytes(self) -> int:
        return int(self.C.nbytes + 48 * len(self.s) + 200 * len(self.closures))

    def add_node(self, s: float, X_WB_odom, parent: int | None = None,
                 ds: float | None = None) -> int:  # fmt: skip
        """A new node at path length s and odometry pose X_WB_odom (4x4; a (2,) or (3,) position
        also works: this model uses only its xy, the node's pivot), joined to `parent` (default
        the previous node) by `ds` metres of path (default the path lengths' difference); it
        starts with its parent's correction. The odometry pose is the one whose error the parent's
        correction takes out (the back end re-expresses it when it moves onto a reused node)."""
        piv = _position(X_WB_odom)[:2].copy()
        parent, ds = _edge(self.s, parent, s, ds)
        self.s.append(float(s))
        self.parent.append(parent)
        self.ds.append(ds)
        self.C = np.vstack([self.C, self.at(parent, piv) if parent >= 0 else np.zeros(4)])
        self.pivot.append(piv)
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

    def positions_xy(self) -> np.ndarray:
        """(n, 2) every node's corrected position (its pivot moved by its correction)."""
        if not self.s:
            return np.zeros((0, 2))
        return np.asarray(self.pivot) + self.C[:, 1:3]

    def predicted_sigma(self, a: int, o: int) -> np.ndarray:
        """1-sigma of the odometry's drift between nodes o and a (yaw, x, y, z), over the path
        between them along the odometry edges (tree_path)."""
        p = self.params
        ds = tree_path(self.parent, self.ds, a, o)
        return np.sqrt(ds) * np.array([p.drift_yaw, p.drift_xy, p.drift_xy, p.drift_z])

    def add_closure(self, a: int, o: int, X_WB_odom, delta, covariance) -> None:
        """A registration found that the scan taken at odometry pose X_WB_odom (4x4) on node a
        should move by `delta` = (yaw about its corrected position, x, y, z) relative to node o's
        frame, with `covariance` (4x4) over delta."""
        pivot = _position(X_WB_odom)[:2]
        measured = self.at(a, pivot) - self.at(o, pivot) + np.asarray(delta, dtype=float)
        self.add_difference(a, o, pivot, measured, covariance)

    def add_difference(self, a: int, o: int, pivot_xy, measured, covariance) -> None:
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
        for j in range(1, n):
            i = self.parent[j]  # the edge i -> j: C_j = C_i about j's pivot, within the drift
            ds = max(self.ds[j], 1e-3)
            Jd = _J @ (self.pivot[j] - self.pivot[i])
            sig = np.sqrt(ds) * np.array([p.drift_yaw, p.drift_xy, p.drift_xy, p.drift_z])
            add([(4 * j, 1.0), (4 * i, -1.0)], 0.0, sig[0])
            for a in range(2):
                add([(4 * j + 1 + a, 1.0), (4 * i + 1 + a, -1.0), (4 * i, -Jd[a])], 0.0, sig[1 + a])
            add([(4 * j + 3, 1.0), (4 * i + 3, -1.0)], 0.0, sig[3])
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


def tree_path(parent: list, ds: list, a: int, o: int) -> float:
    """Metres of path between nodes a and o along the odometry edges (up from each to their
    nearest common ancestor): on a revisit whose nodes were reused this is the path since the
    visit was last registered, not the path length since o (which grows with every lap)."""
    up = {}
    d, i = 0.0, int(a)
    while i >= 0:
        up[i] = d
        d += ds[i]
        i = parent[i]
    d, i = 0.0, int(o)
    while i not in up:
        d += ds[i]
        i = parent[i]
    return float(up[i] + d)


def _edge(s: list, parent, s_new: float, ds) -> tuple[int, float]:
    """The (parent, ds) of a new node's odometry edge, with their defaults checked."""
    n = len(s)
    parent = n - 1 if parent is None else int(parent)
    if not (-1 <= parent < n) or (n and parent < 0):
        raise ValueError(f"a new node's parent must be one of the {n} nodes, got {parent}")
    if ds is None:
        ds = float(s_new) - s[parent] if parent >= 0 else 0.0
    ds = float(ds)
    if not (math.isfinite(ds) and ds >= 0.0):
        raise ValueError(f"a node's odometry edge needs a path length >= 0 m, got {ds}")
    return parent, ds


def _position(X) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    return X[:3, 3] if X.shape == (4, 4) else np.r_[X.reshape(-1)[:3], np.zeros(3)][:3]


def correction_about(C: np.ndarray, pivot_xy) -> np.ndarray:
    """(yaw, tx, ty, tz) of a world-frame correction C (4x4) about a pivot:
    p' = Rz(yaw) (p - c) + c + t (roll and pitch of C dropped)."""
    c = np.r_[np.asarray(pivot_xy, dtype=float)[:2], 0.0]
    yaw = float(np.arctan2(C[1, 0], C[0, 0]))
    t = C[:3, :3] @ c + C[:3, 3] - c
    return np.r_[yaw, t]


def delta_transform(delta, pivot_xy) -> np.ndarray:
    """The world-frame rigid motion (4x4) of delta = (yaw about pivot, x, y, z)."""
    c = np.r_[np.asarray(pivot_xy, dtype=float)[:2], 0.0]
    D = np.eye(4)
    D[:3, :3] = _rz(float(delta[0]))
    D[:3, 3] = c - D[:3, :3] @ c + np.asarray(delta[1:4], dtype=float)
    return D


class GtsamPoseGraph:
    """The pose graph through GTSAM (module docstring): node i's variable is its corrected pose
    X_i (Pose3); edges are the odometry's relative motion, closures relative poses with the
    registration's covariance mapped to the tangent space and a Huber kernel."""

    def __init__(self, params: LoopClosureParams):
        self.params = params
        self.s: list[float] = []
        self.parent: list[int] = []  # the node each one's odometry edge starts from (-1: none)
        self.ds: list[float] = []  # m of path along that edge
        self.odom: list[np.ndarray] = []  # (4, 4) odometry pose of each node
        self.X = np.zeros((0, 4, 4))  # current estimate of each node's corrected pose
        self.closures: list[tuple[int, int, np.ndarray, np.ndarray]] = []  # a, o, Z_oa, cov6
        self._chain: list[int] = []  # a hash of the factors up to each one (cache validity)
        self._cache = {"key": None, "isam": None, "n": 0}  # shared by copies, see solve()

    def __len__(self) -> int:
        return len(self.s)

    def __deepcopy__(self, memo):
        g = GtsamPoseGraph.__new__(GtsamPoseGraph)
        g.params = self.params
        g.s = list(self.s)
        g.parent = list(self.parent)
        g.ds = list(self.ds)
        g.odom = list(self.odom)  # the arrays are never written after they are added
        g.X = self.X.copy()
        g.closures = list(self.closures)
        g._chain = list(self._chain)
        g._cache = self._cache  # the solver is a cache keyed by the factors it holds
        return g

    def memory_bytes(self) -> int:
        return int(self.X.nbytes + 152 * len(self.odom) + 420 * len(self.closures))

    def _factor(self, key) -> None:
        prev = self._chain[-1] if self._chain else 0
        self._chain.append(hash((prev, key)))

    def add_node(self, s: float, X_WB_odom, parent: int | None = None,
                 ds: float | None = None) -> int:  # fmt: skip
        """As PoseGraph.add_node; the odometry pose must be 4x4."""
        X = np.asarray(X_WB_odom, dtype=float)
        if X.shape != (4, 4):
            raise ValueError(f"GtsamPoseGraph.add_node needs a 4x4 odometry pose, got {X.shape}")
        X = X.copy()
        parent, ds = _edge(self.s, parent, s, ds)
        guess = self.X[parent] @ np.linalg.solve(self.odom[parent], X) if parent >= 0 else X
        self.s.append(float(s))
        self.parent.append(parent)
        self.ds.append(ds)
        self.odom.append(X)
        self.X = np.concatenate([self.X, guess[None]], axis=0)
        self._factor(("node", float(s), parent, ds, X.tobytes()))
        return len(self.s) - 1

    def transform(self, i: int) -> np.ndarray:
        return self.X[i] @ np.linalg.inv(self.odom[i])

    def transforms(self) -> np.ndarray:
        if not self.s:
            return np.zeros((0, 4, 4))
        return np.einsum("kij,kjl->kil", self.X, np.linalg.inv(np.asarray(self.odom)))

    def at(self, i: int, pivot_xy) -> np.ndarray:
        return correction_about(self.transform(i), pivot_xy)

    def positions_xy(self) -> np.ndarray:
        """(n, 2) every node's corrected position."""
        return self.X[:, :2, 3].copy()

    def predicted_sigma(self, a: int, o: int) -> np.ndarray:
        p = self.params
        ds = tree_path(self.parent, self.ds, a, o)
        return np.sqrt(ds) * np.array([p.drift_yaw, p.drift_xy, p.drift_xy, p.drift_z])

    def add_closure(self, a: int, o: int, X_WB_odom, delta, covariance) -> None:
        X_corr = self.transform(a) @ np.asarray(X_WB_odom, dtype=float)
        q = X_corr[:2, 3]
        Xa, Xo = self.X[a], self.X[o]
        Z = np.linalg.solve(Xo, delta_transform(delta, q) @ Xa)
        # the registration's covariance over delta, in the tangent space of X_a (right
        # perturbation, GTSAM's convention): J = d Log(X_a^-1 D(delta) X_a) / d delta
        J = np.zeros((6, 4))
        eps = 1e-6
        for k in range(4):
            e = np.zeros(4)
            e[k] = eps
            hi = _logmap(np.linalg.solve(Xa, delta_transform(np.asarray(delta) + e, q) @ Xa))
            lo = _logmap(np.linalg.solve(Xa, delta_transform(np.asarray(delta) - e, q) @ Xa))
            J[:, k] = (hi - lo) / (2 * eps)
        cov = J @ np.asarray(covariance, dtype=float) @ J.T
        P = np.eye(6) - J @ np.linalg.pinv(J)  # roll and pitch: not measured
        cov = 0.5 * (cov + cov.T) + 1e2 * P + 1e-12 * np.eye(6)
        self.closures.append((int(a), int(o), Z, cov))
        self._factor(("closure", int(a), int(o), Z.tobytes(), cov.tobytes()))

    # -- solving ------------------------------------------------------------------------------
    def _odometry_noise(self, j: int):
        """The noise of node j's odometry edge (from its parent)."""
        p = self.params
        ds = max(self.ds[j], 1e-3)
        sig = np.sqrt(ds) * np.array(
            [p.drift_tilt, p.drift_tilt, p.drift_yaw, p.drift_xy, p.drift_xy, p.drift_z]
        )
        return gtsam.noiseModel.Diagonal.Sigmas(sig)

    def _factors(self, n0: int, n1: int, c0: int, c1: int):
        """The factors of nodes [n0, n1) (with their odometry edges from their parents) and closures
        [c0, c1), and the initial values of those nodes."""
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        key = lambda i: gtsam.symbol("x", i)  # noqa: E731
        for i in range(n0, n1):
            values.insert(key(i), gtsam.Pose3(self.X[i]))
            if i == 0:
                graph.add(
                    gtsam.PriorFactorPose3(
                        key(0), gtsam.Pose3(self.odom[0]), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)
                    )
                )
            else:
                k = self.parent[i]
                rel = np.linalg.solve(self.odom[k], self.odom[i])
                graph.add(
                    gtsam.BetweenFactorPose3(
                        key(k), key(i), gtsam.Pose3(rel), self._odometry_noise(i)
                    )
                )
        huber = gtsam.noiseModel.mEstimator.Huber.Create(self.params.robust_kernel)
        for a, o, Z, cov in self.closures[c0:c1]:
            noise = gtsam.noiseModel.Robust.Create(huber, gtsam.noiseModel.Gaussian.Covariance(cov))
            graph.add(gtsam.BetweenFactorPose3(key(o), key(a), gtsam.Pose3(Z), noise))
        return graph, values

    def solve(self) -> None:
        """Adds the factors not yet in the iSAM2 cache and updates the estimate. The cache is
        used only if it was built from a prefix of exactly these factors (a copy of this state
        in another Context that went its own way, or a fresh context, rebuilds it)."""
        n = len(self.s)
        if n == 0:
            return
        c = self._cache
        n_factors = len(self._chain)
        done = c["n"]
        valid = (
            c["isam"] is not None and 0 < done <= n_factors and self._chain[done - 1] == c["key"]
        )
        if valid:
            nodes0, closures0 = c["nodes"], c["closures"]
        else:
            c["isam"] = gtsam.ISAM2(gtsam.ISAM2Params())
            nodes0 = closures0 = 0
        graph, values = self._factors(nodes0, n, closures0, len(self.closures))
        isam = c["isam"]
        isam.update(graph, values)
        if len(self.closures) > closures0:
            isam.update()  # a closure: one more relinearisation pass
        est = isam.calculateEstimate()
        key = lambda i: gtsam.symbol("x", i)  # noqa: E731
        self.X = np.array([est.atPose3(key(i)).matrix() for i in range(n)])
        c.update(key=self._chain[-1], n=n_factors, nodes=n, closures=len(self.closures))


def _logmap(T: np.ndarray) -> np.ndarray:
    """GTSAM's Pose3 Logmap (rotation first, then translation) of a 4x4 transform."""
    return np.asarray(gtsam.Pose3.Logmap(gtsam.Pose3(T)))


def make_pose_graph(params: LoopClosureParams):
    """The pose graph `params.pose_graph` names: "gtsam" (GtsamPoseGraph) or "ours" (PoseGraph)."""
    if params.pose_graph == "gtsam":
        return GtsamPoseGraph(params)
    if params.pose_graph == "ours":
        return PoseGraph(params)
    raise ValueError(
        f"localization.loop_closure.pose_graph must be gtsam or ours, got {params.pose_graph!r}"
    )
