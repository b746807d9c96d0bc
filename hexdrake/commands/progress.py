"""Progress output of the long commands (explore, the benches), shared by them; not a subcommand.

On a terminal one bar is redrawn in place (`\\r`); when stderr is a pipe or a file, one plain line
is printed every `every_s` seconds of wall time instead, so a log stays readable. The bar fills by
the work that decides the end: the coverage of the truly reachable area, or the simulated time if
the time limit is nearer, with the wall time, the real-time factor and an estimate of the rest.
"""

import sys
import time


def format_duration(s: float) -> str:
    """12 s, 3 min 05 s, 1 h 02 min."""
    if s != s or s in (float("inf"), float("-inf")):
        return "?"
    s = max(0.0, s)
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{int(s // 60)} min {int(s % 60):02d} s"
    return f"{int(s // 3600)} h {int(s % 3600 // 60):02d} min"


def progress_fraction(sim_time_s: float, time_limit_s: float, coverage: float | None) -> float:
    """The share of the run done: the larger of the coverage and the share of the time limit."""
    by_time = sim_time_s / time_limit_s if time_limit_s > 0 else 0.0
    return min(1.0, max(by_time, coverage or 0.0))


def eta_s(sim_time_s: float, time_limit_s: float, wall_s: float, coverage: float | None) -> float:
    """Wall seconds left: at the run's pace to the time limit, or sooner if the coverage, growing
    as it has so far, reaches 1 first (an estimate: the last corners take longest)."""
    if wall_s <= 0 or sim_time_s <= 0:
        return float("nan")
    to_limit = (time_limit_s - sim_time_s) * wall_s / sim_time_s
    if coverage and coverage > 0:
        return min(to_limit, wall_s * (1 - coverage) / coverage)
    return to_limit


class ProgressPrinter:
    """Called with the run's progress figures (sim_time_s, time_limit_s, wall_time_s, coverage,
    explored_area_m2; the last two optional). Call close() at the end."""

    def __init__(self, stream=None, every_s: float = 10.0, width: int = 24):
        self.stream = stream if stream is not None else sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty())
        self.every_s = every_s
        self.width = width
        self._last = -float("inf")
        self._drawn = False
        self._wall0 = time.perf_counter()

    def line(self, f: dict) -> str:
        t, limit = f["sim_time_s"], f["time_limit_s"]
        wall = f.get("wall_time_s", time.perf_counter() - self._wall0)
        cov = f.get("coverage")
        frac = progress_fraction(t, limit, cov)
        k = int(round(self.width * frac))
        rtf = t / wall if wall > 0 else float("nan")
        parts = [
            f"[{'#' * k}{'.' * (self.width - k)}] {frac:4.0%}",
            f"sim {t:6.1f} / {limit:.0f} s",
            f"wall {format_duration(wall)}",
            f"{rtf:4.1f}x real time",
            f"ETA {format_duration(eta_s(t, limit, wall, cov))}",
        ]
        if cov is not None:
            parts.append(f"coverage {cov:6.1%}")
        if "explored_area_m2" in f:
            parts.append(f"explored {f['explored_area_m2']:6.2f} m2")
        return "  ".join(parts)

    def __call__(self, figures: dict) -> None:
        text = self.line(figures)
        if self.tty:
            self.stream.write("\r" + text + "\x1b[K")  # clear what a longer line left
            self._drawn = True
        else:
            now = time.perf_counter()
            if now - self._last < self.every_s:
                return
            self._last = now
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
        self._drawn = False
