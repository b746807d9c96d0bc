"""Parameters of map sharing (issue 13; not in the thesis beyond its 18 x 18 m, 100 kbit/s
setting), loadable from a scenario's `sharing:` section."""

import math
from dataclasses import dataclass


@dataclass
class SharingParams:
    window_m: float = 18.0  # m, side of the robot-centred window whose tiles are shared
    map_period_s: float = 1.0  # s between map updates (an update may carry no tile)
    pose_period_s: float = 0.2  # s between poses
    status_period_s: float = 1.0  # s between status and path messages
    # Token bucket of the map channel: in any 1 s at most burst + rate bytes go out
    # (3 + 9 kB = 96 kbit/s, under the thesis's 100 kbit/s).
    rate_bytes_s: float = 9000.0  # B/s refill
    burst_bytes: float = 3000.0  # B, bucket size, also the largest map update
    height_step_m: float = 0.005  # m, height quantum (int16: +-163 m within a tile)
    # A tile is resent when a height or class changed, or a variance by this many quanta
    # (8 a factor of two): 4 = a factor of 1.41 in variance, 1.19 in sigma.
    variance_tolerance: int = 4
    history: int = 512  # map updates remembered, so a missed one's tiles can be resent
    gap_wait_s: float = 0.5  # s a receiver waits for a missing update (reordering) before asking
    resend_timeout_s: float = 1.5  # s before a request that got no answer is sent again

    def validate(self) -> "SharingParams":
        for name in ("window_m", "map_period_s", "pose_period_s", "status_period_s",
                     "rate_bytes_s", "burst_bytes", "height_step_m", "resend_timeout_s"):  # fmt: skip
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"sharing.{name} must be a finite number > 0, got {v!r}")
        if self.burst_bytes < 512:
            raise ValueError(f"sharing.burst_bytes must be >= 512 (one tile and the header), "
                             f"got {self.burst_bytes}")  # fmt: skip
        if not (isinstance(self.variance_tolerance, int) and 1 <= self.variance_tolerance <= 255):
            raise ValueError(f"sharing.variance_tolerance must be an integer in [1, 255], got "
                             f"{self.variance_tolerance!r}")  # fmt: skip
        if not (isinstance(self.history, int) and self.history >= 1):
            raise ValueError(f"sharing.history must be an integer >= 1, got {self.history!r}")
        if not (math.isfinite(self.gap_wait_s) and self.gap_wait_s >= 0):
            raise ValueError(f"sharing.gap_wait_s must be >= 0, got {self.gap_wait_s!r}")
        return self
