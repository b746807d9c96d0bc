"""What the injected faults did (metrics.json `faults`, docs/faults.md): for each fault window the
time it was active, and the localization error, distance walked and explored area at its start,
its end and the run's end; for a raising stage whether it raised."""

import numpy as np


def fault_times(faults: list[dict]) -> list[float]:
    """The times a run stops at to take its figures (window ends, the raise)."""
    times = set()
    for f in faults:
        times.update(f.get("window", []))
    return sorted(times)


def fault_outcomes(faults: list[dict], true, est, samples: list[dict], t_end: float,
                   end_area_m2: float, error: BaseException | None) -> list[dict]:  # fmt: skip
    """One record per injected fault (as hexdrake.diagrams.faults.inject_faults gave it) with
    its outcome. `true`, `est`: (t, p, q) trajectories; `samples`: the run's progress figures
    (sim_time_s, explored_area_m2); end_area_m2: the run's final explored area."""
    from hexdrake.diagrams.faults import InjectedFault

    out = []
    for f in faults:
        rec = dict(f)
        if "window" in f:
            t0, t1 = f["window"]
            rec["active_s"] = round(max(0.0, min(t_end, t1) - t0), 3)
            rec["reached"] = "whole" if t_end >= t1 else ("part" if t_end >= t0 else "none")
            # at t1 the last figures with the fault still on (the gate opens at t1)
            at = {"t0": t0, "t1": min(t1, t_end + 1e-6) - 1e-6, "end": t_end}
            rec["position_error_m"] = {k: _error_at(true, est, t) for k, t in at.items()}
            # the map sampled at t1 has every update before t1 (those at t1 come after it)
            at["t1"] = min(t1, t_end)
            rec["explored_area_m2"] = {k: _area_at(samples, t) for k, t in at.items()}
            rec["explored_area_m2"]["end"] = round(float(end_area_m2), 3)
            rec["walked_in_window_m"] = round(_walked(true, t0, min(t1, t_end)), 3)
        else:
            rec["raised"] = isinstance(error, InjectedFault)
        out.append(rec)
    return out


def _index_at(t_arr: np.ndarray, t: float) -> int | None:
    """The last sample at or before t (None before the first)."""
    k = int(np.searchsorted(t_arr, t + 1e-7, side="right")) - 1
    return k if k >= 0 else None


def _error_at(true, est, t: float):
    k, j = _index_at(true[0], t), _index_at(est[0], t)
    if k is None or j is None:
        return None
    return round(float(np.linalg.norm(true[1][k] - est[1][j])), 4)


def _area_at(samples: list[dict], t: float):
    ts = np.array([s["sim_time_s"] for s in samples])
    k = _index_at(ts, t) if ts.size else None
    return None if k is None else round(float(samples[k]["explored_area_m2"]), 3)


def _walked(true, t0: float, t1: float) -> float:
    t, p = true[0], true[1]
    m = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
    if m.sum() < 2:
        return 0.0
    return float(np.sum(np.linalg.norm(np.diff(p[m, :2], axis=0), axis=1)))
