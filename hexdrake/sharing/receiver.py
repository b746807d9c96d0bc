"""The receiving side of map sharing (an operator station, another robot): its own map built only
from map updates, whatever order they come in. Duplicates are dropped, a tile never goes back to
an older update's content, a newer epoch (the robot cleared its map) drops the map, and missing
sequence numbers are asked for again (RESEND) after a short wait for reordering, until the
robot acknowledges the request; a receiver that joins late asks for a full refresh."""

import copy
from dataclasses import dataclass, field

import numpy as np

from hexdrake.mapping.elevation_map import ElevationMap
from hexdrake.mapping.params import MapParams
from hexdrake.messages.codec import MessageError
from hexdrake.messages.hexdrake_lcm import map_update_t
from hexdrake.sharing.params import SharingParams
from hexdrake.sharing.tiles import VAR_UNKNOWN, QuantizedTiles, dequantize, unpack


@dataclass
class ReceiverStats:
    applied: int = 0  # map updates applied
    duplicates: int = 0
    stale: int = 0  # of an older epoch
    tiles: int = 0  # tiles written
    tiles_older: int = 0  # tiles skipped: a newer update had written them already
    clears: int = 0  # epochs started (the robot's map was cleared)
    resends_asked: int = 0  # RESEND requests made (each may name several updates)
    refreshes_asked: int = 0
    rejected: list = field(default_factory=list)  # reasons, most recent last (at most 50)


