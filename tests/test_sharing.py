"""Map sharing's pure parts on hand-built cases: quantisation, tile packing, tile diffing, the
token bucket's bound, sequence numbers with drops, duplicates and reordering, resends, a late
joiner's refresh, clearing, and a map update inserted as a point cloud into another map."""

import math

import numpy as np
import pytest

from hexdrake.mapping import MapParams
from hexdrake.mapping.elevation_map import ElevationMap
from hexdrake.messages import MessageError, decode, map_update_t
from hexdrake.sharing import MapReceiver, MapSender, SharingParams, TokenBucket, update_points
from hexdrake.sharing.sender import HEADER_BYTES
from hexdrake.sharing.tiles import (
    VAR_UNKNOWN,
    changed_tiles,
    dequantize,
    pack,
    quantize,
    unpack,
    window_tiles,
)

RES = 0.15


def surface_map(extent=3.0, slope=0.1, seed=0, params=None, rough=0.0) -> ElevationMap:
    """A map of the plane z = slope x (+ noise of sigma `rough`) over [-extent, extent]^2,
    processed around the origin."""
    m = ElevationMap(params or MapParams(resolution=RES))
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-extent, extent, (40000, 2))
    z = slope * xy[:, 0] + rng.normal(0.0, rough, len(xy)) if rough else slope * xy[:, 0]
    m.insert(np.c_[xy, z], [0.0, 0.0, 0.5])
    m.process([0.0, 0.0])
    return m


def agree(station: MapReceiver, robot: ElevationMap, window) -> bool:
    """Every known tile of the robot's window is at the station with the same quantised heights
    and cell bytes."""
    coords, e, v, c, vis = robot.read_tiles(*window)
    q = quantize(coords, e, v, c, vis, 0.005)
    s = station.quantized([tuple(k) for k in coords.tolist()])
    if len(s) != len(q):
        return False
    order = np.lexsort((q.coords[:, 1], q.coords[:, 0]))
    q = q.take(order)
    known = q.var != VAR_UNKNOWN
    return bool(
        np.array_equal(s.coords, q.coords)
        and np.array_equal(s.var != VAR_UNKNOWN, known)
        and np.array_equal(s.height[known], q.height[known])
        and np.array_equal(s.cell, q.cell)
    )


@pytest.mark.timeout(30)
def test_quantization_of_hand_picked_cells():
    T = 2
    elev = np.array([[[0.1234, -0.0026], [np.nan, 100.0]]], np.float32)
    var = np.array([[[2.0**-10, 1e-4], [np.inf, 2.0**-30 / 4]]], np.float32)
    cls = np.array([[[1, 2], [0, 4]]], np.uint8)
    vis = np.array([[[1, 0], [0, 1]]], np.uint8)
    q = quantize([[3, -4]], elev, var, cls, vis, 0.005)
    assert q.height[0].tolist() == [[25, -1], [0, 20000]]  # round(z / 5 mm)
    assert q.var[0, 0, 0] == (-10 + 30) * 8 and q.var[0, 1, 0] == VAR_UNKNOWN
    assert q.var[0, 1, 1] == 0  # below 2^-30: clipped to the smallest code
    assert q.cell[0].tolist() == [[0x81, 2], [0, 0x84]]
    e2, v2, c2, vis2 = dequantize(q, 0.005)
    assert np.isnan(e2[0, 1, 0]) and np.isinf(v2[0, 1, 0])
    known = np.isfinite(elev)
    assert np.max(np.abs(e2[known] - elev[known])) <= 0.0025 + 1e-6
    assert v2[0, 0, 0] == 2.0**-10  # a code is an exact power of 2^(1/8)
    assert abs(math.log2(v2[0, 0, 1] / 1e-4)) <= 1 / 16 + 1e-9  # half a code at most
    assert np.array_equal(c2, cls) and np.array_equal(vis2, vis)
    base, data = pack(q)
    assert base.tolist() == [-1]  # the tile's lowest known height
    back = unpack(q.coords, base, data, T)
    assert np.array_equal(back.height, q.height) and np.array_equal(back.var, q.var)
    assert np.array_equal(back.cell, q.cell)


