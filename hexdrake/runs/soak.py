"""The soak run (issue 16): the soak diagram (hexdrake.diagrams.soak: the trail driver's laps,
kinematic, mapper + SLAM back end) simulated for hours, sampling every `sample_s` simulated
seconds the process's resident memory (RSS, /proc/self/statm), the map updates' wall time over
the interval (the mapper's `_update`, as thesis Table 4 times it, its CPU time, which other
processes on a loaded machine do not inflate, and the Context's state copies),
and the back end's figures from the `slam_stats` port. `soak_figures` reduces the samples to the
figures the test asserts and `hexdrake bench soak` prints.
"""

import os
import time

import numpy as np
from pydrake.systems.analysis import Simulator

from hexdrake.diagrams.localization_trial import TrailParams
from hexdrake.diagrams.soak import build_soak_diagram
from hexdrake.scenarios import Scenario


def trim_heap() -> bool:
    """Returns the C heap's free memory to the OS (glibc malloc_trim), so the RSS read next shows
    memory in use rather than memory the allocator holds on to; False where there is no glibc."""
    import ctypes

    try:
        return bool(ctypes.CDLL("libc.so.6").malloc_trim(0))
    except (OSError, AttributeError):
        return False


def rss_megabytes() -> float:
    """This process's resident set size [MB = 1e6 bytes] (Linux /proc/self/statm)."""
    with open("/proc/self/statm") as f:
        resident_pages = int(f.read().split()[1])
    return resident_pages * os.sysconf("SC_PAGE_SIZE") / 1e6


def run_soak(scenario: Scenario, duration_s: float, *, sample_s: float = 60.0,
             trail: TrailParams | None = None, progress=None,
             malloc_trim: bool = False) -> dict:  # fmt: skip
    """Simulates the soak for duration_s; returns {lap_s, laps, samples: [...], wall_s}. With
    malloc_trim the C heap's free memory is returned to the OS before each RSS sample."""
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"soak duration must be a positive number of seconds, got {duration_s}")
    if not (np.isfinite(sample_s) and sample_s > 0):
        raise ValueError(f"sample period must be a positive number of seconds, got {sample_s}")
    soak = build_soak_diagram(scenario, duration_s, trail)
    sim = Simulator(soak.diagram)
    ctx = sim.get_mutable_context()
    stats_port = soak.diagram.GetOutputPort("slam_stats")
    true_port = soak.diagram.GetOutputPort("X_WB_true")
    est_port = soak.diagram.GetOutputPort("pose_estimate")
    mapper = soak.mapper
    wall0 = time.perf_counter()
    sim.Initialize()
    samples = []
    n_done = c_done = 0
    t = 0.0
    while t < duration_s - 1e-9:
        t = min(t + sample_s, duration_s)
        sim.AdvanceTo(t)
        times = mapper.stage_times_ms.since(n_done)
        cpu = mapper.stage_times_ms.since(n_done, cpu=True)
        copies = mapper.copy_ms.since(c_done)
        n_done, c_done = len(mapper.stage_times_ms), len(mapper.copy_ms)
        stats = stats_port.Eval(ctx)
        if malloc_trim:
            trim_heap()
        err = true_port.Eval(ctx).translation() - est_port.Eval(ctx).translation()
        samples.append({
            "t_s": round(t, 3),
            "wall_s": round(time.perf_counter() - wall0, 2),
            "rss_mb": round(rss_megabytes(), 2),
            "updates": int(times.size),
            "update_ms_median": round(float(np.median(times)), 3) if times.size else None,
            "update_ms_max": round(float(times.max()), 3) if times.size else None,
            "update_cpu_ms_median": round(float(np.median(cpu)), 3) if cpu.size else None,
            "copy_ms_mean": round(float(copies.mean()), 3) if copies.size else None,
            "kept_megabytes": stats["kept_megabytes"],
            "map_megabytes": stats["map_megabytes"],
            "submaps": stats["submaps"],
            "nodes": stats.get("nodes"),
            "closures_accepted": stats["closures_accepted"],
            "tracking_accepted": stats.get("tracking_accepted", 0),
            "position_error_m": round(float(np.linalg.norm(err[:2])), 4),
        })  # fmt: skip
        if progress is not None:
            progress(samples[-1])
    return {
        "scenario": scenario.name,
        "duration_s": duration_s,
        "lap_s": round(soak.lap_s, 3),
        "laps": soak.laps,
        "sample_s": sample_s,
        "malloc_trim": malloc_trim,
        "samples": samples,
        "wall_s": round(time.perf_counter() - wall0, 1),
    }


def soak_figures(result: dict) -> dict:
    """The figures of a soak: RSS after the first lap and its largest growth after it, the
    least-squares RSS slope after it [MB/h], and the median map update time [ms], wall and CPU,
    in the first and the last quarter of the run (each interval's median, then the median over
    the quarter)."""
    s = result["samples"]
    t = np.array([x["t_s"] for x in s])
    rss = np.array([x["rss_mb"] for x in s])
    after = t >= result["lap_s"] + 1.0 - 1e-9  # the first sample past the first lap (and stand)
    if not after.any():
        raise ValueError("the soak ended within its first lap: nothing to compare")
    k0 = int(np.argmax(after))
    base = float(rss[k0])
    tail_t, tail_rss = t[k0:], rss[k0:]
    slope = float(np.polyfit(tail_t / 3600.0, tail_rss, 1)[0]) if tail_t.size >= 3 else 0.0

    def series(key):
        return np.array([np.nan if x.get(key) is None else x[key] for x in s], dtype=float)

    med, cpu = series("update_ms_median"), series("update_cpu_ms_median")
    q = max(1, len(s) // 4)

    def quarter(a, part):
        a = a[:q] if part == "first" else a[-q:]
        return round(float(np.nanmedian(a)), 3) if np.isfinite(a).any() else None

    return {
        "sim_time_s": float(t[-1]),
        "laps": float(t[-1] / result["lap_s"]),
        "rss_after_first_lap_mb": round(base, 2),
        "rss_end_mb": round(float(rss[-1]), 2),
        "rss_growth_after_first_lap_mb": round(float(tail_rss.max() - base), 2),
        "rss_slope_after_first_lap_mb_per_h": round(slope, 2),
        "update_ms_first_quarter": quarter(med, "first"),
        "update_ms_last_quarter": quarter(med, "last"),
        "update_cpu_ms_first_quarter": quarter(cpu, "first"),
        "update_cpu_ms_last_quarter": quarter(cpu, "last"),
        "kept_megabytes_after_first_lap": s[k0]["kept_megabytes"],
        "kept_megabytes_end": s[-1]["kept_megabytes"],
        "closures_accepted": s[-1]["closures_accepted"],
        "tracking_accepted": s[-1].get("tracking_accepted", 0),
        "nodes_after_first_lap": s[k0].get("nodes"),
        "nodes_end": s[-1].get("nodes"),
        "position_error_end_m": s[-1]["position_error_m"],
        "wall_s": result["wall_s"],
    }
