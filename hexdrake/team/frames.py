"""Unknown start poses (issue 14, `multi.known_start_poses: false`): each robot speaks in its own
frame, and a receiver finds a teammate's frame by registering the two maps.

A robot's own frame F is its start pose (x ahead, y left, z up, origin at its body's start):
what its odometry would report. With known start poses every robot works in the world frame W;
without them a robot sends everything in its F: its pose, its claimed goal and path, and its
map, re-gridded on F's lattice (FramedMap: each F cell takes the W cell its centre falls in).
The receiver knows nothing of the sender's F. It keeps what it received as points in F
(TeammateFrame) and, once they hold enough relief, registers them on its own map:

1. a global search (no initial guess): for each yaw of a grid (yaw_step_deg), the received
   points' relief image (cells whose height range over their 3 x 3 neighbourhood exceeds
   relief_m, on a search_cell_m grid) is rotated and cross-correlated with the robot's own
   (FFT); the peaks give candidate (yaw, x, y), z from the median height difference;
2. each candidate refined by the SLAM back end's registration (hexdrake.slam.registration
   .register, point-to-plane ICP over yaw, x, y, z with its support and basin checks);
3. the refined fit of least residual is accepted when the registration is ok and it is
   confirmed: a later attempt on more data lands within confirm_m and confirm_deg of it.

Until then nothing of that teammate is used (its tiles wait, its pose and claims are not
known); afterwards everything it sends is moved into the robot's frame by the found pose.
"""

from dataclasses import dataclass, field

import numpy as np

from hexdrake.localization.params import LoopClosureParams
from hexdrake.slam.registration import register


