"""Bounded records of durations (pure: numpy only): what a stage or the SLAM back end keeps of
its updates' times. `StageTimes` keeps the count, total and maximum of all of them and only the
most recent ones, so a record of a 200 Hz update over hours takes bounded memory (a list of every
duration grew 46 MB in two hours).
"""

import gc
from collections import deque
from contextlib import contextmanager

import numpy as np

RECENT = 8192  # durations StageTimes keeps (each one a float)


class StageTimes:
    """Wall times [ms] of a stage's updates: count, total, max of all of them, and the last
    `recent` values (iterating gives those). `len()` is the count of all updates. The updates'
    CPU times (this thread's, so other processes on a loaded machine do not count) are kept for
    the same recent updates (`since(k, cpu=True)`)."""

    def __init__(self, recent: int = RECENT):
        self.count = 0
        self.total_ms = 0.0
        self.max_ms = 0.0
        self.total_cpu_ms = 0.0  # nan once an update came without its CPU time
        self.max_cpu_ms = 0.0
        self._recent: deque[float] = deque(maxlen=recent)
        self._recent_cpu: deque[float] = deque(maxlen=recent)

    def append(self, ms: float, cpu_ms: float = float("nan")) -> None:
        self.count += 1
        self.total_ms += ms
        self.max_ms = max(self.max_ms, ms)
        self.total_cpu_ms += cpu_ms
        self.max_cpu_ms = max(self.max_cpu_ms, cpu_ms) if cpu_ms == cpu_ms else float("nan")
        self._recent.append(ms)
        self._recent_cpu.append(cpu_ms)

    def __len__(self) -> int:
        return self.count

    def __iter__(self):
        return iter(self._recent)

    def since(self, k: int, cpu: bool = False) -> np.ndarray:
        """The durations (wall, or CPU) of updates k, k + 1, ... (those still kept)."""
        kept = self._recent_cpu if cpu else self._recent
        n = min(self.count - k, len(kept))
        return np.array(list(kept)[len(kept) - n :] if n > 0 else [], float)

    @property
    def last(self) -> float:
        """The latest duration [ms] (nan before any)."""
        return self._recent[-1] if self._recent else float("nan")

    @property
    def last_cpu(self) -> float:
        """The latest CPU duration [ms] (nan before any)."""
        return self._recent_cpu[-1] if self._recent_cpu else float("nan")

    @property
    def mean_ms(self) -> float:
        return self.total_ms / self.count if self.count else 0.0

    @property
    def mean_cpu_ms(self) -> float:
        return self.total_cpu_ms / self.count if self.count else 0.0

    def clear(self) -> None:
        """Forgets every update (e.g. the warm-up's)."""
        self.__init__(self._recent.maxlen)


@contextmanager
def frozen_heap():
    """While a run simulates: every object alive at its start (the diagram, the modules, numba's
    dispatchers: hundreds of thousands) sits in the collector's permanent generation
    (gc.freeze), so a full collection walks only what the run made since. Without it a full
    collection took up to 148 ms, at random inside a map update (the full yard: one update of
    246 ms). The objects go back to the collector when the run ends (gc.unfreeze), so a process
    that runs many (a test session) does not keep their garbage. Not re-entrant: one run at a
    time in a process (an inner one would give the outer one's objects back at its end)."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
