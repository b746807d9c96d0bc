"""Parameters of a team (issue 14), the scenario's `multi:` section."""

import math
from dataclasses import dataclass, field

COORDINATIONS = ("none", "claims")


@dataclass
class LinkParams:
    """The simulated radio between the robots (hexdrake.team.link)."""

    bandwidth_kbps: float = 100.0  # kbit/s each robot may send (its radio's share)
    burst_bytes: float = 4000.0  # B a robot may send at once above the rate (token bucket size)
    latency_s: float = 0.05  # s from sending to delivery
    loss: float = 0.0  # probability that a receiver misses a message (each receiver drawn apart)
    range_m: float = 40.0  # m, beyond it nothing is heard
    line_of_sight: bool = True  # the straight line between the antennas must clear the terrain
    antenna_height_m: float = 0.25  # m above the body origin
    period_s: float = 0.05  # s, the link delivers at this rate
    seed: int = 0  # of the loss draws
    # windows [t0, t1, ...] of simulated seconds in which the link carries nothing (a radio
    # failure; tests): pairs of numbers, t0 < t1
    down: list[float] = field(default_factory=list)

    def validate(self) -> "LinkParams":
        for name in ("bandwidth_kbps", "burst_bytes", "range_m", "period_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"multi.link.{name} must be a finite number > 0, got {v!r}")
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0):
            raise ValueError(f"multi.link.latency_s must be >= 0 s, got {self.latency_s!r}")
        if not (0.0 <= self.loss <= 1.0):
            raise ValueError(f"multi.link.loss must be a probability in [0, 1], got {self.loss!r}")
        d = self.down
        if (
            len(d) % 2
            or any(not math.isfinite(v) for v in d)
            or any(d[k] >= d[k + 1] for k in range(0, len(d), 2))
        ):
            raise ValueError(f"multi.link.down must be pairs t0 < t1 of seconds, got {d!r}")
        return self

    def is_down(self, t: float) -> bool:
        d = self.down
        return any(d[k] <= t < d[k + 1] for k in range(0, len(d), 2))


@dataclass
class MultiConfig:
    """A team's settings (scenario `multi:`): the link, the coordination, the start poses."""

    coordination: str = "claims"  # none | claims (Burgard-style utility with teammates' claims)
    # the robots know where the others started (their maps share the world frame); false: each
    # speaks in its own start frame, and a teammate's frame is found by registering its map
    # on the robot's own; its tiles wait until then (hexdrake.team.frames)
    known_start_poses: bool = True
    # unknown start poses: a robot holds still while it hears a teammate listed before it whose
    # frame it has not found yet, for at most this long (s of simulated time): until then
    # neither knows where the other is, and a still robot is an obstacle the other one maps
    register_wait_s: float = 60.0
    # unknown start poses: the maps registered are each robot's cells within this of its last
    # pose (the teammate's, as it last reported it, and the robot's own)
    register_radius_m: float = 7.0
    # a robot whose waypoints only a standing teammate's footprint puts out of reach (the
    # teammate has no goal: choosing, or done) waits this long (s of simulated time) before
    # it is done: the teammate may be boxed in by the robot itself and go on in a moment
    standing_wait_s: float = 60.0
    link: LinkParams = field(default_factory=LinkParams)
    # start offsets [dx, dy] (m, in the start's frame: x ahead, y left) of robots 2, 3, ...
    # when the scenario lists no `robots:` (robot 1 starts at robot.start): in a line ahead
    # first, which fits a corridor, then to the left
    offsets: list[list[float]] = field(
        default_factory=lambda: [[0.8, 0.0], [1.6, 0.0], [0.0, 0.8], [0.8, 0.8]]
    )
    # claims: a frontier's expected new area counts the unknown cells within this radius
    # (the sensor's useful reach); a cell within it of a teammate's claimed goal counts
    # claim_discount of itself, and a frontier nearer (straight line) to a teammate than to
    # the robot is discounted by closer_discount
    gain_radius_m: float = 1.5
    claim_discount: float = 0.1
    closer_discount: float = 0.5
    cost_weight: float = 0.5  # m^2 of expected area a unit of A* path cost is worth
    # a robot yields (holds) while a teammate of higher priority (listed earlier) is within
    # yield_radius_m and ahead of it, or its path passes within it of the teammate
    yield_radius_m: float = 1.2
    footprint_radius_m: float = 0.25  # m, a teammate's footprint (masking, contacts, planning)
    # m kept between two footprints by the plans (a teammate's cells within two footprints and
    # this are untraversable) and the hold (nearer than that ahead: hold): at least what the two
    # robots' pose estimates may be off together, since each knows the other by its estimate.
    # 0.1 let two robots pass 0.465 m apart (footprints overlapping) on the full corridor while
    # their estimates said 0.64: their poses were 7 and 17 cm off (bench multi, seed 1)
    keep_apart_m: float = 0.2
    # cloud points within mask_radius_m (horizontally) of a teammate's body and up to
    # mask_height_m above it are masked out (its legs reach 0.25 m and swing ahead; its pose
    # comes a pose period late)
    mask_radius_m: float = 0.45
    mask_height_m: float = 0.6
    pose_period_s: float = 0.2  # s between pose messages
    claim_period_s: float = 1.0  # s between claims (path_t: the goal)
    map_share_fraction: float = 0.75  # of the link's rate the map updates may use
    # m, side of the robot-centred window whose tiles a robot shares (sharing.window_m for
    # the operator); null: the whole world (twice its larger side), so a teammate that was
    # out of range for a while gets what it missed, wherever it lies, when it asks (a RESEND
    # or a REFRESH). With the operator's 18 m the tiles of updates missed far behind the
    # sender were never sent again (the teammate walked back to map them itself)
    share_window_m: float | None = None

    def validate(self) -> "MultiConfig":
        if self.coordination not in COORDINATIONS:
            raise ValueError(
                f"multi.coordination must be one of {', '.join(COORDINATIONS)}, got "
                f"{self.coordination!r}"
            )
        self.link.validate()
        for k, o in enumerate(self.offsets):
            if len(o) != 2 or not all(math.isfinite(v) for v in o):
                raise ValueError(f"multi.offsets[{k}] must be [dx, dy] metres, got {o!r}")
        if not (math.isfinite(self.register_wait_s) and self.register_wait_s >= 0):
            raise ValueError(f"multi.register_wait_s must be >= 0 s, got {self.register_wait_s!r}")
        if not (math.isfinite(self.standing_wait_s) and self.standing_wait_s >= 0):
            raise ValueError(f"multi.standing_wait_s must be >= 0 s, got {self.standing_wait_s!r}")
        for name in ("gain_radius_m", "yield_radius_m", "footprint_radius_m", "keep_apart_m",
                     "pose_period_s",
                     "claim_period_s", "mask_height_m", "mask_radius_m",
                     "register_radius_m"):  # fmt: skip
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"multi.{name} must be a finite number > 0, got {v!r}")
        w = self.share_window_m
        if w is not None and not (isinstance(w, int | float) and math.isfinite(w) and w > 0):
            raise ValueError(f"multi.share_window_m must be null or a number > 0, got {w!r}")
        for name in ("claim_discount", "closer_discount", "map_share_fraction"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise ValueError(f"multi.{name} must be in [0, 1], got {v!r}")
        if not (math.isfinite(self.cost_weight) and self.cost_weight >= 0):
            raise ValueError(f"multi.cost_weight must be >= 0, got {self.cost_weight!r}")
        return self
