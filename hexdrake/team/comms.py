"""A robot's side of the team's messages (issue 14), pure: what it sends its teammates (map
updates of hexdrake.sharing.MapSender, its pose, its claimed goal; RESEND / REFRESH requests
for updates it missed) and what it makes of what it receives (each teammate's map through a
hexdrake.sharing.MapReceiver, the tiles to merge, the teammates' poses and claims). Every
message is encoded bytes on a channel "<sender>/<suffix>" (hexdrake.messages)."""

import copy
import math
from dataclasses import dataclass, field

import numpy as np

from hexdrake.messages import command_t, path_t, pose_t
from hexdrake.messages.codec import MAX_WINDOW_TILES, MessageError, channel, decode
from hexdrake.sharing import MapSender, SharingParams
from hexdrake.sharing.receiver import MapReceiver
from hexdrake.sharing.tiles import unpack
from hexdrake.team.frames import FramedMap, FrameSearchParams, Pose2, TeammateFrame
from hexdrake.team.link import Packet
from hexdrake.team.merge import received_cells
from hexdrake.team.params import MultiConfig

STALE_S = 3.0  # s: a teammate's pose older than this is not used (out of range, link down)
CLAIM_AHEAD_M = 2.0  # m of the path ahead sent with a claim
CLAIM_STEP_M = 0.25  # m between the points sent


@dataclass
class ReceivedTiles:
    """One map update's tiles from a teammate, to merge (hexdrake.team.merge)."""

    src: str
    q: object  # QuantizedTiles
    height_step: float
    X: object = None  # Pose2 of the sender's frame in the robot's (unknown start poses), or None


@dataclass
class CommsState:
    sender: MapSender
    receivers: dict  # teammate -> MapReceiver
    poses: dict = field(default_factory=dict)  # teammate -> (t, (3,) position)
    claims: dict = field(default_factory=dict)  # teammate -> (t, (2,) goal or None)
    ahead: dict = field(default_factory=dict)  # teammate -> (t, (K, 2) its path's next metres)
    # unknown start poses: per teammate what is known of its frame, and its tiles waiting for
    # it ((ti, tj) -> ReceivedTiles of one tile)
    frames: dict = field(default_factory=dict)
    waiting: dict = field(default_factory=dict)
    heard: dict = field(default_factory=dict)  # teammate -> when last heard
    map_instance: int | None = None
    next_map: float = 0.0
    next_pose: float = 0.0
    next_claim: float = 0.0
    command_id: int = 0
    rejected: int = 0  # messages refused by the codec
    log: dict = field(default_factory=dict)  # counts of what was sent and received

    def __deepcopy__(self, memo):
        new = copy.copy(self)
        new.sender = copy.deepcopy(self.sender, memo)
        new.receivers = copy.deepcopy(self.receivers, memo)
        new.poses, new.claims, new.log = dict(self.poses), dict(self.claims), dict(self.log)
        new.heard, new.ahead = dict(self.heard), dict(self.ahead)
        new.frames = copy.deepcopy(self.frames, memo)
        new.waiting = {k: dict(v) for k, v in self.waiting.items()}
        return new


WINDOW_SIDE_TILES = math.isqrt(MAX_WINDOW_TILES)  # tiles a side of the largest shared window


def team_share_window(multi, extent, tile_m: float) -> float:
    """The side (m) of the window of the map each robot shares: multi.share_window_m, else
    twice the world's larger side (extent (x0, y0, x1, y1)), so that the window about a robot
    anywhere in the world holds all of it, at most WINDOW_SIDE_TILES tiles (of tile_m) a side
    (a map update's window: hexdrake.messages.codec.MAX_WINDOW_TILES)."""
    side = WINDOW_SIDE_TILES
    if multi.share_window_m is not None:
        w = float(multi.share_window_m)
        if math.ceil(w / float(tile_m) - 1e-9) > side:
            raise ValueError(
                f"multi.share_window_m {w:g} m is more than {side} tiles of {float(tile_m):g} m "
                f"a side (at most {side * float(tile_m):g} m: a map update's window)"
            )
        return w
    x0, y0, x1, y1 = (float(v) for v in extent)
    return min(2.0 * max(x1 - x0, y1 - y0), side * float(tile_m))


