"""The page of a batch (`hexdrake batch`, DIR/report.html): one self-contained HTML file (the
plots embedded as PNG data URIs, readable offline) with the groups' means and 95 % confidence
intervals, coverage over time per group, map RMSE, exploration time and localization error (ATE)
per scenario as box plots, every run with a link to its own report, and the failed runs with
their error and log tail. In the style of the run report (hexdrake.evaluation.report).
"""

import base64
import html
import io
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot: files only

import numpy as np  # noqa: E402
from matplotlib import pyplot as plt  # noqa: E402

from hexdrake.atomic import write_text  # noqa: E402
from hexdrake.evaluation.batch_summary import FAILED_STATUSES  # noqa: E402
from hexdrake.evaluation.report import CSS, _table, read_coverage_csv  # noqa: E402

DPI = 110
BOX_METRICS = (
    # key, title, unit, scale
    ("map_rmse_m", "map RMSE (walkable ground)", "cm", 100.0),
    ("exploration_time_s", "exploration time", "s", 1.0),
    ("ate_t_mean_m", "localization error (ATE mean, world frame)", "cm", 100.0),
)
TABLE_METRICS = (
    ("coverage", "coverage", "", 1.0, 3),
    ("map_rmse_m", "map RMSE [cm]", "cm", 100.0, 2),
    ("exploration_time_s", "exploration time [s]", "s", 1.0, 1),
    ("traversed_distance_m", "distance [m]", "m", 1.0, 2),
    ("ate_t_mean_m", "ATE [cm]", "cm", 100.0, 2),
    ("wall_time_s", "wall time [s]", "s", 1.0, 1),
)
EXTRA_CSS = """
.status.timeout,.status.crashed,.status.not_run,.status.interrupted{background:#c0392b}
.status.time_limit{background:#b9770e}td pre{margin:0;max-height:18em;font-size:.8em}
"""


def group_label(slug: str) -> str:
    """The readable part of a settings slug (without its hash)."""
    return slug.rsplit("_", 1)[0] if "_" in slug else slug


def _png(fig) -> str:
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=DPI)
    finally:
        plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _figure(data: str, name: str, caption: str) -> str:
    return (
        f"<figure id='{name}'><img alt='{name}' src='data:image/png;base64,{data}'>"
        f"<figcaption><b>{name}</b>: {html.escape(caption)}</figcaption></figure>"
    )


def coverage_curves(out: Path, rows: list[dict]) -> dict:
    """(scenario, slug) -> list of (t, coverage) arrays from each run's coverage.csv."""
    curves: dict = {}
    for r in rows:
        if r["status"] in FAILED_STATUSES or r["status"] == "not_run":
            continue
        p = out / r["folder"] / "coverage.csv"
        if not p.is_file():
            continue
        try:
            samples = read_coverage_csv(p)
        except (OSError, ValueError, KeyError):
            continue
        t = np.array([s["sim_time_s"] for s in samples], dtype=float)
        c = np.array([s["coverage"] for s in samples], dtype=float)
        if len(t):
            curves.setdefault((r["scenario"], r["settings"]), []).append((t, c))
    return curves


def coverage_figure(curves: dict):
    """Coverage over simulated time: one panel per scenario, each group's runs thin and their
    mean (a finished run holds its last value) thick."""
    scenarios = sorted({s for s, _ in curves})
    fig, axes = plt.subplots(
        len(scenarios), 1, figsize=(9, 3.2 * len(scenarios) + 0.6), layout="constrained",
        squeeze=False,
    )  # fmt: skip
    for ax, scenario in zip(axes[:, 0], scenarios, strict=True):
        slugs = sorted(slug for s, slug in curves if s == scenario)
        for k, slug in enumerate(slugs):
            colour = plt.cm.tab10(k % 10)
            runs = curves[(scenario, slug)]
            t_end = max(t[-1] for t, _ in runs)
            grid = np.linspace(0.0, t_end, 200)
            for t, c in runs:
                ax.plot(t, 100 * c, "-", color=colour, lw=0.8, alpha=0.35)
            mean = np.mean([np.interp(grid, t, c, right=c[-1]) for t, c in runs], axis=0)
            ax.plot(grid, 100 * mean, "-", color=colour, lw=2.2,
                    label=f"{group_label(slug)} (n={len(runs)})")  # fmt: skip
        ax.set_ylim(0, 102)
        ax.set_ylabel("coverage [%]")
        ax.set_title(scenario)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    axes[-1, 0].set_xlabel("simulated time [s]")
    return fig


def box_figure(rows: list[dict], key: str, title: str, unit: str, scale: float):
    """One panel per scenario, one box per settings group (the runs' values as dots), or None
    when no run has the metric."""
    data: dict = {}
    for r in rows:
        v = (r.get("metrics") or {}).get(key)
        if v is None or not math.isfinite(v) or r["status"] in FAILED_STATUSES:
            continue
        data.setdefault(r["scenario"], {}).setdefault(r["settings"], []).append(v * scale)
    if not data:
        return None
    scenarios = sorted(data)
    fig, axes = plt.subplots(
        1, len(scenarios), figsize=(max(5.0, 3.6 * len(scenarios)), 4.2), layout="constrained",
        squeeze=False,
    )  # fmt: skip
    for ax, scenario in zip(axes[0], scenarios, strict=True):
        slugs = sorted(data[scenario])
        values = [data[scenario][s] for s in slugs]
        ax.boxplot(values, widths=0.5, showfliers=False)  # every run is drawn as a dot
        for k, v in enumerate(values, start=1):
            jitter = np.linspace(-0.08, 0.08, len(v)) if len(v) > 1 else np.zeros(1)
            ax.plot(k + jitter, v, "o", ms=4, color="tab:blue", alpha=0.7)
        ax.set_xticks(range(1, len(slugs) + 1), [group_label(s) for s in slugs], rotation=15,
                      fontsize=8)  # fmt: skip
        ax.set_title(scenario)
        ax.set_ylabel(unit)
        ax.grid(True, axis="y", alpha=0.3)
    fig.suptitle(title)
    return fig