class MapReceiver:
    def __init__(self, params: SharingParams | None = None):
        self.params = (params or SharingParams()).validate()
        self.epoch = -1
        self.resolution: float | None = None
        self.T: int | None = None
        self.height_step: float | None = None
        self.map_time = 0.0
        self.window: tuple | None = None  # the last update's window (ti0, tj0, ni, nj)
        self.waypoints = np.zeros((0, 2))
        self._tiles: dict[tuple[int, int], tuple] = {}  # tile -> (seq, height, cell, var)
        self.highest = -1  # highest seq received
        self._seen: set[int] = set()
        self.missing: dict[int, float] = {}  # seq -> when it was found missing
        self._asked: dict[int, float] = {}  # seq -> when a RESEND for it was last sent
        self.need_refresh = True  # until a refresh was acknowledged
        self._refresh_asked = -np.inf
        self.stats = ReceiverStats()

    def __deepcopy__(self, memo):
        # as MapSender's: the received tiles' arrays are replaced, never written into
        new = copy.copy(self)
        new._tiles = dict(self._tiles)
        new._seen = set(self._seen)
        new.missing = dict(self.missing)
        new._asked = dict(self._asked)
        new.stats = copy.deepcopy(self.stats, memo)
        return new

    # -- input ---------------------------------------------------------------------------------
    def apply(self, msg: map_update_t, now: float) -> str:
        """Applies one (checked) map update; returns what happened: "applied", "duplicate",
        "stale epoch". MessageError when its tiles cannot be read (nothing is applied then)."""
        if msg.epoch < self.epoch:
            self.stats.stale += 1
            return "stale epoch"
        if msg.seq in self._seen:
            self.stats.duplicates += 1
            return "duplicate"
        q = unpack(np.c_[msg.tile_i, msg.tile_j], msg.base, msg.data, msg.tile_cells)
        lattice = (msg.resolution, msg.tile_cells, msg.height_step)
        if msg.epoch > self.epoch or lattice != (self.resolution, self.T, self.height_step):
            if self.epoch >= 0:
                self.stats.clears += 1
            self._tiles.clear()
            self.waypoints = np.zeros((0, 2))
            self.epoch = msg.epoch
            self.resolution, self.T, self.height_step = lattice
        self._note_seq(msg.seq, now)
        for k in range(len(q)):
            key = (int(q.coords[k, 0]), int(q.coords[k, 1]))
            old = self._tiles.get(key)
            if old is not None and old[0] > msg.seq:
                self.stats.tiles_older += 1
                continue
            # copies: a view would keep the whole message's arrays alive
            self._tiles[key] = (msg.seq, q.height[k].copy(), q.cell[k].copy(), q.var[k].copy())
            self.stats.tiles += 1
        if msg.has_waypoints:
            self.waypoints = np.asarray(msg.waypoints, dtype=float).reshape(-1, 2)
        self.map_time = max(self.map_time, msg.map_time)
        self.window = tuple(msg.window)
        self.stats.applied += 1
        return "applied"

    def note_status(self, map_epoch: int, map_seq: int, now: float) -> None:
        """What a status message says of the map stream: a newer epoch clears the map, and
        updates up to map_seq not received are missing (a lost last update shows here)."""
        if map_epoch > self.epoch and self.epoch >= 0:
            self.stats.clears += 1
            self._tiles.clear()
            self.waypoints = np.zeros((0, 2))
            self.epoch = map_epoch
        if self.highest >= 0:
            for s in range(self.highest + 1, int(map_seq) + 1):
                if s not in self._seen:
                    self.missing.setdefault(s, now)

    def reject(self, reason: str) -> None:
        self.stats.rejected = [*self.stats.rejected[-49:], reason]

    def _note_seq(self, seq: int, now: float) -> None:
        if self.highest >= 0:
            for s in range(self.highest + 1, seq):
                if s not in self._seen:
                    self.missing.setdefault(s, now)
        self.highest = max(self.highest, seq)
        self._seen.add(seq)
        self.missing.pop(seq, None)
        self._asked.pop(seq, None)
        floor = self.highest - 8 * self.params.history
        if len(self._seen) > 16 * self.params.history:
            self._seen = {s for s in self._seen if s > floor}

    # -- requests to the robot -----------------------------------------------------------------
    def requests(self, now: float) -> tuple[list[int], bool]:
        """(seqs to ask a RESEND for, whether to ask a REFRESH) at time now; each is asked again
        after resend_timeout_s until answered (resend_answered / refresh_answered)."""
        prm = self.params
        refresh = self.need_refresh and now - self._refresh_asked >= prm.resend_timeout_s
        if refresh:
            self._refresh_asked = now
            self.stats.refreshes_asked += 1
        due = [
            s
            for s, t in sorted(self.missing.items())
            if now - t >= prm.gap_wait_s
            and now - self._asked.get(s, -np.inf) >= prm.resend_timeout_s
        ]
        if len(due) > prm.history // 2:  # the robot no longer has most of them
            due = []
            if not refresh and now - self._refresh_asked >= prm.resend_timeout_s:
                self.need_refresh = refresh = True
                self._refresh_asked = now
                self.stats.refreshes_asked += 1
        for s in due:
            self._asked[s] = now
        if due:
            self.stats.resends_asked += 1
        return due, refresh

    def resend_answered(self, seqs) -> None:
        """The robot acknowledged a RESEND of `seqs`: their tiles come in later updates."""
        for s in seqs:
            self.missing.pop(int(s), None)
            self._asked.pop(int(s), None)

    def refresh_answered(self) -> None:
        self.need_refresh = False
        self.missing.clear()
        self._asked.clear()

    # -- the map -------------------------------------------------------------------------------
    @property
    def tile_count(self) -> int:
        return len(self._tiles)

    def quantized(self, keys=None) -> QuantizedTiles:
        """The tiles held (or those of `keys` held), quantised, in sorted tile order."""
        T = self.T or 1
        keys = sorted(self._tiles if keys is None else (k for k in keys if k in self._tiles))
        if not keys:
            z = np.zeros((0, T, T))
            return QuantizedTiles(np.zeros((0, 2), np.int64), z.astype(np.int64),
                                  z.astype(np.uint8), z.astype(np.uint8))  # fmt: skip
        rows = [self._tiles[k] for k in keys]
        return QuantizedTiles(
            np.array(keys, dtype=np.int64),
            np.stack([r[1] for r in rows]),
            np.stack([r[2] for r in rows]),
            np.stack([r[3] for r in rows]),
        )

    def known_cells(self) -> int:
        return int(sum(int(np.count_nonzero(t[3] != VAR_UNKNOWN)) for t in self._tiles.values()))

    def explored_area_m2(self) -> float:
        if self.resolution is None:
            return 0.0
        return self.known_cells() * self.resolution**2

    def to_map(self, params: MapParams | None = None) -> ElevationMap:
        """An ElevationMap holding the received tiles (classes as sent), for saving (map.npz)
        and the map's pictures; params default to the received lattice."""
        if params is None:
            params = MapParams()
            if self.resolution is not None:
                params.resolution, params.tile_cells = self.resolution, self.T
        m = ElevationMap(params)
        q = self.quantized()
        if len(q):
            if (params.resolution, params.tile_cells) != (self.resolution, self.T):
                raise ValueError("to_map: params must have the received resolution and tile size")
            elev, var, cls, vis = dequantize(q, self.height_step)
            m.write_tiles(q.coords, elev, var, cls, vis)
        m.set_waypoints(self.waypoints)
        m.time = self.map_time
        return m


def update_points(msg: map_update_t) -> tuple[np.ndarray, np.ndarray]:
    """A map update as a point cloud, the thesis's form: (N, 3) world points at the centres of
    its known cells and their height variances (N,), for ElevationMap.insert_fused of another
    map instance (merging maps from several sources)."""
    T = msg.tile_cells
    q = unpack(np.c_[msg.tile_i, msg.tile_j], msg.base, msg.data, T)
    if len(q) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    elev, var, _, _ = dequantize(q, msg.height_step)
    known = np.isfinite(elev)
    k, a, b = np.nonzero(known)
    i = q.coords[k, 0] * T + a
    j = q.coords[k, 1] * T + b
    res = msg.resolution
    pts = np.stack([(i + 0.5) * res, (j + 0.5) * res, elev[k, a, b].astype(float)], axis=1)
    return pts, var[k, a, b].astype(float)


__all__ = ["MapReceiver", "MessageError", "ReceiverStats", "update_points"]
