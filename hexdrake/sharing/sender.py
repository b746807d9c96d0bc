"""The robot's side of map sharing: which tiles of the shared window changed since they were
last sent (tile diffing on the quantised values), what the token bucket lets out now (nearest
tiles first, the rest waits), sequence numbers, and the resend of the tiles of updates a
receiver missed (issue 13; the thesis sends the changed parts of the local map, 4.3)."""

import copy
from collections import OrderedDict

import numpy as np

from hexdrake.messages.hexdrake_lcm import map_update_t
from hexdrake.sharing.bucket import TokenBucket
from hexdrake.sharing.params import SharingParams
from hexdrake.sharing.tiles import QuantizedTiles, changed_tiles, pack, quantize, window_tiles

HEADER_BYTES = 110  # a map update with no tile and no waypoint, encoded (test_sharing checks it)
TILE_OVERHEAD_BYTES = 12  # tile_i, tile_j, base
MAX_WAYPOINTS = 512  # waypoints sent (the nearest); more are left out


class MapSender:
    """update(map, p_W, now) -> the next map_update_t (or None when the bucket is empty).
    `map` is read through read_tiles(ti0, tj0, ni, nj), `waypoints` and `time`
    (hexdrake.mapping.ElevationMap)."""

    def __init__(self, params: SharingParams, resolution: float, tile_cells: int):
        self.params = params.validate()
        self.resolution = float(resolution)
        self.T = int(tile_cells)
        self.bucket = TokenBucket(params.rate_bytes_s, params.burst_bytes)
        self.seq = 0  # of the next update
        self.epoch = 0
        self._sent: dict[tuple[int, int], tuple] = {}  # tile -> (height, cell, var) as sent
        self._forced: set[tuple[int, int]] = set()  # resend these whether changed or not
        self._refresh = False  # force every known tile of the window at the next update
        self._history: OrderedDict[int, tuple] = OrderedDict()  # seq -> tiles it carried
        self._waypoints_sent: np.ndarray | None = None
        self._bytes_per_tile = 160.0  # compressed, running estimate
        self.pending = 0  # tiles waiting for the bucket after the last update

    def __deepcopy__(self, memo):
        # State of a Drake Context (the team's comms system), deep-copied at every update: the
        # sent tiles' arrays are never written into once stored (a resend replaces the entry),
        # so a copy shares them and copies only the containers (a full deepcopy of a mission's
        # tiles made a team run on the full corridor ten times slower than one robot's run)
        new = copy.copy(self)
        new.bucket = copy.copy(self.bucket)
        new._sent = dict(self._sent)
        new._forced = set(self._forced)
        new._history = OrderedDict(self._history)
        return new

    # -- requests from receivers ---------------------------------------------------------------
    def new_epoch(self) -> None:
        """The map was cleared: receivers drop theirs at the next update (its epoch)."""
        self.epoch += 1
        self._sent.clear()
        self._forced.clear()
        self._history.clear()
        self._waypoints_sent = None

    def request_refresh(self) -> None:
        """A receiver joined (or asks for everything): resend every known tile of the window."""
        self._refresh = True
        self._waypoints_sent = None

    def request_resend(self, seqs) -> int:
        """A receiver missed the updates `seqs`: their tiles go out again (as they are now).
        Updates no longer remembered ask for a full refresh. Returns the tiles queued."""
        n = 0
        for s in seqs:
            tiles = self._history.get(int(s))
            if tiles is None:
                if 0 <= int(s) < self.seq:
                    self.request_refresh()
                continue
            self._forced.update(tiles)
            n += len(tiles)
        self._waypoints_sent = None
        return n

    # -- one update -----------------------------------------------------------------------------
    def update(self, m, p_W, now: float) -> map_update_t | None:
        prm = self.params
        window = window_tiles(p_W, self.resolution, self.T, prm.window_m)
        coords, elev, var, cls, vis = m.read_tiles(*window)
        q = quantize(coords, elev, var, cls, vis, prm.height_step_m)
        keys = [(int(i), int(j)) for i, j in q.coords]
        full = self._refresh
        if full:  # every known tile of the window, over as many updates as the bucket needs
            self._forced.update(keys)
            self._refresh = False
        cand = self._candidates(q, keys)
        idx = np.flatnonzero(cand)
        if len(idx):  # nearest first: what the robot is about to walk on
            tile_m = self.T * self.resolution
            c = (q.coords[idx] + 0.5) * tile_m
            d = np.hypot(c[:, 0] - p_W[0], c[:, 1] - p_W[1])
            idx = idx[np.argsort(d, kind="stable")]
        wps = np.asarray(m.waypoints, dtype=float).reshape(-1, 2)
        if len(wps) > MAX_WAYPOINTS:
            wps = wps[np.argsort(np.hypot(*(wps - np.asarray(p_W[:2])).T))[:MAX_WAYPOINTS]]
        send_wps = self._waypoints_sent is None or not np.array_equal(self._waypoints_sent, wps)
        budget = self.bucket.available(now)
        fixed = HEADER_BYTES + (8 * len(wps) if send_wps else 0)
        if budget < fixed and send_wps:
            send_wps, fixed = False, HEADER_BYTES
        if budget < fixed:
            self.pending = len(idx)
            return None
        n = int(min(len(idx), (budget - fixed) // (TILE_OVERHEAD_BYTES + self._bytes_per_tile)))
        msg = None
        for _ in range(8):
            msg = self._message(q.take(idx[:n]), window, m, wps if send_wps else None, now)
            msg.full = full
            size = len(msg.encode())
            if size <= budget or n == 0:
                break
            n = int(n * (budget - fixed) / max(size - fixed, 1) * 0.9)
        if size > budget:  # even the header does not fit (cannot happen: fixed <= budget)
            self.pending = len(idx)
            return None
        if n:
            self._bytes_per_tile = 0.7 * self._bytes_per_tile + 0.3 * msg.data_size / n
        self.bucket.consume(size, now)
        sent_keys = tuple(keys[k] for k in idx[:n])
        for k in idx[:n]:
            # copies: a view would keep the whole update's arrays alive
            self._sent[keys[k]] = (q.height[k].copy(), q.cell[k].copy(), q.var[k].copy())
        self._forced.difference_update(sent_keys)
        if send_wps:
            self._waypoints_sent = wps
        self._history[msg.seq] = sent_keys
        while len(self._history) > prm.history:
            self._history.popitem(last=False)
        self.seq += 1
        self.pending = len(idx) - n
        return msg

    def _candidates(self, q: QuantizedTiles, keys) -> np.ndarray:
        """(K,) bool: tiles never sent, changed since sent, or asked for again."""
        K = len(keys)
        cand = np.zeros(K, dtype=bool)
        have = np.zeros(K, dtype=bool)
        T = self.T
        old_h = np.zeros((K, T, T), np.int64)
        old_c = np.zeros((K, T, T), np.uint8)
        old_v = np.zeros((K, T, T), np.uint8)
        for k, key in enumerate(keys):
            s = self._sent.get(key)
            if s is None:
                cand[k] = True
                continue
            have[k] = True
            old_h[k], old_c[k], old_v[k] = s
            if key in self._forced:
                cand[k] = True
        if have.any():
            old = QuantizedTiles(q.coords[have], old_h[have], old_c[have], old_v[have])
            cand[have] |= changed_tiles(q.take(have), old, self.params.variance_tolerance)
        return cand

    def _message(self, q: QuantizedTiles, window, m, wps, now: float) -> map_update_t:
        msg = map_update_t()
        msg.utime = int(round(now * 1e6))
        msg.seq = self.seq
        msg.epoch = self.epoch
        msg.full = False
        msg.resolution = self.resolution
        msg.tile_cells = self.T
        msg.height_step = self.params.height_step_m
        msg.window = list(window)
        msg.map_time = float(getattr(m, "time", now))
        base, data = pack(q)
        msg.n_tiles = len(q)
        msg.tile_i = [int(c) for c in q.coords[:, 0]]
        msg.tile_j = [int(c) for c in q.coords[:, 1]]
        msg.base = [int(b) for b in np.clip(base, -(2**31), 2**31 - 1)]
        msg.has_waypoints = wps is not None
        w = np.zeros((0, 2)) if wps is None else wps
        msg.n_waypoints = len(w)
        msg.waypoints = [[float(a), float(b)] for a, b in w]
        msg.data_size = len(data)
        msg.data = data
        return msg
