"""Per-stage wall-clock accounting for the thesis's Table 4 (module update rate, time per update,
share of the run's wall time), without touching the stages themselves.

`timed(cls)` returns a subclass whose `_update` event callback (the convention of every hexdrake
stage) records its duration; the parent's constructor declares the event with the subclass's
method, so the timing wraps exactly the work Drake schedules. The record (`StageTimes`) keeps the
count, total and maximum of all updates and only the most recent ones, so a system updating at
200 Hz for hours takes bounded memory (a list of every duration grew 46 MB in two hours).
"""

import time
from functools import cache

import numpy as np

from hexdrake.timing import RECENT, StageTimes  # noqa: F401  (re-exported: the stages' record)


@cache
def timed(cls: type) -> type:
    def _update(self, *args):
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            return cls._update(self, *args)
        finally:
            self.stage_times_ms.append(
                (time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3
            )

    def __init__(self, *args, **kwargs):
        self.stage_times_ms = StageTimes()
        cls.__init__(self, *args, **kwargs)

    # Same module and qualified name as the stage, so diagrams and logs show the stage itself.
    namespace = {
        "_update": _update,
        "__init__": __init__,
        "__module__": cls.__module__,
        "__qualname__": cls.__qualname__,
    }
    return type(cls.__name__, (cls,), namespace)


def stage_summary(times_ms, sim_time_s: float, wall_time_s: float) -> dict:
    """Update rate [Hz] (per simulated second), mean/max ms per update, share of wall time, of a
    StageTimes or a list of durations [ms]."""
    if isinstance(times_ms, StageTimes):
        n, total, peak = times_ms.count, times_ms.total_ms, times_ms.max_ms
    else:
        a = np.asarray(times_ms, dtype=float)
        n, total, peak = a.size, float(a.sum()), float(a.max()) if a.size else 0.0
    if n == 0:
        return {"rate_hz": 0.0, "mean_ms": 0.0, "max_ms": 0.0, "wall_share": 0.0, "updates": 0}
    return {
        "rate_hz": round(n / sim_time_s, 2) if sim_time_s > 0 else 0.0,
        "mean_ms": round(total / n, 3),
        "max_ms": round(peak, 3),
        "wall_share": round(total / 1e3 / wall_time_s, 4) if wall_time_s > 0 else 0.0,
        "updates": int(n),
    }


def total_ms(times_ms) -> float:
    """The summed duration [ms] of a StageTimes or a list of durations."""
    return times_ms.total_ms if isinstance(times_ms, StageTimes) else float(sum(times_ms))