class TeamComms:
    def __init__(self, name: str, teammates, multi: MultiConfig, sharing: SharingParams,
                 resolution: float, tile_cells: int, starts: dict | None = None,
                 frame: Pose2 | None = None, search: FrameSearchParams | None = None,
                 window_m: float | None = None):  # fmt: skip
        """starts: the teammates' known start positions (name -> (3,) body position in W),
        taken as heard at time 0 (known start poses: a teammate is masked out of the first
        clouds, before its first pose message arrives). Unknown start poses
        (multi.known_start_poses false): `frame` is this robot's own frame in W (its start
        pose, hexdrake.team.frames), everything it sends is in it, the starts are not used,
        and a teammate's frame is found by registering its map (`search`). window_m: the
        side of the window of the map shared (default: multi.share_window_m, else the
        operator's sharing.window_m)."""
        self.name = name
        self.known = multi.known_start_poses
        if not self.known and frame is None:
            raise ValueError("unknown start poses: the robot's own frame (its start) is needed")
        self.frame = frame
        self.search = search or FrameSearchParams()
        self.starts = {k: np.asarray(v, dtype=float).reshape(3) for k, v in (starts or {}).items()
                       if k != name and self.known}  # fmt: skip
        self.teammates = [t for t in teammates if t != name]
        names = list(teammates)
        # the teammates listed before this robot: it yields to them
        self.higher = names[: names.index(name)] if name in names else []
        self.multi = multi
        link_rate = multi.link.bandwidth_kbps * 1000.0 / 8.0
        self.sharing = copy.deepcopy(sharing)
        self.sharing.rate_bytes_s = min(sharing.rate_bytes_s, multi.map_share_fraction * link_rate)
        self.sharing.burst_bytes = min(sharing.burst_bytes, multi.link.burst_bytes * 0.75)
        w = window_m if window_m is not None else multi.share_window_m
        if w is not None:
            self.sharing.window_m = float(w)
        self.resolution, self.tile_cells = float(resolution), int(tile_cells)

    def initial_state(self) -> CommsState:
        return CommsState(
            MapSender(self.sharing, self.resolution, self.tile_cells),
            {t: MapReceiver(self.sharing) for t in self.teammates},
            poses={k: (0.0, v.copy()) for k, v in self.starts.items()},
            frames={} if self.known else {t: TeammateFrame() for t in self.teammates},
        )

    def receive(self, st: CommsState, packets, now: float) -> list[ReceivedTiles]:
        """Applies received packets; returns the map tiles to merge."""
        tiles = []
        for pkt in packets:
            src, suffix = pkt.src, pkt.channel.rpartition("/")[2]
            if src == self.name or (pkt.dst is not None and pkt.dst != self.name):
                continue
            try:
                msg = decode(suffix, pkt.data)
            except MessageError:
                st.rejected += 1
                continue
            st.log[f"rx_{suffix}"] = st.log.get(f"rx_{suffix}", 0) + 1
            last = st.heard.get(src)
            if (last is None or now - last > STALE_S) and src in st.receivers:
                st.receivers[src].need_refresh = True  # first heard, or back: ask for it all
            st.heard[src] = now
            if suffix == "map" and src in st.receivers:
                if msg.seq < 0:
                    continue
                r = st.receivers[src]
                if msg.full:
                    r.refresh_answered()  # the refresh asked for is coming
                if r.apply(msg, now) == "applied":
                    q = unpack(np.c_[msg.tile_i, msg.tile_j], msg.base, msg.data, msg.tile_cells)
                    if len(q):
                        tiles.extend(self._arrived(st, ReceivedTiles(src, q, msg.height_step)))
            elif suffix == "pose":
                st.poses[src] = (now, np.array(msg.position, dtype=float))
            elif suffix == "path":
                g = np.array(msg.goal, dtype=float)
                st.claims[src] = (now, g if np.all(np.isfinite(g)) else None)
                pts = np.array(msg.points, dtype=float).reshape(-1, 2)
                st.ahead[src] = (now, pts)
            elif suffix == "command" and pkt.dst == self.name:
                if msg.kind == command_t.RESEND:
                    st.sender.request_resend(msg.seqs)
                elif msg.kind == command_t.REFRESH:
                    st.sender.request_refresh()
        return tiles

    def _arrived(self, st: CommsState, rt: ReceivedTiles) -> list[ReceivedTiles]:
        """Known start poses: the tiles as they are. Unknown: their cells join what is known
        of the sender's map (in its frame); moved by its frame once found, else kept waiting."""
        if self.known:
            return [rt]
        tf = st.frames[rt.src]
        pts, _, _ = received_cells(rt.q, rt.height_step, self.resolution)
        tf.add(pts, self.resolution)
        if tf.X_WF is not None:
            return [ReceivedTiles(rt.src, rt.q, rt.height_step, tf.X_WF)]
        box = st.waiting.setdefault(rt.src, {})
        for k in range(len(rt.q)):
            key = (int(rt.q.coords[k, 0]), int(rt.q.coords[k, 1]))
            box[key] = ReceivedTiles(rt.src, rt.q.take([k]), rt.height_step)
        return []

    def register(self, st: CommsState, m, p_W, now: float) -> list[ReceivedTiles]:
        """Unknown start poses: a registration attempt on each teammate whose frame is not
        found yet and is due (hexdrake.team.frames.TeammateFrame.attempt: its map's cells
        within multi.register_radius_m of its last pose against the robot's own map's within it of
        the robot); returns the tiles that waited for a frame found now, moved into the
        robot's frame."""
        if self.known or m is None or not hasattr(m, "read_tiles"):
            return []
        out = []
        own = None
        for src, tf in st.frames.items():
            if tf.X_WF is not None or now < tf.next_attempt or len(tf.points) < 200:
                continue
            if own is None:
                own = _map_points(m, p_W, self.multi.register_radius_m)
            cloud = tf.cloud()
            last = st.poses.get(src)
            if last is not None:
                near = np.hypot(*(cloud[:, :2] - last[1][:2]).T) <= self.multi.register_radius_m
                cloud = cloud[near]
            if tf.attempt_on(own, cloud, now, self.search):
                out.extend(ReceivedTiles(src, rt.q, rt.height_step, tf.X_WF)
                           for rt in st.waiting.pop(src, {}).values())  # fmt: skip
        return out

    def _own(self, st: CommsState, src: str, pts):
        """The teammate's points (N, >= 2) in the robot's frame; None while its frame is not
        known (unknown start poses)."""
        if self.known:
            return np.asarray(pts, dtype=float)
        tf = st.frames.get(src)
        if tf is None or tf.X_WF is None:
            return None
        return tf.X_WF.apply(np.asarray(pts, dtype=float))

    def send(self, st: CommsState, now: float, m, X_WB, goal, path=None) -> list[Packet]:
        """What is due now: the requests of the receivers, a map update, the pose, the claim
        (the goal and the path's next CLAIM_AHEAD_M from the robot, every CLAIM_STEP_M: where
        it is going now, for the teammates' yielding). Unknown start poses: all of it in the
        robot's own frame (the map re-gridded on its lattice, hexdrake.team.frames.FramedMap)."""
        X_WB = np.asarray(X_WB, dtype=float).reshape(-1)[:3]
        goal = np.asarray(goal, dtype=float).reshape(-1)[:2]
        if not self.known:
            inv = self.frame.inverse()
            if m is not None and hasattr(m, "read_tiles"):
                m = FramedMap(m, self.frame)
            X_WB = inv.apply(X_WB)
            if np.all(np.isfinite(goal)):
                goal = inv.apply(goal)
            if path is not None and len(path):
                path = inv.apply(np.asarray(path, dtype=float).reshape(-1, 2))
        out = []
        for src, r in st.receivers.items():
            seqs, refresh = r.requests(now)
            if refresh:
                # asked again every resend_timeout_s until a full update comes (the link
                # has no acknowledgements)
                out.append(self._command(st, now, src, command_t.REFRESH, []))
            if seqs:
                out.append(self._command(st, now, src, command_t.RESEND, seqs))
                r.resend_answered(seqs)
        if now >= st.next_map - 1e-9 and m is not None and hasattr(m, "read_tiles"):
            st.next_map = now + self.sharing.map_period_s
            if st.map_instance is not None and m.instance != st.map_instance:
                st.sender.new_epoch()
            st.map_instance = m.instance
            msg = st.sender.update(m, X_WB[:3], now)
            if msg is not None:
                out.append(Packet(self.name, channel(self.name, "map"), msg.encode()))
        if now >= st.next_pose - 1e-9:
            st.next_pose = now + self.multi.pose_period_s
            p = pose_t()
            p.utime = int(round(now * 1e6))
            p.position = [float(v) for v in X_WB[:3]]
            p.quaternion = [1.0, 0.0, 0.0, 0.0]
            out.append(Packet(self.name, channel(self.name, "pose"), p.encode()))
        if now >= st.next_claim - 1e-9:
            st.next_claim = now + self.multi.claim_period_s
            c = path_t()
            c.utime = int(round(now * 1e6))
            g = np.asarray(goal, dtype=float).reshape(-1)
            c.goal = [float(g[0]), float(g[1])] if np.all(np.isfinite(g[:2])) else [math.nan] * 2
            pts = [] if path is None else path_ahead(X_WB[:2], path)
            c.points = [[float(x), float(y)] for x, y in pts]
            c.n_points = len(c.points)
            out.append(Packet(self.name, channel(self.name, "path"), c.encode()))
        for pkt in out:
            key = f"tx_{pkt.channel.rpartition('/')[2]}"
            st.log[key] = st.log.get(key, 0) + 1
        return out

    def _command(self, st: CommsState, now: float, dst: str, kind: int, seqs) -> Packet:
        c = command_t()
        c.utime = int(round(now * 1e6))
        st.command_id += 1
        c.id = st.command_id
        c.station = self.name
        c.kind = kind
        c.goal = [0.0, 0.0]
        c.wait_at_goal = False
        c.seqs = [int(s) for s in seqs][:4096]
        c.n_seqs = len(c.seqs)
        return Packet(self.name, channel(dst, "command"), c.encode(), dst=dst)

    def teammates_now(self, st: CommsState, now: float) -> np.ndarray:
        """(M, 4) [x, y, z, going] of the teammates heard within STALE_S (and, unknown start
        poses, whose frame is found): their positions, and 1 when their last claim has a goal
        (they are going somewhere), else 0."""
        rows = []
        for n, (t, p) in st.poses.items():
            q = self._own(st, n, np.asarray(p).reshape(1, 3)) if now - t <= STALE_S else None
            if q is not None:
                rows.append([*q[0], float(_has_goal(st, n, now))])
        return np.array(rows, dtype=float).reshape(-1, 4)

    def higher_now(self, st: CommsState, now: float) -> np.ndarray:
        """(K, 7) [x, y, z, hx, hy, gx, gy] of the teammates of higher priority heard within
        STALE_S that are going somewhere (their last claim has a goal): the position, the unit
        direction it is going in now (heading_of its claimed path from that position; zeros
        when unknown) and its claimed goal. A robot yields to them, and gives up a goal one of
        them claimed."""
        rows = []
        for n, (t, p) in st.poses.items():
            if n not in self.higher or now - t > STALE_S or not _has_goal(st, n, now):
                continue
            q = self._own(st, n, np.asarray(p).reshape(1, 3))
            if q is None:
                continue
            ta, pts = st.ahead.get(n, (None, np.zeros((0, 2))))
            h = np.zeros(2)
            if ta is not None and now - ta <= STALE_S and len(pts):
                h = heading_of(q[0, :2], self._own(st, n, pts))
            g = self._own(st, n, np.asarray(st.claims[n][1]).reshape(1, 2))[0]
            rows.append([*q[0], *h, *g])
        return np.array(rows, dtype=float).reshape(-1, 7)

    def pending_higher(self, st: CommsState, now: float) -> int:
        """Unknown start poses: how many teammates listed before this robot it hears (within
        STALE_S) without knowing their frame yet (0 with known start poses)."""
        if self.known:
            return 0
        return sum(1 for n in self.higher if now - st.heard.get(n, -np.inf) <= STALE_S
                   and st.frames[n].X_WF is None)  # fmt: skip

    def claims_now(self, st: CommsState, now: float) -> np.ndarray:
        rows = []
        for n, (t, g) in st.claims.items():
            if g is not None and now - t <= STALE_S:
                q = self._own(st, n, np.asarray(g).reshape(1, 2))
                if q is not None:
                    rows.append(q[0])
        return np.array(rows, dtype=float).reshape(-1, 2)


