"""The figures of a batch of runs (`hexdrake batch`): one flat row per run (scenario, settings,
seed, status and every numeric metric) for summary.csv, and per group of runs with the same
scenario and settings the n, mean, sample standard deviation and 95 % confidence interval of the
mean (Student's t) of every metric, for summary.json.
"""

import csv
import io
import math

import numpy as np
from scipy import stats

# How a batch's run ended beyond the statuses of a run itself (hexdrake.runs.exploration):
# these count as failed and stay out of the group statistics.
FAILED_STATUSES = ("error", "timeout", "crashed", "interrupted")
# Metrics shown first in summary.csv (the rest follow in name order).
LEAD_METRICS = (
    "coverage",
    "map_rmse_m",
    "exploration_time_s",
    "traversed_distance_m",
    "ate_t_mean_m",
    "explored_area_m2",
    "misclassified_fraction",
    "untraversable_entries",
    "falls",
    "wall_time_s",
    "real_time_factor",
)


def numeric_metrics(m: dict, prefix: str = "") -> dict[str, float]:
    """The numeric scalars of a metrics dict, nested dicts flattened with dots
    (`slam.closures_accepted`, `modules.mapping.mean_ms`); booleans as 0 / 1; strings, lists and
    None left out."""
    out: dict[str, float] = {}
    for k, v in m.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(numeric_metrics(v, name + "."))
        elif isinstance(v, bool):
            out[name] = float(v)
        elif isinstance(v, int | float) and math.isfinite(v):
            out[name] = float(v)
    return out


def metric_order(names) -> list[str]:
    names = set(names)
    return [n for n in LEAD_METRICS if n in names] + sorted(names - set(LEAD_METRICS))


def mean_ci(values, level: float = 0.95) -> dict:
    """n, mean, sample std (ddof 1) and the two-sided `level` confidence interval of the mean
    (mean -+ t_{(1+level)/2, n-1} std / sqrt(n)); std and the interval are None for n < 2."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    n = len(x)
    if n == 0:
        return {"n": 0, "mean": None, "std": None, "ci95": None}
    mean = float(x.mean())
    if n < 2:
        return {"n": 1, "mean": mean, "std": None, "ci95": None}
    std = float(x.std(ddof=1))
    half = float(stats.t.ppf(0.5 + level / 2, n - 1)) * std / math.sqrt(n)
    return {"n": n, "mean": mean, "std": std, "ci95": [mean - half, mean + half]}


def group_summary(rows: list[dict], setting_names: list[str]) -> list[dict]:
    """Per (scenario, settings slug): the runs, their statuses, and mean_ci() of every metric
    over the runs that did not fail. `rows` are summary rows (see csv_text) with `metrics`."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["settings"]), []).append(r)
    out = []
    for (scenario, slug), members in groups.items():
        ok = [r for r in members if r["status"] not in FAILED_STATUSES and r.get("metrics")]
        names = metric_order({k for r in ok for k in r["metrics"]})
        statuses: dict[str, int] = {}
        for r in members:
            statuses[r["status"]] = statuses.get(r["status"], 0) + 1
        out.append(
            {
                "scenario": scenario,
                "settings": slug,
                "setting_values": {k: members[0].get(k) for k in setting_names},
                "seeds": [r["seed"] for r in members],
                "runs": len(members),
                "failed": sum(r["status"] in FAILED_STATUSES for r in members),
                "statuses": statuses,
                "metrics": {k: mean_ci(r["metrics"].get(k) for r in ok) for k in names},
            }
        )
    return out


def csv_text(rows: list[dict], setting_names: list[str]) -> str:
    """summary.csv: one row a run: scenario, settings (the folder's slug), every setting, seed,
    status, folder, error, then every numeric metric (empty where a run has none)."""
    names = metric_order({k for r in rows for k in (r.get("metrics") or {})})
    head = ["scenario", "settings", *setting_names, "seed", "status", "folder", "error", *names]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for r in rows:
        m = r.get("metrics") or {}
        w.writerow(
            [r["scenario"], r["settings"], *(_cell(r.get(k)) for k in setting_names), r["seed"],
             r["status"], r.get("folder", ""), r.get("error") or "",
             *(f"{m[k]:.6g}" if k in m else "" for k in names)]
        )  # fmt: skip
    return buf.getvalue()


def _cell(v) -> str:
    return "" if v is None else str(v)
