"""An operator station (issue 13): its own map built only from the robot's messages
(hexdrake.sharing.MapReceiver), the robot's pose, path and status, the commands it sent and
their acknowledgements, and the requests (RESEND, REFRESH) that keep its map in step. Fed from
ZeroMQ (hexdrake operator --connect) or an LCM log (--log, hexdrake replay); optionally drawn in
Meshcat with the interactive controls (StationView)."""

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from hexdrake.messages import MessageError, channel, command_t, decode, split_channel
from hexdrake.messages.codec import COMMAND_KINDS
from hexdrake.sharing import MapReceiver, SharingParams

log = logging.getLogger("hexdrake.sharing")
KIND_OF = {v: k for k, v in COMMAND_KINDS.items()}


@dataclass
class AckRecord:
    command_id: int
    kind: str
    accepted: bool
    final: bool
    detail: str


@dataclass
class Station:
    robot: str = "robot"
    name: str = "station"
    params: SharingParams = field(default_factory=SharingParams)
    answer: bool = True  # ask for resends and refreshes (False: a log, nobody to ask)

    def __post_init__(self):
        self.receiver = MapReceiver(self.params)
        self.pose = None  # pose_t
        self.path = None  # path_t
        self.status = None  # status_t
        self.acks: list[AckRecord] = []
        self.counts: dict[str, int] = {}
        self.first_utime: int | None = None
        self.last_utime = 0
        self._next_id = 1
        self._sent: dict[int, command_t] = {}

    # -- input -------------------------------------------------------------------------------
    def handle(self, ch: str, data: bytes, now: float, utime: int | None = None) -> str | None:
        """One message from the robot; returns its channel suffix, or None when refused (the
        reason is logged)."""
        try:
            suffix = split_channel(ch, self.robot)
            msg = decode(suffix, data)
            if suffix == "map":
                self.receiver.apply(msg, now)
        except MessageError as e:
            log.warning("station refused a message on %s: %s", ch, e)
            self.receiver.reject(str(e))
            return None
        self.counts[ch] = self.counts.get(ch, 0) + 1
        t = getattr(msg, "utime", 0) if utime is None else utime
        if self.first_utime is None:
            self.first_utime = t
        self.last_utime = max(self.last_utime, t)
        if suffix == "pose":
            self.pose = msg
        elif suffix == "path":
            self.path = msg
        elif suffix == "status":
            self.status = msg
            self.receiver.note_status(msg.map_epoch, msg.map_seq, now)
        elif suffix == "ack" and msg.station == self.name:
            self._on_ack(msg)
        return suffix

    def _on_ack(self, a) -> None:
        self.acks.append(
            AckRecord(
                int(a.command_id), COMMAND_KINDS.get(a.kind, "?"), a.accepted, a.final, a.detail
            )  # fmt: skip
        )
        c = self._sent.get(int(a.command_id))
        if c is None:
            return
        if c.kind == command_t.RESEND:
            self.receiver.resend_answered(c.seqs)
        elif c.kind == command_t.REFRESH:
            self.receiver.refresh_answered()
        if a.final:
            self._sent.pop(int(a.command_id), None)

    # -- output ------------------------------------------------------------------------------
    def command(self, kind: str, goal=None, wait_at_goal: bool = False, seqs=()) -> command_t:
        """A new command (not sent: see encode); ValueError for an unknown kind or a goal
        that is not two finite numbers."""
        if kind not in KIND_OF:
            raise ValueError(f"unknown command {kind!r}; known: {', '.join(KIND_OF)}")
        c = command_t()
        c.utime = int(time.time() * 1e6)
        c.id, c.station, c.kind = self._next_id, self.name, KIND_OF[kind]
        self._next_id += 1
        if kind == "goal":
            g = [float(v) for v in np.asarray(goal, dtype=float).reshape(-1)]
            if len(g) != 2 or not all(math.isfinite(v) for v in g):
                raise ValueError(f"a goal needs two finite numbers x y (m), got {goal!r}")
            c.goal = g
        c.wait_at_goal = bool(wait_at_goal)
        c.seqs = [int(s) for s in seqs]
        c.n_seqs = len(c.seqs)
        self._sent[c.id] = c
        return c

    def command_channel(self) -> str:
        return channel(self.robot, "command")

    def requests(self, now: float) -> list[command_t]:
        """The RESEND / REFRESH commands the map needs now."""
        if not self.answer:
            return []
        seqs, refresh = self.receiver.requests(now)
        out = []
        if refresh:
            out.append(self.command("refresh"))
        if seqs:
            out.append(self.command("resend", seqs=seqs))
        return out

    def ack_of(self, command_id: int, final: bool | None = None) -> AckRecord | None:
        for a in reversed(self.acks):
            if a.command_id == command_id and (final is None or a.final == final):
                return a
        return None

    def save_map(self, path) -> None:
        """The station's map in the map.npz format (explore's map.npz, hexdrake map show)."""
        self.receiver.to_map().save(path)

    def summary(self) -> dict:
        s = self.status
        dur = (self.last_utime - (self.first_utime or 0)) / 1e6 if self.counts else 0.0
        return {
            "channels": dict(sorted(self.counts.items())),
            "duration_s": round(dur, 3),
            "map_tiles": self.receiver.tile_count,
            "explored_area_m2": round(self.receiver.explored_area_m2(), 3),
            "refused": len(self.receiver.stats.rejected),
            "final_status": None
            if s is None
            else {
                "mode": s.mode,
                "event": s.event,
                "goal": [None if math.isnan(g) else g for g in s.goal],
                "explored_area_m2": round(s.explored_area_m2, 3),
                "map_epoch": s.map_epoch,
                "operator_result": s.operator_result,
                "paused": s.paused,
            },
        }


def log_robots(path, want: str | None = None) -> list[str]:
    """The robot names (channel prefixes `NAME/...`) in an LCM log, sorted; with `want`, the
    scan stops at that robot's first message ([want]: a replay's normal case reads one event)."""
    import lcm as lcm_py

    names = set()
    log_file = lcm_py.EventLog(str(path), "r")
    try:
        for ev in log_file:
            if "/" in ev.channel:
                name = ev.channel.rpartition("/")[0]
                if name == want:
                    return [want]
                names.add(name)
    finally:
        log_file.close()
    return sorted(names)


def read_log(path, station: Station, on_event=None) -> int:
    """Feeds every event of an LCM log to the station (event time as its clock); returns the
    number of events. on_event(event) is called after each (a replay's pacing and drawing)."""
    import lcm as lcm_py

    n = 0
    log_file = lcm_py.EventLog(str(path), "r")
    try:
        for ev in log_file:
            n += 1
            if ev.channel.endswith("/command"):  # the operators' side: counted, not applied
                station.counts[ev.channel] = station.counts.get(ev.channel, 0) + 1
            else:
                station.handle(ev.channel, ev.data, ev.timestamp / 1e6, ev.timestamp)
            if on_event is not None:
                on_event(ev)
    finally:
        log_file.close()
    return n
