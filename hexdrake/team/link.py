"""The simulated radio between a team's robots (issue 14): every message one robot sends to the
others crosses it as bytes. Per robot a token bucket caps what it sends (bandwidth_kbps, a
burst of burst_bytes): a message the bucket cannot pay for is dropped at the sender, so over any
interval a robot sends at most burst + rate * interval bytes. A message sent is broadcast once
(it pays once) and reaches each addressee after latency_s, unless that receiver draws a loss
(probability `loss`), is beyond range_m, or the straight line between the two antennas passes
under the terrain or over a roof's underside (line_of_sight, ray-cast over the heightfield and
the roof grid: hexdrake.terrain.raycast). The link counts what it sends, delivers and loses."""

from dataclasses import dataclass, field

import numpy as np

from hexdrake.team.params import LinkParams


@dataclass(frozen=True)
class Packet:
    """One message on the link: from `src` to `dst` (None: every other robot)."""

    src: str
    channel: str  # "<robot>/<suffix>" as on LCM (hexdrake.messages.codec)
    data: bytes
    dst: str | None = None


@dataclass
class LinkStats:
    sent: int = 0  # messages that left a sender
    sent_bytes: int = 0
    dropped_cap: int = 0  # refused by the sender's bandwidth cap
    dropped_cap_bytes: int = 0
    delivered: int = 0  # (message, receiver) pairs delivered
    lost_random: int = 0  # (message, receiver) pairs lost to the loss draw
    lost_range: int = 0  # ... beyond range
    lost_sight: int = 0  # ... with the line of sight blocked
    lost_down: int = 0  # ... while the link is down (multi.link.down)

    def lost(self) -> int:
        return self.lost_random + self.lost_range + self.lost_sight + self.lost_down


def line_of_sight(heightfield, p_a, p_b, ceiling=None) -> bool:
    """Whether the segment between the 3-D points p_a and p_b clears the terrain (and the roof
    grid `ceiling`, NaN where open): a ray from p_a towards p_b meets no surface before p_b."""
    from hexdrake.terrain.raycast import cast_rays

    a = np.asarray(p_a, dtype=float).reshape(3)
    b = np.asarray(p_b, dtype=float).reshape(3)
    d = b - a
    n = float(np.linalg.norm(d))
    if n < 1e-9:
        return True
    x0, y0, x1, y1 = heightfield.extent
    for p in (a, b):
        inside = x0 <= p[0] < x1 and y0 <= p[1] < y1
        if inside and p[2] <= float(heightfield.height_at(p[0], p[1])):
            return False  # an antenna under the ground
    hit = cast_rays(heightfield, a[None], (d / n)[None], n, ceiling=ceiling)[0]
    return not (hit < n - 1e-9)


class _Bucket:
    def __init__(self, rate: float, burst: float):
        self.rate, self.burst = rate, burst
        self.tokens, self.t = burst, 0.0

    def pay(self, n: int, now: float) -> bool:
        self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = now
        if n > self.tokens:
            return False
        self.tokens -= n
        return True


@dataclass
class _InFlight:
    due: float
    dst: str
    packet: Packet


