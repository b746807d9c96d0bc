"""Submaps (not in the thesis; the design of Cartographer's and voxgraph's submaps): consecutive
depth scans fused in the frame of an anchor, the odometry pose of a pose-graph node.

A submap is a sparse voxel cloud: each `voxel` cube its scans hit keeps the mean of their points
weighted by the inverse of their height noise (the D435 model of ERRATA 3, as the map fuses
them) and the variance of that mean, so placing a submap in the world and fusing it into the
elevation map (ElevationMap.insert_fused) gives what inserting its scans would have given, to
within a voxel. It also keeps where the robot was (visit marks) and where its camera looked (to
find it again for a loop closure), both thinned on a grid so they stay bounded by area.

While open it accumulates in float64; once closed it is frozen (read-only float16/float32
arrays): closed submaps are shared between copies of the back end's state. Files: a versioned
.npz with named members only, read without unpickling (`save_submap`, `load_submap`).
"""

import io
import json
import zipfile
from dataclasses import dataclass, field

import numba
import numpy as np

MAGIC = "hexdrake-submap"
FILE_VERSION = 1
_OFF = 1 << 20  # voxel coordinates are packed as 21-bit fields of one int64 key
_PATH_CELL = 0.1  # m, visit marks thinned to one per cell of this size
_VIEW_CELL = 0.25  # m, view samples thinned to one per cell and direction octant


class SubmapFileError(ValueError):
    """A submap file that cannot be read: truncated, foreign, another version, bad arrays."""