@dataclass(frozen=True)
class Pose2:
    """A planar rigid transform with a height offset: p_A = R(yaw) p_B + (x, y), z_A = z_B + z
    (the pose of frame B in frame A)."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    z: float = 0.0

    @staticmethod
    def of_start(start, z: float = 0.0) -> "Pose2":
        """A robot's own frame in W from its start [x, y, yaw] and its body's start height."""
        s = np.asarray(start, dtype=float).reshape(-1)
        return Pose2(float(s[0]), float(s[1]), float(s[2]), float(z))

    def rotation(self) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, -s], [s, c]])

    def apply(self, pts) -> np.ndarray:
        """Points (N, 2) or (N, 3) of B expressed in A."""
        p = np.asarray(pts, dtype=float)
        flat = p.reshape(-1, p.shape[-1]) if p.size else p.reshape(0, p.shape[-1] if p.ndim else 2)
        out = flat.copy()
        out[:, :2] = flat[:, :2] @ self.rotation().T + [self.x, self.y]
        if out.shape[1] > 2:
            out[:, 2] = flat[:, 2] + self.z
        return out.reshape(p.shape)

    def inverse(self) -> "Pose2":
        R = self.rotation()
        t = -R.T @ [self.x, self.y]
        return Pose2(float(t[0]), float(t[1]), -self.yaw, -self.z)

    def compose(self, other: "Pose2") -> "Pose2":
        """self * other: the pose of other's B in self's A (other maps C to B)."""
        t = self.rotation() @ [other.x, other.y] + [self.x, self.y]
        return Pose2(float(t[0]), float(t[1]), _wrap(self.yaw + other.yaw), self.z + other.z)

    def distance(self, other: "Pose2") -> tuple[float, float]:
        """(m, rad) between the two: their translations' distance, their yaws' difference."""
        return float(np.hypot(self.x - other.x, self.y - other.y)), abs(_wrap(self.yaw - other.yaw))


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


class FramedMap:
    """An ElevationMap (in W) seen on the lattice of the robot's own frame F (X_WF: F in W),
    with the map interface hexdrake.sharing.MapSender reads: read_tiles (each F cell takes the
    W cell its centre falls in, so no F cell is left empty inside known ground), waypoints (in
    F), window_m, height_step_m, instance, history (of the map)."""

    def __init__(self, m, X_WF: Pose2):
        self.m, self.X_WF = m, X_WF
        self.params = m.params

    def __getattr__(self, name):  # window_m, height_step_m, instance, ...
        return getattr(self.m, name)

    @property
    def waypoints(self):
        w = np.asarray(self.m.waypoints, dtype=float).reshape(-1, 2)
        return self.X_WF.inverse().apply(w)

    def read_tiles(self, i0: int, j0: int, ni: int, nj: int):
        """(coords (K, 2), elev, var, cls, visited (K, T, T)) of F's tiles [i0, i0+ni) x
        [j0, j0+nj) that hold a known cell."""
        res, T = self.params.resolution, self.params.tile_cells
        empty = (np.zeros((0, 2), np.int64), np.zeros((0, T, T), np.float32),
                 np.zeros((0, T, T), np.float32), np.zeros((0, T, T), np.uint8),
                 np.zeros((0, T, T), np.uint8))  # fmt: skip
        # only the F tiles over the W map's known tiles (the window may be the whole world:
        # its cells are gridded densely below, so a 48 m window of an empty map cost 0.25 s)
        box = self.m.known_bounds() if hasattr(self.m, "known_bounds") else None
        if box is None:
            return empty
        x0, y0, x1, y1 = box
        corners_F = self.X_WF.inverse().apply(np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]]))
        tile_m = T * res
        lo = np.floor(corners_F.min(axis=0) / tile_m).astype(np.int64)
        hi = np.floor(corners_F.max(axis=0) / tile_m).astype(np.int64) + 1
        a_i, a_j = max(int(i0), int(lo[0])), max(int(j0), int(lo[1]))
        b_i, b_j = min(int(i0 + ni), int(hi[0])), min(int(j0 + nj), int(hi[1]))
        if b_i <= a_i or b_j <= a_j:
            return empty
        i0, j0, ni, nj = a_i, a_j, b_i - a_i, b_j - a_j
        ii, jj = np.meshgrid(np.arange(i0 * T, (i0 + ni) * T), np.arange(j0 * T, (j0 + nj) * T),
                             indexing="ij")  # fmt: skip
        c_F = np.stack([(ii + 0.5) * res, (jj + 0.5) * res], axis=-1).reshape(-1, 2)
        c_W = self.X_WF.apply(c_F)
        wi = np.floor(c_W[:, 0] / res).astype(np.int64)
        wj = np.floor(c_W[:, 1] / res).astype(np.int64)
        ti, tj = np.floor_divide(wi, T), np.floor_divide(wj, T)
        lo_i, lo_j = int(ti.min()), int(tj.min())
        n_i, n_j = int(ti.max()) - lo_i + 1, int(tj.max()) - lo_j + 1
        coords, elev, var, cls, vis = self.m.read_tiles(lo_i, lo_j, n_i, n_j)
        shape = (n_i * T, n_j * T)
        E = np.full(shape, np.nan, np.float32)
        V = np.full(shape, np.inf, np.float32)
        C = np.zeros(shape, np.uint8)
        S = np.zeros(shape, np.uint8)
        for k, (ci, cj) in enumerate(coords):
            a, b = (int(ci) - lo_i) * T, (int(cj) - lo_j) * T
            E[a : a + T, b : b + T] = elev[k]
            V[a : a + T, b : b + T] = var[k]
            C[a : a + T, b : b + T] = cls[k]
            S[a : a + T, b : b + T] = vis[k]
        u, v = wi - lo_i * T, wj - lo_j * T
        out_shape = (ni, T, nj, T)

        def grid(A, dz=0.0):
            g = A[u, v].reshape(ni * T, nj * T).reshape(out_shape).transpose(0, 2, 1, 3)
            return (g + dz).reshape(ni * nj, T, T) if dz else g.reshape(ni * nj, T, T)

        e = grid(E, -self.X_WF.z)
        keep = np.isfinite(e).reshape(len(e), -1).any(axis=1)
        ci, cj = np.meshgrid(np.arange(i0, i0 + ni), np.arange(j0, j0 + nj), indexing="ij")
        tc = np.stack([ci.ravel(), cj.ravel()], axis=1)[keep]
        return tc, e[keep], grid(V)[keep], grid(C)[keep], grid(S)[keep]


def height_image(pts: np.ndarray, cell: float, origin, shape):
    """(I, J) the mean height of the points in each cell of `cell` m at `origin` (0 where
    none), and the (I, J) bool of the cells holding a point."""
    ij = np.floor((pts[:, :2] - origin) / cell).astype(np.int64)
    ok = np.all((ij >= 0) & (ij < shape), axis=1)
    ij, z = ij[ok], pts[ok, 2]
    flat = ij[:, 0] * shape[1] + ij[:, 1]
    cnt = np.bincount(flat, minlength=shape[0] * shape[1]).reshape(shape)
    tot = np.bincount(flat, weights=z, minlength=shape[0] * shape[1]).reshape(shape)
    known = cnt > 0
    img = np.where(known, tot / np.maximum(cnt, 1), 0.0)
    if known.any():
        img[known] -= img[known].mean()  # (the correlation is offset free; this keeps it exact)
    return img, known


def relief_image(pts: np.ndarray, cell: float, relief: float, origin, shape):
    """(I, J) float: 1 where the points' heights within a cell's 3 x 3 neighbourhood range over
    more than `relief` m (walls, rocks, edges: what pins a registration down), on the grid of
    `cell` m at `origin`; and the (I, J) bool of the cells holding a point."""
    ij = np.floor((pts[:, :2] - origin) / cell).astype(np.int64)
    ok = np.all((ij >= 0) & (ij < shape), axis=1)
    ij, z = ij[ok], pts[ok, 2]
    hi = np.full(shape, -np.inf)
    lo = np.full(shape, np.inf)
    np.maximum.at(hi, (ij[:, 0], ij[:, 1]), z)
    np.minimum.at(lo, (ij[:, 0], ij[:, 1]), z)
    known = np.isfinite(hi)
    H = np.pad(hi, 1, constant_values=-np.inf)
    L = np.pad(lo, 1, constant_values=np.inf)
    hmax, lmin = hi.copy(), lo.copy()
    for da in (-1, 0, 1):
        for db in (-1, 0, 1):
            sl = (slice(1 + da, 1 + da + shape[0]), slice(1 + db, 1 + db + shape[1]))
            hmax = np.maximum(hmax, H[sl])
            lmin = np.minimum(lmin, L[sl])
    img = (known & (hmax - lmin > relief)).astype(float)
    return img, known


@dataclass
class FrameSearchParams:
    yaw_step_deg: float = 3.0
    search_cell_m: float = 0.15
    relief_m: float = 0.06  # m of height range in a 3 x 3 neighbourhood: relief
    min_relief_cells: int = 40  # common relief cells of an accepted fit: twice half this
    min_overlap_cells: int = 400  # of the search grid (0.15 m: 9 m^2) the two maps share
    candidates: int = 6  # distinct correlation peaks refined by ICP (two fits: ambiguous)
    min_relief_iou: float = 0.4  # of the relief cells where the registered maps overlap
    max_points: int = 6000  # per cloud handed to the registration (a random subset)
    confirm_m: float = 0.15
    confirm_deg: float = 3.0
    attempt_period_s: float = 5.0
    registration: LoopClosureParams = field(default_factory=LoopClosureParams)


def search_relative_pose(own_W: np.ndarray, theirs_F: np.ndarray, prm: FrameSearchParams,
                         rng=None):  # fmt: skip
    """The pose of the teammate's frame F in the robot's W (Pose2) that lays its points
    (N, 3 in F) onto the robot's own (M, 3 in W), and the registration's IcpResult; (None,
    reason) when no candidate registers."""
    rng = rng or np.random.default_rng(0)
    a = np.asarray(own_W, dtype=float).reshape(-1, 3)
    b = np.asarray(theirs_F, dtype=float).reshape(-1, 3)
    if len(a) < prm.registration.min_pairs or len(b) < prm.registration.min_pairs:
        return None, f"too few points ({len(a)} own, {len(b)} received)"
    cell = prm.search_cell_m
    ca, cb = a[:, :2].mean(axis=0), b[:, :2].mean(axis=0)
    ra = np.max(np.linalg.norm(a[:, :2] - ca, axis=1))
    rb = np.max(np.linalg.norm(b[:, :2] - cb, axis=1))
    # a common square canvas: own points about its centre, each rotation of theirs about
    # theirs; the correlation's cyclic shifts cover every overlap of the two discs
    n = int(2 ** np.ceil(np.log2(2 * (ra + rb) / cell + 4)))
    half = n * cell / 2
    A, ka = height_image(a, cell, ca - half, (n, n))
    if ka.sum() < prm.min_overlap_cells:
        return None, f"too little own map ({int(ka.sum())} cells)"
    fa, fa2, fm = (np.fft.rfft2(x) for x in (A, A * A, ka.astype(float)))

    def corr(F, G):  # sum_u a(u + d) b(u), every cyclic shift d
        return np.fft.irfft2(F * np.conj(G), s=(n, n))

    peaks = []
    for yaw in np.deg2rad(np.arange(0.0, 360.0, prm.yaw_step_deg)):
        R = Pose2(0, 0, float(yaw)).rotation()
        bb = np.c_[(b[:, :2] - cb) @ R.T, b[:, 2]]
        B, kb = height_image(bb, cell, np.array([-half, -half]), (n, n))
        gb, gb2, gm = (np.fft.rfft2(x) for x in (B, B * B, kb.astype(float)))
        # masked normalised cross-correlation (Padfield 2012): over the overlap of the two
        # known masks at each shift, the correlation of the heights (offset and scale free)
        N = np.rint(corr(fm, gm))
        sa, sb = corr(fa, gm), corr(fm, gb)
        num = corr(fa, gb) - sa * sb / np.maximum(N, 1)
        va = corr(fa2, gm) - sa * sa / np.maximum(N, 1)
        vb = corr(fm, gb2) - sb * sb / np.maximum(N, 1)
        ncc = num / np.sqrt(np.maximum(va * vb, 1e-18))
        ncc[(N < prm.min_overlap_cells) | (va <= 1e-12) | (vb <= 1e-12)] = -1.0
        k = int(np.argmax(ncc))
        di, dj = np.unravel_index(k, ncc.shape)
        di, dj = (di + n // 2) % n - n // 2, (dj + n // 2) % n - n // 2
        peaks.append((float(ncc.flat[k]), float(yaw), di, dj))
    peaks.sort(key=lambda r: -r[0])
    sub_a = a[rng.permutation(len(a))[: prm.max_points]]
    sub_b = b[rng.permutation(len(b))[: prm.max_points]]
    fits, why = [], "no candidate registered"
    for _score, yaw, di, dj in _distinct(peaks, prm.candidates, cell):
        R = Pose2(0, 0, yaw).rotation()
        # B's pixel (u) holds theirs rotated about cb at -half + u*cell; A's pixel (u + d)
        # holds own at ca - half + (u + d)*cell: theirs (rotated, about cb) + shift = own
        t = ca + np.array([di, dj]) * cell - R @ cb
        guess = Pose2(float(t[0]), float(t[1]), yaw, 0.0)
        moved = guess.apply(sub_b)
        dz = _median_dz(sub_a, moved, cell)
        if dz is None:
            continue
        moved[:, 2] += dz
        res = register(moved, sub_a, moved[:, :2].mean(axis=0), prm.registration)
        if not res.ok:
            why = res.reason
            continue
        pivot = moved[:, :2].mean(axis=0)
        pose = _compose_delta(Pose2(guess.x, guess.y, guess.yaw, dz), res.delta, pivot)
        iou, common = relief_agreement(a, pose.apply(b), prm)
        if iou < prm.min_relief_iou or common < prm.min_relief_cells // 2:
            why = (f"relief disagrees where the maps overlap (IoU {iou:.2f}, {common} common "
                   "relief cells)")  # fmt: skip
            continue
        if not any(_same(pose, f[0], prm) for f in fits):
            fits.append((pose, res, iou))
    if not fits:
        return None, why
    if len(fits) > 1:
        # two different poses fit (a repeated structure, a symmetric one): neither is taken
        return None, f"ambiguous: {len(fits)} different poses register"
    return fits[0][0], fits[0][1]


def _distinct(peaks, k: int, cell: float):
    """The k best correlation peaks (score, yaw, di, dj) at least 15 deg or 0.5 m apart."""
    out = []
    for p in peaks:
        if all(abs(_wrap(p[1] - q[1])) > np.deg2rad(15) or np.hypot(p[2] - q[2], p[3] - q[3])
               * cell > 0.5 for q in out):  # fmt: skip
            out.append(p)
        if len(out) >= k:
            break
    return out


def _same(a: "Pose2", b: "Pose2", prm: "FrameSearchParams") -> bool:
    dm, dyaw = a.distance(b)
    return dm <= prm.confirm_m and dyaw <= np.deg2rad(prm.confirm_deg)


def relief_agreement(a: np.ndarray, b: np.ndarray, prm: FrameSearchParams) -> tuple[float, int]:
    """(IoU, count) of the two clouds' relief cells (both (N, 3) in one frame) over the cells
    both know: ground against a wall is a disagreement, ground against ground says nothing. A
    smooth patch registers on any other with a small residual; the relief must match too."""
    lo = np.minimum(a[:, :2].min(axis=0), b[:, :2].min(axis=0)) - prm.search_cell_m
    hi = np.maximum(a[:, :2].max(axis=0), b[:, :2].max(axis=0)) + prm.search_cell_m
    shape = tuple(np.ceil((hi - lo) / prm.search_cell_m).astype(int) + 1)
    A, ka = relief_image(a, prm.search_cell_m, prm.relief_m, lo, shape)
    B, kb = relief_image(b, prm.search_cell_m, prm.relief_m, lo, shape)
    both = ka & kb
    ra, rb = (A > 0) & both, (B > 0) & both
    union = int((ra | rb).sum())
    common = int((ra & rb).sum())
    return (common / union if union else 0.0), common


def _median_dz(a: np.ndarray, b: np.ndarray, cell: float) -> float | None:
    """The median height difference of a over b in the cells both hold (None: no common cell)."""
    from scipy.spatial import cKDTree

    d, j = cKDTree(a[:, :2]).query(b[:, :2], distance_upper_bound=cell)
    ok = np.isfinite(d)
    if ok.sum() < 20:
        return None
    return float(np.median(a[j[ok], 2] - b[ok, 2]))


def _compose_delta(guess: Pose2, delta, pivot) -> Pose2:
    """The registration's delta (yaw about pivot, x, y, z; applied after `guess`) composed
    with the guess: p -> Rz(dyaw)(guess(p) - c) + c + dt."""
    c = np.asarray(pivot, dtype=float)[:2]
    D = Pose2(0, 0, float(delta[0])).rotation()
    t = D @ (np.array([guess.x, guess.y]) - c) + c + np.asarray(delta[1:3], dtype=float)
    return Pose2(float(t[0]), float(t[1]), _wrap(guess.yaw + float(delta[0])),
                 guess.z + float(delta[3]))  # fmt: skip


@dataclass
class TeammateFrame:
    """What a robot knows of one teammate's frame: the points received (in F, one per cell,
    the newest height), the last candidate pose, the accepted one (None until confirmed)."""

    points: dict = field(default_factory=dict)  # (i, j) cell of F -> (x, y, z) in F
    candidate: Pose2 | None = None
    X_WF: Pose2 | None = None  # accepted: the teammate's frame in the robot's
    next_attempt: float = 0.0
    attempts: int = 0
    reason: str = "no map received"

    def add(self, pts_F: np.ndarray, resolution: float) -> None:
        for p in np.asarray(pts_F, dtype=float).reshape(-1, 3):
            self.points[(int(np.floor(p[0] / resolution)), int(np.floor(p[1] / resolution)))] = (
                float(p[0]), float(p[1]), float(p[2]))  # fmt: skip

    def cloud(self) -> np.ndarray:
        return np.array(list(self.points.values()), dtype=float).reshape(-1, 3)

    def attempt(self, own_W: np.ndarray, now: float, prm: FrameSearchParams) -> bool:
        """One registration attempt of all its points when due; True when the pose is
        accepted now."""
        return self.attempt_on(own_W, self.cloud(), now, prm)

    def attempt_on(self, own_W, cloud_F, now: float, prm: FrameSearchParams) -> bool:
        """One registration attempt of these of its points (N, 3 in F) when due."""
        if self.X_WF is not None or now < self.next_attempt:
            return False
        self.next_attempt = now + prm.attempt_period_s
        self.attempts += 1
        found, res = search_relative_pose(own_W, cloud_F, prm)
        if found is None:
            self.reason = res
            return False
        if self.candidate is not None:
            if _same(found, self.candidate, prm):
                self.X_WF = found
                self.reason = f"registered (rms {res.rms * 100:.1f} cm, {res.pairs} pairs)"
                return True
        self.candidate = found
        self.reason = "candidate, to be confirmed"
        return False