def _map_points(m, p_W, radius: float) -> np.ndarray:
    """(N, 3) the known cells' centres and heights of map m within `radius` of p_W (x, y)."""
    res, T = m.params.resolution, m.params.tile_cells
    tile_m = res * T
    p = np.asarray(p_W, dtype=float).reshape(-1)[:2]
    lo = np.floor((p - radius) / tile_m).astype(int)
    hi = np.floor((p + radius) / tile_m).astype(int)
    coords, elev = m.read_tiles(int(lo[0]), int(lo[1]), *(hi - lo + 1).tolist())[:2]
    if len(coords) == 0:
        return np.zeros((0, 3))
    k, a, b = np.nonzero(np.isfinite(elev))
    x = (coords[k, 0] * T + a + 0.5) * res
    y = (coords[k, 1] * T + b + 0.5) * res
    pts = np.c_[x, y, elev[k, a, b]]
    return pts[np.hypot(x - p[0], y - p[1]) <= radius]


def _has_goal(st: CommsState, name: str, now: float) -> bool:
    c = st.claims.get(name)
    return c is not None and c[1] is not None and now - c[0] <= STALE_S


def path_ahead(p_W, path_W, ahead: float = CLAIM_AHEAD_M, step: float = CLAIM_STEP_M):
    """(K, 2) the path (N, 2) from its vertex segment nearest p_W on, `ahead` m of it
    resampled every `step` m (the first point the nearest point of the path)."""
    path = np.asarray(path_W, dtype=float).reshape(-1, 2)
    p = np.asarray(p_W, dtype=float).reshape(-1)[:2]
    if len(path) == 0:
        return np.zeros((0, 2))
    if len(path) == 1:
        return path.copy()
    a, b = path[:-1], path[1:]
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / L2, 0, 1)
    near = a + t[:, None] * ab
    k = int(np.argmin(np.linalg.norm(near - p, axis=1)))
    pts = np.vstack([near[k], path[k + 1 :]])
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    want = np.arange(0.0, min(ahead, s[-1]) + 1e-9, step)
    if s[-1] > want[-1] + 1e-9 and s[-1] <= ahead:
        want = np.r_[want, s[-1]]
    return np.c_[np.interp(want, s, pts[:, 0]), np.interp(want, s, pts[:, 1])]


def heading_of(p_W, ahead_W, lookahead: float = 0.5) -> np.ndarray:
    """(2,) the unit direction from p_W to the first point of ahead_W (K, 2) at least
    `lookahead` m from it (else the farthest one); zeros when none is 5 cm away."""
    p = np.asarray(p_W, dtype=float).reshape(-1)[:2]
    pts = np.asarray(ahead_W, dtype=float).reshape(-1, 2)
    if len(pts) == 0:
        return np.zeros(2)
    d = np.linalg.norm(pts - p, axis=1)
    far = d >= lookahead
    k = int(np.argmax(far)) if far.any() else int(np.argmax(d))
    if d[k] < 0.05:
        return np.zeros(2)
    return (pts[k] - p) / d[k]