def _mean_ci(stat: dict | None, scale: float, digits: int) -> str:
    if not stat or stat.get("mean") is None:
        return "–"
    text = f"{stat['mean'] * scale:.{digits}f}"
    if stat.get("ci95"):
        lo, hi = stat["ci95"]
        text += f" ± {(hi - lo) / 2 * scale:.{digits}f}"
    return text


def _status(s: str) -> str:
    e = html.escape(s)
    return f"<span class='status {e}'>{e}</span>"


def build_batch_report(
    out_dir, rows: list[dict], groups: list[dict], setting_names: list[str], command=None
) -> str:
    out = Path(out_dir)
    n_failed = sum(r["status"] in FAILED_STATUSES for r in rows)
    statuses: dict = {}
    for r in rows:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>hexdrake batch: {len(rows)} runs</title>",
        f"<style>{CSS}{EXTRA_CSS}</style></head><body>",
        f"<h1>hexdrake batch: {len(rows)} runs</h1>",
        "<p>" + ", ".join(f"{_status(k)} {v}" for k, v in sorted(statuses.items())) + "</p>",
    ]
    if command:
        import shlex

        parts.append(f"<p><code>{html.escape(shlex.join(command))}</code></p>")
    parts.append(
        "<p>Files: <a href='summary.csv'>summary.csv</a> (one row a run), "
        "<a href='summary.json'>summary.json</a> (per group: n, mean, std, 95 % confidence "
        "interval of every metric).</p>"
    )
    # groups
    head = ["scenario", "settings", "runs", "statuses"] + [t[1] for t in TABLE_METRICS]
    grows = []
    for g in groups:
        st = ", ".join(f"{k} {v}" for k, v in sorted(g["statuses"].items()))
        grows.append(
            [html.escape(g["scenario"]), html.escape(group_label(g["settings"])), str(g["runs"]),
             html.escape(st)]
            + [_mean_ci(g["metrics"].get(k), scale, d) for k, _, _, scale, d in TABLE_METRICS]
        )  # fmt: skip
    parts += [
        "<h2>Groups</h2><p>Mean ± half the 95 % confidence interval (Student's t) over the "
        "runs of each scenario and settings that did not fail.</p>",
        _table(head, grows, numeric_from=2),
    ]
    # plots
    parts.append("<h2>Plots</h2>")
    curves = coverage_curves(out, rows)
    if curves:
        parts.append(_figure(_png(coverage_figure(curves)), "coverage",
                             "Coverage over simulated time: each run thin, the group's mean "
                             "thick."))  # fmt: skip
    boxes = []
    for key, title, unit, scale in BOX_METRICS:
        fig = box_figure(rows, key, title, unit, scale)
        if fig is not None:
            boxes.append(_figure(_png(fig), key, f"{title} per scenario and settings: box plot "
                                 "of the runs, each run a dot."))  # fmt: skip
    if boxes:
        parts.append("<div class='row'>" + "".join(boxes) + "</div>")
    # runs
    rrows = []
    for r in rows:
        m = r.get("metrics") or {}
        link = out / r["folder"] / "report.html"
        name = html.escape(r["folder"])
        where = f"<a href='{name}/report.html'>{name}</a>" if link.is_file() else name
        rrows.append(
            [where, html.escape(r["scenario"]), html.escape(group_label(r["settings"])),
             str(r["seed"]), _status(r["status"])]
            + [_fmt(m.get(k), scale, d) for k, _, _, scale, d in TABLE_METRICS]
        )  # fmt: skip
    parts += [
        "<h2>Runs</h2>",
        _table(["folder", "scenario", "settings", "seed", "status"]
               + [t[1] for t in TABLE_METRICS], rrows, numeric_from=5),
    ]  # fmt: skip
    failed = [r for r in rows if r["status"] in FAILED_STATUSES]
    if failed:
        frows = [
            [html.escape(r["folder"]), _status(r["status"]), html.escape(r.get("error") or ""),
             f"<pre>{html.escape(r.get('log_tail') or '')}</pre>"]
            for r in failed
        ]  # fmt: skip
        parts += [
            f"<h2>Failed runs ({n_failed})</h2>",
            _table(["folder", "status", "error", "log tail"], frows, numeric_from=9),
        ]
    if setting_names:
        parts.append(
            "<p>Settings of a group: " + html.escape(", ".join(setting_names)) + "; a folder "
            "name is the settings that differ from the scenario's own plus a hash of all.</p>"
        )
    parts.append("</body></html>\n")
    return "\n".join(parts)


def _fmt(v, scale: float, digits: int) -> str:
    return "–" if v is None else f"{v * scale:.{digits}f}"


def write_batch_report(out_dir, rows, groups, setting_names, command=None) -> Path:
    out = Path(out_dir)
    return write_text(
        out / "report.html", build_batch_report(out, rows, groups, setting_names, command)
    )
