"""A token bucket: what a burst of map tiles (a loop closure re-fusing hundreds) may send at
once. In any interval of length L at most burst + rate L bytes pass."""

import math


class TokenBucket:
    def __init__(self, rate: float, burst: float):
        if not (math.isfinite(rate) and rate > 0 and math.isfinite(burst) and burst > 0):
            raise ValueError(f"token bucket needs rate > 0 and burst > 0, got {rate}, {burst}")
        self.rate = float(rate)
        self.burst = float(burst)
        self.tokens = float(burst)
        self.t: float | None = None

    def available(self, now: float) -> float:
        """Tokens (bytes) that may be spent at time now (s)."""
        if self.t is not None and now > self.t:
            self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        if self.t is None or now > self.t:
            self.t = float(now)
        return self.tokens

    def consume(self, n: float, now: float) -> None:
        """Spends n bytes at time now; refuses to spend more than are available."""
        if n > self.available(now) + 1e-9:
            raise ValueError(f"token bucket: {n} bytes asked, {self.tokens:.0f} available")
        self.tokens -= n
