"""Quadtree of dense tiles holding the elevation map cells (thesis 4.3.1, Table 3, Fig. 11).

Leaves are small square tiles of T x T cells kept in pooled numpy arrays; internal nodes are rows of
a (n, 4) child table. The tree grows by adding a new root when data arrive beyond its edge (4.3.6),
and a whole rectangle of tiles is looked up at once, one vectorised step per level (the QPTRmatrix).

The tile layers are `TilePool`s: chunks of CHUNK tiles that copies of the tree share until one
of them writes a chunk (copy-on-write), so the Drake Context's copy of a map at every update
costs the chunks that update touches, not the map.
"""

import copy

import numpy as np

_GROWTH = 1.25  # capacity growth factor of the pools: keeps the slack (and memory_bytes) small


def _grow(array: np.ndarray, needed: int, fill) -> np.ndarray:
    """Return `array` with at least `needed` rows, the new rows set to `fill`."""
    cap = array.shape[0]
    if needed <= cap:
        return array
    new_cap = max(needed, int(cap * _GROWTH) + 16)
    out = np.empty((new_cap,) + array.shape[1:], dtype=array.dtype)
    out[:cap] = array
    out[cap:] = fill
    return out


class TilePool:
    """One per-cell layer of the tiles, (n, T, T), in chunks of CHUNK tiles. Indexing reads
    (an int array of tile ids, or a slice) and writes (an int array of ids) like an ndarray;
    get_flat / set_flat address single cells (id T^2 + row T + col). A deep copy shares the
    chunks; a write first copies the chunks it touches that are shared."""

    CHUNK = 128

    def __init__(self, T: int, dtype, fill, n: int = 0):
        self.T, self.dtype, self.fill = int(T), np.dtype(dtype), fill
        self.chunks: list[np.ndarray] = []
        self.owned: list[bool] = []
        self.ensure(n)

    @property
    def capacity(self) -> int:
        return len(self.chunks) * self.CHUNK

    @property
    def nbytes(self) -> int:
        return int(sum(c.nbytes for c in self.chunks))

    def ensure(self, n: int) -> None:
        """Capacity for at least n tiles (new tiles hold the fill value)."""
        while self.capacity < n:
            self.chunks.append(np.full((self.CHUNK, self.T, self.T), self.fill, self.dtype))
            self.owned.append(True)

    def trim(self, n: int) -> None:
        """Drop whole chunks beyond the first n tiles."""
        keep = max(1, -(-n // self.CHUNK))
        del self.chunks[keep:], self.owned[keep:]

    def __deepcopy__(self, memo):
        new = TilePool.__new__(TilePool)
        new.T, new.dtype, new.fill = self.T, self.dtype, self.fill
        new.chunks = list(self.chunks)
        new.owned = [False] * len(self.chunks)
        self.owned = [False] * len(self.chunks)  # shared now: both copy before writing
        memo[id(self)] = new
        return new

    def _writable(self, c: int) -> np.ndarray:
        if not self.owned[c]:
            self.chunks[c] = self.chunks[c].copy()
            self.owned[c] = True
        return self.chunks[c]

    @staticmethod
    def _groups(chunk_of: np.ndarray):
        """(chunk, positions) for each chunk the entries fall in."""
        if chunk_of.size == 0:
            return
        lo, hi = int(chunk_of.min()), int(chunk_of.max())
        if lo == hi:
            yield lo, slice(None)
            return
        order = np.argsort(chunk_of, kind="stable")
        sorted_c = chunk_of[order]
        cuts = np.flatnonzero(np.diff(sorted_c)) + 1
        for part in np.split(order, cuts):
            yield int(chunk_of[part[0]]), part

    def __getitem__(self, ids) -> np.ndarray:
        if isinstance(ids, slice):
            start, stop, step = ids.indices(self.capacity)
            ids = np.arange(start, stop, step)
        ids = np.asarray(ids, dtype=np.int64)
        flat = ids.reshape(-1)
        out = np.empty((flat.size, self.T, self.T), self.dtype)
        for c, pos in self._groups(flat // self.CHUNK):
            out[pos] = self.chunks[c][flat[pos] % self.CHUNK]
        return out.reshape(ids.shape + (self.T, self.T))

    def __setitem__(self, ids, values) -> None:
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        vals = np.broadcast_to(np.asarray(values, self.dtype), (ids.size, self.T, self.T))
        for c, pos in self._groups(ids // self.CHUNK):
            self._writable(c)[ids[pos] % self.CHUNK] = vals[pos]

    def get_flat(self, flat) -> np.ndarray:
        flat = np.asarray(flat, dtype=np.int64)
        per = self.CHUNK * self.T * self.T
        out = np.empty(flat.shape, self.dtype)
        for c, pos in self._groups(flat // per):
            out[pos] = self.chunks[c].reshape(-1)[flat[pos] % per]
        return out

    def set_flat(self, flat, values) -> None:
        flat = np.asarray(flat, dtype=np.int64)
        vals = np.broadcast_to(np.asarray(values, self.dtype), flat.shape)
        per = self.CHUNK * self.T * self.T
        for c, pos in self._groups(flat // per):
            self._writable(c).reshape(-1)[flat[pos] % per] = vals[pos]

    def add_all(self, n: int, delta) -> None:
        """Adds delta to every cell of tiles 1..n-1 (tile 0, the unknown tile, untouched)."""
        for c in range(len(self.chunks)):
            lo, hi = max(c * self.CHUNK, 1), min((c + 1) * self.CHUNK, n)
            if lo < hi:
                self._writable(c)[lo - c * self.CHUNK : hi - c * self.CHUNK] += delta


class TileQuadtree:
    """Quadtree whose leaves are T x T tiles of per-cell layers, anchored at tile (0, 0).

    Tile (ti, tj) holds the global cells [ti T, (ti + 1) T) x [tj T, (tj + 1) T). Tile id 0 and node
    id 0 are reserved: node 0 is a null node whose children are all 0, and tile 0 is a read-only
    "unknown" tile, so a lookup of an absent tile descends into the null node and yields tile 0
    without any masking. A level-l node covers 2^l x 2^l tiles; level-1 children are tile ids.
    """

    def __init__(self, tile_cells: int):
        if tile_cells < 1:
            raise ValueError(f"tile_cells must be a positive integer, got {tile_cells}")
        self.T = int(tile_cells)
        t = self.T
        self.children = np.zeros((16, 4), dtype=np.int32)
        self.n_nodes = 1  # node 0: the null node
        self.elevation = TilePool(t, np.float32, np.nan, 1)  # m
        self.variance = TilePool(t, np.float32, np.inf, 1)  # m^2
        self.cell_class = TilePool(t, np.uint8, 0, 1)  # CellClass values
        self.visited = TilePool(t, np.uint8, 0, 1)  # 1: robot centre has been close
        # m, the lowest overhead point above each cell's floor (inf: none seen); made by the
        # first map that keeps a clearance layer (mapping.min_clearance, issue 12)
        self.overhead: TilePool | None = None
        self.tile_coords = np.zeros((16, 2), dtype=np.int32)  # (ti, tj) of each tile
        self.dirty = np.zeros(16, dtype=np.uint8)  # 1: classes of the tile need recomputing
        self.n_tiles = 1  # tile 0: the unknown tile
        self.root = 0  # no root until the first tile
        self.root_level = 0
        self.root_origin = np.zeros(2, dtype=np.int64)  # tile coordinates of the root's corner

    # ---------------------------------------------------------------------------------------
    def covers(self, ti: np.ndarray, tj: np.ndarray) -> np.ndarray:
        if self.root == 0:
            return np.zeros(np.shape(ti), dtype=bool)
        n = 1 << self.root_level
        u = np.asarray(ti) - self.root_origin[0]
        v = np.asarray(tj) - self.root_origin[1]
        return (u >= 0) & (u < n) & (v >= 0) & (v < n)

    def lookup(self, ti: np.ndarray, tj: np.ndarray) -> np.ndarray:
        """Tile ids of tiles (ti, tj) (any equal shapes); 0 where the tile does not exist."""
        ti = np.asarray(ti, dtype=np.int64)
        tj = np.asarray(tj, dtype=np.int64)
        if self.root == 0:
            return np.zeros(ti.shape, dtype=np.int32)
        inside = self.covers(ti, tj)
        u = np.where(inside, ti - self.root_origin[0], 0)
        v = np.where(inside, tj - self.root_origin[1], 0)
        node = np.where(inside, self.root, 0).astype(np.int32)
        for level in range(self.root_level, 0, -1):
            bit = level - 1
            quadrant = ((u >> bit) & 1) * 2 + ((v >> bit) & 1)
            node = self.children[node, quadrant]
        return node

    def lookup_grid(self, ti0: int, tj0: int, ni: int, nj: int) -> np.ndarray:
        """(ni, nj) tile ids of the rectangle of tiles starting at (ti0, tj0): the QPTRmatrix.
        Read-only: the last rectangle's ids are kept until the tree gains a tile or a node (it
        never loses one), so the map's window, looked up at every update, costs one descent per
        change (the full mine's 109 x 109 tiles: 0.8 ms a descent)."""
        key = (int(ti0), int(tj0), int(ni), int(nj), self.n_tiles, self.n_nodes, self.root)
        got = getattr(self, "_grid", None)
        if got is not None and got[0] == key:
            return got[1]
        ti = np.arange(ti0, ti0 + ni, dtype=np.int64)[:, None]
        tj = np.arange(tj0, tj0 + nj, dtype=np.int64)[None, :]
        ti, tj = np.broadcast_arrays(ti, tj)
        ids = self.lookup(ti, tj)
        ids.flags.writeable = False
        self._grid = (key, ids)  # (a tuple: copies of the tree share it)
        return ids

    # ---------------------------------------------------------------------------------------
    def mark_dirty(self, ids: np.ndarray, ring: int = 0) -> None:
        """Flag tiles `ids` and the existing tiles within `ring` tiles of them for recomputing."""
        ids = np.unique(np.asarray(ids, dtype=np.int64).ravel())
        ids = ids[ids > 0]
        if ids.size == 0:
            return
        if ring > 0:
            c = self.tile_coords[ids].astype(np.int64)
            off = np.arange(-ring, ring + 1)
            ti = (c[:, 0, None, None] + off[None, :, None]).repeat(off.size, axis=2)
            tj = (c[:, 1, None, None] + off[None, None, :]).repeat(off.size, axis=1)
            ids = self.lookup(ti, tj).ravel()
        self.dirty[ids] = 1
        self.dirty[0] = 0

    def _new_node(self) -> int:
        self.children = _grow(self.children, self.n_nodes + 1, 0)
        self.n_nodes += 1
        return self.n_nodes - 1

    def __deepcopy__(self, memo):
        """Shares the tile pools' chunks (copy-on-write) and copies the small tables."""
        new = TileQuadtree.__new__(TileQuadtree)
        for k, v in self.__dict__.items():
            new.__dict__[k] = copy.deepcopy(v, memo) if isinstance(v, TilePool) else (
                v.copy() if isinstance(v, np.ndarray) else v)  # fmt: skip
        return new

    def _new_tile(self, ti: int, tj: int) -> int:
        n = self.n_tiles + 1
        for pool in self.pools():
            pool.ensure(n)
        self.tile_coords = _grow(self.tile_coords, n, 0)
        self.dirty = _grow(self.dirty, n, 0)
        self.tile_coords[self.n_tiles] = (ti, tj)
        self.dirty[self.n_tiles] = 1
        self.n_tiles = n
        return n - 1

    def _expand_to(self, ti: int, tj: int) -> None:
        """Add new roots, the old root becoming a child, until tile (ti, tj) is covered (4.3.6)."""
        if self.root == 0:
            self.root = self._new_node()
            self.root_level = 1
            self.root_origin = np.array([ti - (ti & 1), tj - (tj & 1)], dtype=np.int64)
        while not self.covers(np.array(ti), np.array(tj)):
            n = 1 << self.root_level
            qi = 1 if ti < self.root_origin[0] else 0  # the old root sits on the far side
            qj = 1 if tj < self.root_origin[1] else 0
            new_root = self._new_node()
            self.children[new_root, qi * 2 + qj] = self.root
            self.root = new_root
            self.root_origin = self.root_origin - n * np.array([qi, qj], dtype=np.int64)
            self.root_level += 1

    def ensure_tiles(self, ti: np.ndarray, tj: np.ndarray) -> np.ndarray:
        """Tile ids of tiles (ti, tj) (1-D), allocating the missing ones (unknown cells)."""
        ti = np.asarray(ti, dtype=np.int64).ravel()
        tj = np.asarray(tj, dtype=np.int64).ravel()
        if ti.size == 0:
            return np.zeros(0, dtype=np.int32)
        ids = self.lookup(ti, tj)
        missing = np.flatnonzero(ids == 0)
        if missing.size:
            self._expand_to(int(ti[missing].min()), int(tj[missing].min()))
            self._expand_to(int(ti[missing].max()), int(tj[missing].max()))
            for k in missing:  # new tiles are few per cloud; each costs one descent
                ids[k] = self._insert_tile(int(ti[k]), int(tj[k]))
        return ids

    def _insert_tile(self, ti: int, tj: int) -> int:
        u = ti - int(self.root_origin[0])
        v = tj - int(self.root_origin[1])
        node = self.root
        for level in range(self.root_level, 1, -1):
            bit = level - 1
            q = ((u >> bit) & 1) * 2 + ((v >> bit) & 1)
            child = int(self.children[node, q])
            if child == 0:
                child = self._new_node()
                self.children[node, q] = child
            node = child
        q = (u & 1) * 2 + (v & 1)
        tile = int(self.children[node, q])
        if tile == 0:  # the same tile may appear twice in one request
            tile = self._new_tile(ti, tj)
            self.children[node, q] = tile
        return tile

    # ---------------------------------------------------------------------------------------
    def pools(self) -> tuple[TilePool, ...]:
        base = (self.elevation, self.variance, self.cell_class, self.visited)
        return base if self.overhead is None else (*base, self.overhead)

    def ensure_overhead(self) -> TilePool:
        """The overhead layer, made (all inf) on first use."""
        if self.overhead is None:
            self.overhead = TilePool(self.T, np.float32, np.inf, self.elevation.capacity)
        return self.overhead

    def memory_bytes(self) -> int:
        """Bytes held by the node table, the tile tables and pools (allocated capacity)."""
        tables = self.children.nbytes + self.tile_coords.nbytes + self.dirty.nbytes
        return int(tables + sum(p.nbytes for p in self.pools()))

    def shrink_to_fit(self) -> None:
        """Drop the spare capacity of the tables and pools (pools keep whole chunks)."""
        self.children = self.children[: self.n_nodes].copy()
        for name in ("tile_coords", "dirty"):
            setattr(self, name, getattr(self, name)[: self.n_tiles].copy())
        for pool in self.pools():
            pool.trim(self.n_tiles)
