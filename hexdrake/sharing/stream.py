"""The figures of `hexdrake bench sharing` (issue 13): a recorded exploration (the robot's map,
pose and path once per map update) played through MapSender and a MapReceiver over a link that
loses a fraction of the messages in both directions, answering the receiver's requests as the
robot does: bytes per simulated second, the station's map against the robot's, and how long
after the last loss the maps agree again."""

import math
from dataclasses import dataclass

import numpy as np

from hexdrake.messages import decode, path_t, pose_t, status_t
from hexdrake.sharing.params import SharingParams
from hexdrake.sharing.receiver import MapReceiver
from hexdrake.sharing.sender import MapSender
from hexdrake.sharing.tiles import VAR_UNKNOWN, quantize, window_tiles


@dataclass
class Frame:
    """The robot at one map update."""

    t: float  # s, simulated
    map: object  # ElevationMap (a copy: copy-on-write)
    p_W: np.ndarray  # (3,)
    path: np.ndarray  # (K, 2)
    mode: str = ""


def _agreement(station: MapReceiver, m, window, height_step: float):
    """(max height error m, mismatched cells, cells both know, station complete): the station
    against the robot's map m over the robot's window."""
    coords, e, v, c, vis = m.read_tiles(*window)
    q = quantize(coords, e, v, c, vis, height_step)
    s = station.quantized([tuple(k) for k in coords.tolist()])
    have = {tuple(k) for k in s.coords.tolist()}
    idx = {tuple(k): n for n, k in enumerate(s.coords.tolist())}
    err, mismatch, both, complete = 0.0, 0, 0, True
    for k, key in enumerate(map(tuple, q.coords.tolist())):
        rk = q.var[k] != VAR_UNKNOWN
        if key not in have:
            complete = complete and not rk.any()
            continue
        n = idx[key]
        sk = s.var[n] != VAR_UNKNOWN
        bk = rk & sk
        complete = complete and np.array_equal(rk, sk)
        if bk.any():
            elev_r = e[k][bk].astype(float)
            elev_s = s.height[n][bk] * height_step
            err = max(err, float(np.max(np.abs(elev_r - elev_s))))
            mismatch += int(np.count_nonzero((q.cell[k] != s.cell[n])[bk]))
            both += int(bk.sum())
    return err, mismatch, both, complete


def _agrees(station, m, window, height_step) -> bool:
    err, mismatch, _, complete = _agreement(station, m, window, height_step)
    return complete and mismatch == 0 and err <= height_step / 2 + 1e-6


def other_bytes(frame: Frame, params: SharingParams, dt: float) -> int:
    """Bytes of pose (every pose_period_s), path and status (every status_period_s) over dt."""
    p = pose_t()
    p.quaternion = [1.0, 0.0, 0.0, 0.0]
    path = path_t()
    path.n_points = len(frame.path)
    path.points = [[float(a), float(b)] for a, b in frame.path]
    st = status_t()
    st.mode, st.event = frame.mode, "periodic replan"
    st.operator_result = ""
    n_pose = dt / params.pose_period_s
    n_stat = dt / params.status_period_s
    return int(n_pose * len(p.encode()) + n_stat * (len(path.encode()) + len(st.encode())))


def play(frames: list[Frame], params: SharingParams, loss: float = 0.0, seed: int = 0,
         loss_until: float | None = None, tail_s: float = 30.0) -> dict:  # fmt: skip
    """Plays the frames (one per map_period_s) through a sender and a receiver; losses (each
    message, both directions, with probability `loss`) stop at loss_until (default: tail_s
    before the last frame), and the last frame is kept for tail_s more so the stream can settle.
    Returns the figures (kbit/s of simulated time)."""
    rng = np.random.default_rng(seed)
    m0 = frames[0].map
    res, T = m0.resolution, m0.params.tile_cells
    sender, station = MapSender(params, res, T), MapReceiver(params)
    t_end = frames[-1].t
    if loss_until is None:
        loss_until = t_end - tail_s if loss > 0 else -math.inf
    period = params.map_period_s
    sent: list[tuple[float, int]] = []
    other = 0
    err_max, mismatch, both = 0.0, 0, 0
    last_loss, agree_since = -math.inf, None
    extra = [frames[-1]] * int(round(tail_s / period))
    seq_frames = list(frames) + extra
    instance = m0.instance
    for k, f in enumerate(seq_frames):
        t = f.t if k < len(frames) else t_end + (k - len(frames) + 1) * period
        lossy = loss > 0 and t < loss_until
        if f.map.instance != instance:
            sender.new_epoch()
            instance = f.map.instance
        msg = sender.update(f.map, f.p_W, t)
        if k < len(frames):
            other += other_bytes(f, params, period)
        if msg is not None:
            data = msg.encode()
            sent.append((t, len(data)))
            if lossy and rng.random() < loss:
                last_loss = t
            else:
                station.apply(decode("map", data), t)
        if not (lossy and rng.random() < loss):  # the status tells of updates lost at the end
            station.note_status(sender.epoch, sender.seq - 1, t)
        else:
            last_loss = t
        seqs, refresh = station.requests(t)
        for kind, arg in (("resend", seqs),) * bool(seqs) + (("refresh", None),) * refresh:
            if lossy and rng.random() < loss:  # the command lost
                last_loss = t
                continue
            sender.request_resend(arg) if kind == "resend" else sender.request_refresh()
            if lossy and rng.random() < loss:  # the ack lost: asked again later
                last_loss = t
                continue
            station.resend_answered(arg) if kind == "resend" else station.refresh_answered()
        window = window_tiles(f.p_W, res, T, params.window_m)
        e, mm, bb, _ = _agreement(station, f.map, window, params.height_step_m)
        if loss == 0:
            err_max, mismatch, both = max(err_max, e), mismatch + mm, both + bb
        if t > last_loss and _agrees(station, f.map, window, params.height_step_m):
            agree_since = t if agree_since is None else agree_since
        else:
            agree_since = None
    tt = np.array([s[0] for s in sent])
    nn = np.array([s[1] for s in sent], dtype=float)
    duration = max(t_end - frames[0].t + period, period)
    in_run = tt <= t_end
    peak = max((nn[(tt >= a) & (tt < a + 1.0)].sum() for a in tt[in_run]), default=0.0)
    out = {
        "loss": loss,
        "duration_s": round(duration, 1),
        "map_updates": int(in_run.sum()),
        "mean_kbps": round(float(nn[in_run].sum()) * 8 / 1000 / duration, 3),
        "peak_kbps": round(float(peak) * 8 / 1000, 3),
        "other_kbps": round(other * 8 / 1000 / duration, 3),
    }
    if loss == 0:
        out["max_height_error_m"] = round(err_max, 5)
        out["class_mismatch_fraction"] = round(mismatch / both, 6) if both else 0.0
        out["converged_s"] = None
    else:
        lost = math.isfinite(last_loss)
        out["last_loss_s"] = round(last_loss, 1) if lost else None
        out["converged_s"] = (
            None if agree_since is None or not lost else round(agree_since - last_loss, 2)
        )
        out["resends_asked"] = station.stats.resends_asked
    return out