@dataclass
class Submap:
    id: int
    node: int  # the pose-graph node it is anchored to
    X_WA: np.ndarray  # (4, 4) the anchor: body odometry pose when the submap began
    voxel: float  # m
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # voxel means (closed)
    sigma: np.ndarray = field(default_factory=lambda: np.zeros(0))  # m, their height 1-sigma
    path_A: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # robot positions
    views_A: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))  # camera x, y, axis
    # x, y, and the path length s [m] at which the view was taken
    s0: float = 0.0  # m, path length at its first scan
    s1: float = 0.0  # m, at its last
    t0: float = 0.0  # s
    t1: float = 0.0
    scans: int = 0
    closed: bool = False
    # open submaps only: weighted sums per voxel key (sorted)
    _keys: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64), repr=False)
    _sw: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    _swp: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)

    # -- the voxel means: stored once closed (float16 in the anchor frame, 8 B a voxel),
    # computed from the accumulators while open
    @property
    def points_A(self) -> np.ndarray:
        if self.closed or len(self._keys) == 0:
            return self.points
        return self._swp / self._sw[:, None]

    @property
    def variance(self) -> np.ndarray:
        """(N,) m^2, the variance of each voxel's height (float64)."""
        if self.closed or len(self._keys) == 0:
            return np.asarray(self.sigma, dtype=np.float64) ** 2
        return 1.0 / self._sw

    # -- building ------------------------------------------------------------------------------
    def add_scan(self, t: float, s: float, X_WB, X_BC, points_C, sigma_C) -> int:
        """Fuses a scan (points (N, 3) in the camera frame, their height 1-sigma (N,)) taken at
        body odometry pose X_WB through the camera mount X_BC. Returns the voxels now held."""
        if self.closed:
            raise ValueError(f"submap {self.id} is closed")
        X_AB = np.linalg.solve(self.X_WA, np.asarray(X_WB, dtype=float))
        X_AC = X_AB @ np.asarray(X_BC, dtype=float)
        if self.scans == 0:
            self.s0, self.t0 = float(s), float(t)
        self.s1, self.t1 = float(s), float(t)
        self.scans += 1
        self.path_A = _thin_add(self.path_A, X_AB[:3, 3])
        axis = X_AC[:2, 2] / max(float(np.linalg.norm(X_AC[:2, 2])), 1e-9)
        self.views_A = _thin_views_add(self.views_A, np.r_[X_AC[:2, 3], axis, s])
        p = np.asarray(points_C, dtype=np.float64)
        if len(p) == 0:
            return len(self._keys)
        w = 1.0 / np.maximum(np.asarray(sigma_C, dtype=np.float64) ** 2, 1e-12)
        # this scan's sums per voxel, then merged into the sorted accumulators (new arrays:
        # copies of an open submap share them, so they are never written in place)
        u, sw, swp = scan_voxel_sums(p, X_AC, w, self.voxel)
        pos = np.searchsorted(self._keys, u)
        hit = pos < len(self._keys)
        hit[hit] = self._keys[pos[hit]] == u[hit]
        acc_w, acc_p = self._sw.copy(), self._swp.copy()
        acc_w[pos[hit]] += sw[hit]
        acc_p[pos[hit]] += swp[hit]
        new = ~hit
        self._keys = np.insert(self._keys, pos[new], u[new])
        self._sw = np.insert(acc_w, pos[new], sw[new])
        self._swp = np.insert(acc_p, pos[new], swp[new], axis=0)
        return len(self._keys)

    def close(self) -> "Submap":
        """Freezes the submap: compact read-only arrays, no accumulators."""
        if self.closed:
            return self
        if len(self._keys):
            self.points = self._swp / self._sw[:, None]
            self.sigma = np.sqrt(1.0 / self._sw)
        self.points = _frozen(np.asarray(self.points).astype(np.float16))
        self.sigma = _frozen(np.asarray(self.sigma).astype(np.float16))
        self.path_A = _frozen(self.path_A.astype(np.float32))
        self.views_A = _frozen(self.views_A.astype(np.float32))
        self._keys = np.zeros(0, np.int64)
        self._sw = np.zeros(0)
        self._swp = np.zeros((0, 3))
        self.closed = True
        return self

    def copy(self) -> "Submap":
        """An independent copy (closed submaps are immutable and need none). Cheap: add_scan
        replaces the arrays instead of writing into them, so the copy shares them."""
        if self.closed:
            return self
        return Submap(
            self.id, self.node, self.X_WA, self.voxel, self.points, self.sigma,
            self.path_A, self.views_A, self.s0, self.s1, self.t0, self.t1, self.scans, False,
            self._keys, self._sw, self._swp,
        )  # fmt: skip

    def merge(self, other: "Submap", X_A_other: np.ndarray) -> "Submap":
        """A closed submap holding this one's voxels and `other`'s (placed by X_A_other, its
        anchor in this one's anchor frame) fused voxel by voxel (inverse-variance means): a
        revisit adds no memory for the place it saw again."""
        T = np.asarray(X_A_other, dtype=float)
        p_o = np.asarray(other.points_A, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
        p = np.vstack([np.asarray(self.points_A, dtype=np.float64), p_o])
        w = 1.0 / np.maximum(
            np.r_[np.asarray(self.variance, float), np.asarray(other.variance, float)], 1e-12
        )
        u, inv = np.unique(voxel_keys(p, self.voxel), return_inverse=True)
        sw = np.bincount(inv, weights=w, minlength=len(u))
        mp = np.stack(
            [np.bincount(inv, weights=p[:, d] * w, minlength=len(u)) for d in range(3)], axis=1
        )
        path_o = np.asarray(other.path_A, float) @ T[:3, :3].T + T[:3, 3]
        views_o = np.asarray(other.views_A, float).copy()
        if len(views_o):
            views_o[:, :2] = views_o[:, :2] @ T[:2, :2].T + T[:2, 3]
            views_o[:, 2:4] = views_o[:, 2:4] @ T[:2, :2].T
        out = Submap(
            self.id, self.node, self.X_WA, self.voxel, mp / sw[:, None], np.sqrt(1.0 / sw),
            _thin(np.vstack([np.asarray(self.path_A, float), path_o]), _PATH_CELL),
            _thin_views(np.vstack([np.asarray(self.views_A, float), views_o])),
            min(self.s0, other.s0), max(self.s1, other.s1), min(self.t0, other.t0),
            max(self.t1, other.t1), self.scans + other.scans,
        )  # fmt: skip
        return out.close()

    def without(self, other: "Submap", X_A_other: np.ndarray) -> "Submap":
        """A closed copy of this submap without its voxels that fall on voxels of `other` (whose
        anchor sits at X_A_other in this one's frame): what a revisit adds to a place an older
        submap holds. The older one stays the reference: nothing is averaged into it, so later
        closures still register on what was seen the first time."""
        return self.without_all([(other, X_A_other)])

    def without_all(self, others) -> "Submap":
        """without() of each (other, X_A_other) in turn: compiled, per other, this submap's
        remaining voxels placed in the other's frame, the other's voxels inside their box put in
        a hash set, and those found there dropped (a chain of without() calls over 25 older
        submaps took up to 103 ms of one map update; sorted keys and a binary search, 64)."""
        p = np.asarray(self.points_A, dtype=np.float64)
        keep = np.ones(len(p), dtype=bool)
        for other, X_A_other in others:
            if not keep.any():
                break
            if len(other) == 0:
                continue
            T = np.linalg.inv(np.asarray(X_A_other, dtype=float))  # this frame -> other's
            bad = _drop_on(
                p, keep, np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]),
                np.asarray(other.points_A, dtype=np.float64), float(other.voxel), _OFF,
            )  # fmt: skip
            if bad:
                raise ValueError(
                    f"points beyond +-{_OFF * other.voxel:.0f} m of a submap's anchor cannot be "
                    "stored"
                )
        out = Submap(
            self.id, self.node, self.X_WA, self.voxel, p[keep],
            np.sqrt(np.asarray(self.variance, dtype=np.float64)[keep]), self.path_A,
            self.views_A, self.s0, self.s1, self.t0, self.t1, self.scans,
        )  # fmt: skip
        return out.close()

    # -- use -----------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.points_A)

    def nbytes(self) -> int:
        arrays = (self.points, self.sigma, self.path_A, self.views_A, self.X_WA)
        extra = self._keys.nbytes + self._sw.nbytes + self._swp.nbytes
        return int(sum(np.asarray(a).nbytes for a in arrays) + extra)

    def bounds_A(self) -> np.ndarray:
        """(2, 2) [[xmin, ymin], [xmax, ymax]] of its points in the anchor frame (cached once
        closed)."""
        b = getattr(self, "_bounds", None)
        if b is not None:
            return b
        if len(self.points_A) == 0:
            b = np.zeros((2, 2))
        else:
            pa = np.asarray(self.points_A, dtype=float)[:, :2]
            b = np.array([pa.min(axis=0), pa.max(axis=0)])
        if self.closed:
            self._bounds = b
        return b

    def tiles_W(self, X_WA_corrected: np.ndarray, tile_m: float) -> np.ndarray:
        """(K, 2) the lattice tiles (of tile_m metres) under its bounds placed at a corrected
        anchor pose (the axis-aligned box around the turned bounds: a cover, cheap)."""
        b = self.bounds_A()
        T = np.asarray(X_WA_corrected, dtype=float)
        corners = np.array([[b[i, 0], b[j, 1]] for i in (0, 1) for j in (0, 1)])
        w = corners @ T[:2, :2].T + T[:2, 3]
        lo = np.floor(w.min(axis=0) / tile_m).astype(np.int64)
        hi = np.floor(w.max(axis=0) / tile_m).astype(np.int64)
        i, j = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
        return np.c_[i.ravel(), j.ravel()]

    def points_W(self, X_WA_corrected: np.ndarray) -> np.ndarray:
        """(N, 3) float64 its points placed at an (e.g. corrected) anchor pose."""
        T = np.asarray(X_WA_corrected, dtype=float)
        return np.asarray(self.points_A, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]

    def overlap(self, other: "Submap", X_A_other: np.ndarray) -> float:
        """Share of `other`'s voxels that fall on voxels of this submap when `other`'s anchor
        sits at X_A_other in this one's frame."""
        if len(other) == 0 or len(self) == 0:
            return 0.0
        T = np.asarray(X_A_other, dtype=float)
        p_o = np.asarray(other.points_A, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
        mine = voxel_keys(np.asarray(self.points_A, dtype=np.float64), self.voxel)
        return float(np.isin(voxel_keys(p_o, self.voxel), mine).mean())


def voxel_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    """One int64 per point: its voxel's integer coordinates packed in 21-bit fields."""
    v = np.floor(np.asarray(points, dtype=np.float64) / voxel).astype(np.int64) + _OFF
    if len(v) and (v.min() < 0 or v.max() >= 2 * _OFF):
        raise ValueError(
            f"points beyond +-{_OFF * voxel:.0f} m of a submap's anchor cannot be stored"
        )
    return (v[:, 0] << 42) | (v[:, 1] << 21) | v[:, 2]


@numba.njit(cache=True, nogil=True)
def _slot(key, size):  # pragma: no cover - compiled
    """The hash table slot of a packed voxel key (splitmix64's finaliser: every bit of the key,
    the x field's too, moves the slot; size a power of two)."""
    h = np.uint64(key)
    h ^= h >> np.uint64(33)
    h *= np.uint64(0xFF51AFD7ED558CCD)
    h ^= h >> np.uint64(33)
    h *= np.uint64(0xC4CEB9FE1A85EC53)
    h ^= h >> np.uint64(33)
    return np.int64(h & np.uint64(size - 1))


@numba.njit(cache=True, nogil=True)
def _pack(a, b, c):  # pragma: no cover - compiled
    """voxel_keys' packing of voxel indices (offset by _OFF) into one int64."""
    return (a << 42) | (b << 21) | c


@numba.njit(cache=True, nogil=True)
def _drop_on(p, keep, R, t, o, voxel, off):  # pragma: no cover - compiled
    """Clears keep[k] where point k (placed by R, t in the other's frame) falls in a voxel of the
    other's points o. Returns whether a point fell beyond the key's range."""
    n = p.shape[0]
    mk = np.empty(n, np.int64)
    lo = np.full(3, 1 << 62)
    hi = np.full(3, -(1 << 62))
    v = np.empty(3, np.int64)
    bad = False
    for k in range(n):
        if not keep[k]:
            continue
        for d in range(3):
            q = R[d, 0] * p[k, 0] + R[d, 1] * p[k, 1] + R[d, 2] * p[k, 2] + t[d]
            v[d] = np.int64(np.floor(q / voxel)) + off  # as voxel_keys
            lo[d] = min(lo[d], v[d])
            hi[d] = max(hi[d], v[d])
            if v[d] < 0 or v[d] >= 2 * off:
                bad = True
        mk[k] = _pack(v[0], v[1], v[2])
    if lo[0] > hi[0]:
        return bad
    m = o.shape[0]
    size = 1
    while size < 2 * m:
        size *= 2
    table = np.full(size, -1, np.int64)
    for k in range(m):
        inside = True
        for d in range(3):
            v[d] = np.int64(np.floor(o[k, d] / voxel)) + off
            if v[d] < lo[d] or v[d] > hi[d]:
                inside = False
        if not inside:
            continue
        key = _pack(v[0], v[1], v[2])
        h = _slot(key, size)
        while table[h] >= 0 and table[h] != key:
            h = (h + 1) & (size - 1)
        table[h] = key
    for k in range(n):
        if not keep[k]:
            continue
        key = mk[k]
        h = _slot(key, size)
        while table[h] >= 0:
            if table[h] == key:
                keep[k] = False
                break
            h = (h + 1) & (size - 1)
    return bad


@numba.njit(cache=True, nogil=True)
def _scan_voxel_sums(p_C, R, t, w, voxel, off):  # pragma: no cover - compiled
    n = p_C.shape[0]
    keys = np.empty(n, np.int64)
    p_A = np.empty((n, 3))
    bad = False
    for k in range(n):
        for d in range(3):
            p_A[k, d] = R[d, 0] * p_C[k, 0] + R[d, 1] * p_C[k, 1] + R[d, 2] * p_C[k, 2] + t[d]
        a = np.int64(np.floor(p_A[k, 0] / voxel)) + off  # as voxel_keys
        b = np.int64(np.floor(p_A[k, 1] / voxel)) + off
        c = np.int64(np.floor(p_A[k, 2] / voxel)) + off
        if a < 0 or b < 0 or c < 0 or a >= 2 * off or b >= 2 * off or c >= 2 * off:
            bad = True
        keys[k] = _pack(a, b, c)
    # group by an open-addressing hash table (no sort of the N points), sums in index order
    # (bincount's), then only the M distinct keys are sorted
    size = 1
    while size < 2 * n:
        size *= 2
    table = np.full(size, -1, np.int64)
    group = np.empty(n, np.int64)
    first = np.empty(n, np.int64)
    m = 0
    for k in range(n):
        h = _slot(keys[k], size)
        while True:
            g = table[h]
            if g < 0:
                table[h] = m
                first[m] = keys[k]
                group[k] = m
                m += 1
                break
            if first[g] == keys[k]:
                group[k] = g
                break
            h = (h + 1) & (size - 1)
    sw0 = np.zeros(m)
    swp0 = np.zeros((m, 3))
    for k in range(n):
        g = group[k]
        sw0[g] += w[k]
        for d in range(3):
            swp0[g, d] += p_A[k, d] * w[k]
    order = np.argsort(first[:m])
    u = first[:m][order]
    sw = sw0[order]
    swp = np.empty((m, 3))
    for g in range(m):
        for d in range(3):
            swp[g, d] = swp0[order[g], d]
    return u, sw, swp, bad


def scan_voxel_sums(points_C, X_AC, weights, voxel: float):
    """A scan's points (N, 3) in the camera frame placed in the anchor frame by X_AC (4, 4) and
    summed per voxel: (sorted voxel keys (M,) as voxel_keys packs them, sum of the weights (M,),
    weighted sums of the points (M, 3)). One compiled pass and one sort (np.unique plus four
    bincounts measured 1.8 ms at 23 k points, this 0.6 ms)."""
    X = np.asarray(X_AC, dtype=np.float64)
    u, sw, swp, bad = _scan_voxel_sums(
        np.ascontiguousarray(points_C, dtype=np.float64), np.ascontiguousarray(X[:3, :3]),
        np.ascontiguousarray(X[:3, 3]), np.ascontiguousarray(weights, dtype=np.float64),
        float(voxel), _OFF,
    )  # fmt: skip
    if bad:
        raise ValueError(
            f"points beyond +-{_OFF * voxel:.0f} m of a submap's anchor cannot be stored"
        )
    return u, sw, swp


def _thin_add(p: np.ndarray, x: np.ndarray, cell: float = _PATH_CELL) -> np.ndarray:
    """_thin(vstack([p, x])) of an already thinned p and one point x: x replaces p's point in its
    cell (the last one given is kept)."""
    k = np.floor(np.asarray(p)[:, :2] / cell)
    same = np.all(k == np.floor(np.asarray(x)[:2] / cell), axis=1)
    return np.vstack([np.asarray(p)[~same], x])


def _view_key(v: np.ndarray) -> np.ndarray:
    k = np.floor(v[:, :2] / _VIEW_CELL).astype(np.int64)
    octant = np.floor((np.arctan2(v[:, 3], v[:, 2]) + np.pi) / (np.pi / 4)).astype(np.int64) % 8
    return np.c_[k, octant]


def _thin_views_add(v: np.ndarray, x: np.ndarray) -> np.ndarray:
    """_thin_views(vstack([v, x])) of already thinned views v and one view x: x is kept only if
    its cell and octant hold no view yet (the oldest one is kept)."""
    v = np.asarray(v)
    if len(v) and np.any(np.all(_view_key(v) == _view_key(x[None, :]), axis=1)):
        return v
    return np.vstack([v, x])


def _thin(p: np.ndarray, cell: float) -> np.ndarray:
    """One point per horizontal cell (the last one given)."""
    if len(p) < 2:
        return p
    k = np.floor(p[:, :2] / cell).astype(np.int64)
    _, idx = np.unique(k[::-1], axis=0, return_index=True)
    return p[np.sort(len(p) - 1 - idx)]


def _thin_views(v: np.ndarray) -> np.ndarray:
    """One view (x, y, axis x, axis y, s) per cell of _VIEW_CELL and octant of direction (the
    oldest one: an earlier visit must be old enough to close a loop on)."""
    if len(v) < 2:
        return v
    _, idx = np.unique(_view_key(v), axis=0, return_index=True)
    return v[np.sort(idx)]


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


# -- files ---------------------------------------------------------------------------------------
_MEMBERS = {  # name -> (dtype kind, trailing shape or None for scalars/strings)
    "points_A": ("f", (3,)),
    "sigma": ("f", ()),
    "path_A": ("f", (3,)),
    "views_A": ("f", (5,)),
    "X_WA": ("f", None),  # exactly (4, 4)
}
MAX_MEMBER_BYTES = 256 * 1024 * 1024  # a submap is a few hundred kB; refuse absurd members


def submap_bytes(sm: Submap) -> bytes:
    """The submap as the bytes of its file (see save_submap): what a teammate receives."""
    if not sm.closed:
        sm = sm.copy().close()
    meta = {
        "magic": MAGIC,
        "version": FILE_VERSION,
        "id": int(sm.id),
        "node": int(sm.node),
        "voxel": float(sm.voxel),
        "s0": sm.s0,
        "s1": sm.s1,
        "t0": sm.t0,
        "t1": sm.t1,
        "scans": int(sm.scans),
    }
    buf = io.BytesIO()
    np.savez_compressed(
        buf,
        meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
        points_A=np.asarray(sm.points, np.float16),
        sigma=np.asarray(sm.sigma, np.float16),
        path_A=np.asarray(sm.path_A, np.float32),
        views_A=np.asarray(sm.views_A, np.float32),
        X_WA=np.asarray(sm.X_WA, np.float64),
    )
    return buf.getvalue()


def save_submap(sm: Submap, path) -> None:
    """Writes the submap to `path` (.npz, versioned) atomically, with the user's file mode
    (hexdrake.atomic.write_bytes)."""
    from hexdrake.atomic import write_bytes

    write_bytes(path, submap_bytes(sm))


def load_submap(path_or_bytes) -> Submap:
    """Reads a submap written by save_submap / submap_bytes. Raises SubmapFileError for a
    truncated, foreign or other-version file or bad arrays; never unpickles, reads only the
    named members and checks each one's declared size before decompressing it."""
    src = io.BytesIO(path_or_bytes) if isinstance(path_or_bytes, bytes) else path_or_bytes
    name = "<bytes>" if isinstance(path_or_bytes, bytes) else str(path_or_bytes)
    try:
        with zipfile.ZipFile(src) as z:
            infos = {i.filename: i for i in z.infolist()}
            arrays = {}
            for member in ("meta", *_MEMBERS):
                info = infos.get(member + ".npy")
                if info is None:
                    raise SubmapFileError(f"{name}: not a submap file (no member {member!r})")
                if info.file_size > MAX_MEMBER_BYTES:
                    raise SubmapFileError(
                        f"{name}: member {member!r} declares {info.file_size} bytes "
                        f"(more than {MAX_MEMBER_BYTES})"
                    )
                with z.open(info) as f:
                    arrays[member] = np.lib.format.read_array(
                        io.BytesIO(f.read()), allow_pickle=False
                    )
    except SubmapFileError:
        raise
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError) as e:
        raise SubmapFileError(f"{name}: not a readable submap file ({e})") from e
    try:
        meta = json.loads(bytes(arrays["meta"].astype(np.uint8)).decode())
    except (ValueError, UnicodeDecodeError) as e:
        raise SubmapFileError(f"{name}: unreadable header ({e})") from e
    if not isinstance(meta, dict) or meta.get("magic") != MAGIC:
        raise SubmapFileError(f"{name}: not a hexdrake submap (magic {meta!r:.60})")
    if meta.get("version") != FILE_VERSION:
        raise SubmapFileError(
            f"{name}: submap file version {meta.get('version')!r}, this hexdrake reads "
            f"{FILE_VERSION}"
        )
    for member, (kind, tail) in _MEMBERS.items():
        a = arrays[member]
        shape_ok = a.shape == (4, 4) if tail is None else (a.ndim >= 1 and a.shape[1:] == tail)
        if a.dtype.kind != kind or not shape_ok:
            want = "(4, 4)" if tail is None else "(N" + "".join(f", {d}" for d in tail) + ")"
            raise SubmapFileError(
                f"{name}: member {member!r} has dtype {a.dtype} shape {a.shape}, expected "
                f"float {want}"
            )
        if not np.all(np.isfinite(a)):
            raise SubmapFileError(f"{name}: member {member!r} holds NaN or inf")
    n = len(arrays["points_A"])
    if len(arrays["sigma"]) != n or np.any(arrays["sigma"] <= 0):
        raise SubmapFileError(f"{name}: sigma must be {n} positive values")
    try:
        voxel = float(meta["voxel"])
        sm = Submap(
            int(meta["id"]), int(meta["node"]), arrays["X_WA"].astype(np.float64), voxel,
            arrays["points_A"], arrays["sigma"], arrays["path_A"], arrays["views_A"],
            float(meta["s0"]), float(meta["s1"]), float(meta["t0"]), float(meta["t1"]),
            int(meta["scans"]),
        )  # fmt: skip
    except (KeyError, TypeError, ValueError) as e:
        raise SubmapFileError(f"{name}: bad header field ({e})") from e
    if not voxel > 0:
        raise SubmapFileError(f"{name}: voxel must be > 0, got {voxel}")
    return sm.close()