class RadioLink:
    """send(packet, now) at the sender; deliver(now, positions) hands each receiver what has
    arrived. `positions` maps a robot's name to its antenna's world position (3,)."""

    def __init__(self, names, params: LinkParams, heightfield=None, ceiling=None):
        self.names = list(names)
        self.params = params.validate()
        self.heightfield = heightfield
        self.ceiling = ceiling
        rate = params.bandwidth_kbps * 1000.0 / 8.0  # B/s
        self.buckets = {n: _Bucket(rate, params.burst_bytes) for n in self.names}
        self.rng = np.random.default_rng(params.seed)
        self.queue: list[_InFlight] = []
        self.stats = LinkStats()
        self.per_robot = {n: {"sent_bytes": 0, "sent": 0, "dropped_cap": 0, "received": 0,
                              "lost": 0} for n in self.names}  # fmt: skip
        # bytes each robot sent, per whole second of simulated time (mean and peak kbit/s)
        self.bytes_per_s: dict[str, dict[int, int]] = {n: {} for n in self.names}

    def send(self, packet: Packet, now: float) -> bool:
        """Queues a message; False when the sender's cap dropped it."""
        if packet.src not in self.buckets:
            raise ValueError(f"unknown sender {packet.src!r}; the team is {self.names}")
        n = len(packet.data)
        r = self.per_robot[packet.src]
        if not self.buckets[packet.src].pay(n, now):
            self.stats.dropped_cap += 1
            self.stats.dropped_cap_bytes += n
            r["dropped_cap"] += 1
            return False
        self.stats.sent += 1
        self.stats.sent_bytes += n
        r["sent"] += 1
        r["sent_bytes"] += n
        sec = self.bytes_per_s[packet.src]
        sec[int(now)] = sec.get(int(now), 0) + n
        dsts = [d for d in self.names if d != packet.src] if packet.dst is None else [packet.dst]
        for d in dsts:
            self.queue.append(_InFlight(now + self.params.latency_s, d, packet))
        return True

    def hears(self, a: str, b: str, positions: dict) -> str:
        """ "" when b hears a now, else why not: "range" or "sight"."""
        pa, pb = positions.get(a), positions.get(b)
        if pa is None or pb is None:
            return ""
        pa, pb = np.asarray(pa, float), np.asarray(pb, float)
        if np.linalg.norm(pa - pb) > self.params.range_m:
            return "range"
        if self.params.line_of_sight and self.heightfield is not None:
            if not line_of_sight(self.heightfield, pa, pb, self.ceiling):
                return "sight"
        return ""

    def deliver(self, now: float, positions: dict) -> dict[str, list[Packet]]:
        """The messages due by `now`, per receiver (reception judged at delivery time)."""
        out: dict[str, list[Packet]] = {n: [] for n in self.names}
        due = [f for f in self.queue if f.due <= now + 1e-12]
        self.queue = [f for f in self.queue if f.due > now + 1e-12]
        heard: dict[tuple[str, str], str] = {}
        for f in due:
            key = (f.packet.src, f.dst)
            if key not in heard:
                heard[key] = self.hears(f.packet.src, f.dst, positions)
            why = "down" if self.params.is_down(now) else heard[key]
            if not why and self.params.loss > 0 and self.rng.random() < self.params.loss:
                why = "random"
            if why:
                setattr(self.stats, f"lost_{why}", getattr(self.stats, f"lost_{why}") + 1)
                self.per_robot[f.dst]["lost"] += 1
                continue
            self.stats.delivered += 1
            self.per_robot[f.dst]["received"] += 1
            out[f.dst].append(f.packet)
        return out

    def kbps(self, name: str, duration_s: float) -> tuple[float, float]:
        """(mean, peak over whole seconds) kbit/s robot `name` sent over duration_s."""
        sec = self.bytes_per_s[name]
        total = sum(sec.values())
        mean = 8.0 * total / 1000.0 / duration_s if duration_s > 0 else 0.0
        peak = 8.0 * max(sec.values(), default=0) / 1000.0
        return mean, peak


@dataclass
class Mailbox:
    """What a system hands another across a port: the messages since the reader's last look,
    each with an increasing number (`first` is the number of messages[0])."""

    first: int = 0
    messages: list = field(default_factory=list)

    def since(self, seen: int) -> list:
        """The messages numbered >= seen (the reader's count of messages read so far)."""
        k = max(0, seen - self.first)
        return self.messages[k:]

    @property
    def end(self) -> int:
        return self.first + len(self.messages)

    def appended(self, new, keep: int = 2000) -> "Mailbox":
        msgs = [*self.messages, *new]
        drop = max(0, len(msgs) - keep)
        return Mailbox(self.first + drop, msgs[drop:])
