"""Per-stage wall-clock accounting for the thesis's Table 4 (module update rate, time per update,
share of the run's wall time), without touching the stages themselves.

`timed(cls)` returns a subclass whose `_update` event callback (the convention of every hexdrake
stage) records its duration; the parent's constructor declares the event with the subclass's
method, so the timing wraps exactly the work Drake schedules.
"""

import time
from functools import cache

import numpy as np


@cache
def timed(cls: type) -> type:
    def _update(self, *args):
        t0 = time.perf_counter()
        try:
            return cls._update(self, *args)
        finally:
            self.stage_times_ms.append((time.perf_counter() - t0) * 1e3)

    def __init__(self, *args, **kwargs):
        self.stage_times_ms = []
        cls.__init__(self, *args, **kwargs)

    # Same module and qualified name as the stage, so diagrams and logs show the stage itself.
    namespace = {
        "_update": _update,
        "__init__": __init__,
        "__module__": cls.__module__,
        "__qualname__": cls.__qualname__,
    }
    return type(cls.__name__, (cls,), namespace)


def stage_summary(times_ms: list[float], sim_time_s: float, wall_time_s: float) -> dict:
    """Update rate [Hz] (per simulated second), mean/max ms per update, share of wall time."""
    a = np.asarray(times_ms, dtype=float)
    if a.size == 0:
        return {"rate_hz": 0.0, "mean_ms": 0.0, "max_ms": 0.0, "wall_share": 0.0, "updates": 0}
    return {
        "rate_hz": round(a.size / sim_time_s, 2) if sim_time_s > 0 else 0.0,
        "mean_ms": round(float(a.mean()), 3),
        "max_ms": round(float(a.max()), 3),
        "wall_share": round(float(a.sum() / 1e3 / wall_time_s), 4) if wall_time_s > 0 else 0.0,
        "updates": int(a.size),
    }