@pytest.mark.timeout(30)
def test_unpack_refuses_payloads_that_do_not_hold_the_tiles():
    m = surface_map(extent=1.0)
    q = quantize(*m.read_tiles(-2, -2, 4, 4), 0.005)
    base, data = pack(q)
    with pytest.raises(MessageError, match="need"):
        unpack(q.coords[:-1], base[:-1], data, 8)  # one tile more than declared
    with pytest.raises(MessageError, match="not zlib|need"):
        unpack(q.coords, base, data[: len(data) // 2], 8)
    with pytest.raises(MessageError, match="not zlib"):
        unpack(q.coords, base, b"nonsense", 8)
    import zlib

    raw = bytearray(zlib.decompress(data))
    raw[2 * 64] = 7  # a cell byte with class 7
    with pytest.raises(MessageError, match="CellClass"):
        unpack(q.coords, base, zlib.compress(bytes(raw)), 8)


@pytest.mark.timeout(30)
def test_tile_diffing_on_hand_made_changes():
    coords = [[0, 0]] * 5
    e = np.zeros((5, 2, 2), np.float32)
    v = np.full((5, 2, 2), 2.0**-10, np.float32)
    c = np.ones((5, 2, 2), np.uint8)
    old = quantize(coords, e, v, c, np.zeros_like(c), 0.005)
    e2, v2, c2 = e.copy(), v.copy(), c.copy()
    e2[0, 0, 0] = 0.005  # one height step
    e2[1, 0, 0] = 0.002  # rounds to the same step
    v2[2, 1, 1] = 2.0 ** (-10 + 3 / 8)  # 3 codes: under the tolerance of 4
    v2[3, 1, 1] = 2.0 ** (-10 + 4 / 8)  # 4 codes
    c2[4, 0, 1] = 2  # a class
    new = quantize(coords, e2, v2, c2, np.zeros_like(c), 0.005)
    assert changed_tiles(new, old, 4).tolist() == [True, False, False, True, True]
    e3 = e.copy()
    e3[1, 0, 0] = np.nan  # a known cell becoming unknown (a cleared tile)
    v3 = v.copy()
    v3[1, 0, 0] = np.inf
    assert changed_tiles(quantize(coords, e3, v3, c, 0 * c, 0.005), old, 4).tolist() == [
        False, True, False, False, False
    ]  # fmt: skip


@pytest.mark.timeout(30)
def test_token_bucket_bounds_every_window():
    b = TokenBucket(rate=1000.0, burst=300.0)
    b.consume(300, 0.0)
    assert b.available(0.0) == 0
    assert b.available(0.1) == pytest.approx(100.0)
    with pytest.raises(ValueError, match="available"):
        b.consume(150, 0.1)
    assert b.available(10.0) == 300.0  # never more than the burst
    # a greedy sender at random times: any 1 s holds at most burst + rate
    b = TokenBucket(rate=1000.0, burst=300.0)
    rng = np.random.default_rng(1)
    sent = []
    for t in np.sort(rng.uniform(0, 20, 400)):
        n = b.available(t)
        if n >= 1:
            b.consume(n, t)
            sent.append((t, n))
    t, n = np.array(sent).T
    worst = max(n[(t >= s) & (t < s + 1)].sum() for s in t)
    assert worst <= 1300 + 1e-6
    assert n.sum() <= 300 + 1000 * 20 + 1e-6


@pytest.mark.timeout(60)
def test_a_burst_goes_out_within_the_bucket_and_nearest_first():
    m = surface_map(extent=5.0, rough=0.03)
    prm = SharingParams(rate_bytes_s=800, burst_bytes=600)
    s, r = MapSender(prm, RES, 8), MapReceiver(prm)
    window = window_tiles([0, 0], RES, 8, prm.window_m)
    sizes, t, first = [], 0.0, None
    while t < 60:
        msg = s.update(m, np.zeros(2), t)
        if msg is not None:
            b = msg.encode()
            sizes.append((t, len(b)))
            if first is None and msg.n_tiles:
                first = msg
            r.apply(decode("map", b), t)
        if s.pending == 0 and agree(r, m, window):
            break
        t += 0.25
    assert agree(r, m, window) and s.pending == 0
    assert len(sizes) > 5  # it took several updates
    tt, nn = np.array(sizes).T
    assert nn.max() <= prm.burst_bytes
    assert max(nn[(tt >= a) & (tt < a + 1)].sum() for a in tt) <= prm.burst_bytes + prm.rate_bytes_s
    # the first update carries the tiles around the robot
    tile_m = 8 * RES
    d = np.hypot((np.array(first.tile_i) + 0.5) * tile_m, (np.array(first.tile_j) + 0.5) * tile_m)
    assert d.max() < 3.0
    assert HEADER_BYTES >= len(map_update_t().encode())


def _stream(events, rng, drop, dup, reorder):
    """Lossy delivery of (t, bytes): dropped, duplicated or delayed by up to 2 s."""
    out = []
    for t, b in events:
        if rng.random() < drop:
            continue
        delay = rng.uniform(0, 2.0) if rng.random() < reorder else 0.0
        out.append((t + delay, b))
        if rng.random() < dup:
            out.append((t + rng.uniform(0, 1.0), b))
    return out


@pytest.mark.timeout(120)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_drops_duplicates_and_reordering_converge(seed):
    """A robot mapping a growing area; updates dropped (20 %), duplicated and reordered; the
    station's requests go back over a lossy link too. After the last loss the maps agree."""
    rng = np.random.default_rng(seed)
    prm = SharingParams(burst_bytes=6000)
    m = ElevationMap(MapParams(resolution=RES))
    s, r = MapSender(prm, RES, 8), MapReceiver(prm)
    in_flight, requests = [], []
    next_cmd = 0
    pending_acks = {}
    t, dt = 0.0, 0.2
    last_loss_t = 30.0  # losses stop here
    p = np.zeros(2)
    while t < 60.0:
        lossy = t < last_loss_t
        if t < 20:  # the robot walks and maps
            p = np.array([0.15 * t, 0.05 * t])
            xy = p + rng.uniform(-2.5, 2.5, (3000, 2))
            m.insert(np.c_[xy, 0.2 * np.sin(xy[:, 0])], [p[0], p[1], 0.5])
            m.process(p, time=t)
        if int(round(t / dt)) % 5 == 0:  # a map update every second
            msg = s.update(m, p, t)
            if msg is not None:
                in_flight += _stream([(t, msg.encode())], rng, 0.2 * lossy, 0.1, 0.2 * lossy)
        due = [x for x in in_flight if x[0] <= t]
        in_flight = [x for x in in_flight if x[0] > t]
        for _, b in sorted(due, key=lambda x: x[0]):
            r.apply(decode("map", b), t)
        seqs, refresh = r.requests(t)
        for kind, arg in ([("resend", seqs)] if seqs else []) + (
            [("refresh", None)] if refresh else []
        ):
            next_cmd += 1
            if not (lossy and rng.random() < 0.2):  # the request itself may be lost
                requests.append((next_cmd, kind, arg))
        for cid, kind, arg in requests:  # the robot acts and acknowledges
            if kind == "resend":
                s.request_resend(arg)
            else:
                s.request_refresh()
            if not (lossy and rng.random() < 0.2):
                pending_acks[cid] = (kind, arg)
        requests = []
        for _cid, (kind, arg) in pending_acks.items():
            r.resend_answered(arg) if kind == "resend" else r.refresh_answered()
        pending_acks = {}
        t = round(t + dt, 6)
    window = window_tiles(p, RES, 8, prm.window_m)
    assert r.stats.duplicates > 0 and r.stats.resends_asked > 0
    assert agree(r, m, window)
    assert not r.missing


@pytest.mark.timeout(60)
def test_late_joiner_gets_a_full_refresh_and_a_clear_empties_it():
    m = surface_map()
    prm = SharingParams()
    s = MapSender(prm, RES, 8)
    for k in range(5):
        s.update(m, np.zeros(2), float(k))  # nobody listening yet
    r = MapReceiver(prm)
    window = window_tiles([0, 0], RES, 8, prm.window_m)
    t = 5.0
    msg = s.update(m, np.zeros(2), t)  # nothing changed: an empty update
    r.apply(decode("map", msg.encode()), t)
    assert msg.n_tiles == 0 and not agree(r, m, window)
    seqs, refresh = r.requests(t)
    assert refresh and seqs == []
    s.request_refresh()
    r.refresh_answered()
    for k in range(1, 10):
        msg = s.update(m, np.zeros(2), t + k)
        r.apply(decode("map", msg.encode()), t + k)
    assert agree(r, m, window) and r.known_cells() > 1000
    # clear: a new empty map, a new epoch
    s.new_epoch()
    m2 = ElevationMap(MapParams(resolution=RES))
    msg = s.update(m2, np.zeros(2), t + 11)
    assert msg.epoch == 1
    assert r.apply(decode("map", msg.encode()), t + 11) == "applied"
    assert r.known_cells() == 0 and r.stats.clears == 1
    # an update of the old epoch arriving late is dropped
    old = map_update_t()
    old.seq, old.epoch, old.resolution, old.tile_cells, old.height_step = 99, 0, RES, 8, 0.005
    assert r.apply(decode("map", old.encode()), t + 12) == "stale epoch"


@pytest.mark.timeout(60)
def test_resend_of_a_forgotten_update_asks_a_refresh():
    m = surface_map()
    s = MapSender(SharingParams(history=2), RES, 8)
    for k in range(4):
        s.update(m, np.zeros(2), float(k))
    assert s.request_resend([0]) == 0 and s._refresh  # seq 0 is no longer remembered
    assert s.request_resend([3]) == 0  # an update that carried no tile


@pytest.mark.timeout(60)
def test_station_map_saves_and_equals_the_robots(tmp_path):
    m = surface_map()
    s, r = MapSender(SharingParams(burst_bytes=60000, rate_bytes_s=60000), RES, 8), MapReceiver()
    for k in range(3):
        msg = s.update(m, np.zeros(2), float(k))
        r.apply(decode("map", msg.encode()), float(k))
    station = r.to_map()
    station.save(tmp_path / "station.npz")
    back = ElevationMap.load(tmp_path / "station.npz")
    a = m.dense(*m.known_bounds())
    b = back.dense(*m.known_bounds())
    assert np.array_equal(np.isfinite(a.elevation), np.isfinite(b.elevation))
    assert np.nanmax(np.abs(a.elevation - b.elevation)) <= 0.0025 + 1e-6
    assert np.array_equal(a.cell_class, b.cell_class)
    assert np.allclose(back.waypoints, m.waypoints, atol=1e-6)


@pytest.mark.timeout(60)
def test_update_inserted_as_a_point_cloud_into_another_map():
    m = surface_map(extent=2.0, slope=0.2)
    msg = MapSender(SharingParams(burst_bytes=60000), RES, 8).update(m, np.zeros(2), 0.0)
    pts, var = update_points(decode("map", msg.encode()))
    assert len(pts) == np.count_nonzero(np.isfinite(m.dense_all().elevation))
    assert np.all(var > 0)
    # the points are the cells' centres on the plane z = 0.2 x (within quantisation + fusion)
    assert np.max(np.abs(pts[:, 2] - 0.2 * pts[:, 0])) < 0.02
    other = ElevationMap(MapParams(resolution=RES))
    assert other.insert_fused(pts, var) == len(pts)
    a, b = m.dense_all(), other.dense(*m.known_bounds())
    assert np.nanmax(np.abs(a.elevation - b.elevation)) <= 0.0025 + 1e-6


@pytest.mark.timeout(30)
def test_receiver_rejects_a_corrupt_update_and_keeps_its_map():
    m = surface_map(extent=1.0)
    s, r = MapSender(SharingParams(), RES, 8), MapReceiver()
    msg = s.update(m, np.zeros(2), 0.0)
    r.apply(decode("map", msg.encode()), 0.0)
    before = r.known_cells()
    msg2 = s.update(m, np.zeros(2), 1.0)
    msg2.n_tiles, msg2.tile_i, msg2.tile_j, msg2.base = 1, [0], [0], [0]
    msg2.data = b"\x78\x9c garbage"
    msg2.data_size = len(msg2.data)
    with pytest.raises(MessageError):
        r.apply(decode("map", msg2.encode()), 1.0)
    msg2.tile_i = [10_000]
    with pytest.raises(MessageError, match="outside the window"):
        decode("map", msg2.encode())
    assert r.known_cells() == before


@pytest.mark.timeout(60)
def test_copies_of_a_sender_and_a_receiver_are_independent():
    """Both are state of a Drake Context (the team's comms), copied at every update: a copy
    shares the stored tiles' arrays but what one copy sends or receives afterwards changes
    nothing in the other (its sequence, what it counts as sent, its map)."""
    import copy

    prm = SharingParams(burst_bytes=60000, rate_bytes_s=60000)
    s, r = MapSender(prm, RES, 8), MapReceiver(prm)
    r.apply(decode("map", s.update(surface_map(slope=0.1), np.zeros(2), 0.0).encode()), 0.0)
    s2, r2 = copy.deepcopy(s), copy.deepcopy(r)
    sent, tiles = dict(s._sent), dict(r._tiles)
    msg = s2.update(surface_map(slope=0.3), np.zeros(2), 1.0)  # every tile changed
    assert msg is not None and len(msg.tile_i) > 0
    r2.apply(decode("map", msg.encode()), 1.0)
    assert s.seq == 1 and s2.seq == 2
    assert s._sent.keys() == sent.keys() and all(s._sent[k] is sent[k] for k in sent)
    assert r.highest == 0 and r2.highest == 1
    assert all(r._tiles[k] is tiles[k] for k in tiles)
    a, b = r.to_map(), r2.to_map()
    box = a.known_bounds()
    assert np.nanmax(np.abs(a.dense(*box).elevation - b.dense(*box).elevation)) > 0.1
