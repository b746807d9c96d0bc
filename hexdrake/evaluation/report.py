"""The run report: one self-contained HTML page per `--out` folder (report.html; no network, the
pictures embedded as data URIs) with the metrics, the pictures, the per-module timing (thesis
Table 4), the scenario as run, the command line and versions, and links to the other files.
Built from the folder's files alone, so `hexdrake report DIR` regenerates it.
"""

import base64
import csv
import html
import io
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

from hexdrake.atomic import write_text

PICTURES = (
    ("map.png", "The map: heights and cell classes, with the true and estimated paths."),
    ("trajectory.png", "Estimated against true path, and the position error over time."),
    (
        "errors.png",
        "Where the map differs from the truth: the cells behind map RMSE and misclassified.",
    ),  # fmt: skip
    ("coverage.png", "Coverage and explored area over simulated time."),
)
FILES = (
    ("replay.html", "Meshcat replay of the run (open in a browser)"),
    ("metrics.json", "all metrics"),
    ("map.npz", "the map file (hexdrake map show|convert; ElevationMap.load)"),
    ("trajectory_true.tum", "true trajectory (TUM)"),
    ("trajectory_est.tum", "estimated trajectory (TUM)"),
    ("coverage.csv", "coverage and explored area over time"),
    ("scenario.yaml", "the scenario as run (hexdrake explore --scenario FILE reruns it)"),
    ("run_info.json", "command line and versions"),
    ("diagram.svg", "the Drake diagram"),
    ("diagram.dot", "the Drake diagram (Graphviz source)"),
)
VERSIONED = ("hexdrake", "drake", "numpy", "scipy", "numba", "matplotlib", "opencv-python-headless")


# -- what the run leaves beside its outputs ------------------------------------------------------
def run_info(argv: list[str] | None = None) -> dict:
    """The command line, the time, the platform and the versions of the packages that decide the
    figures (and the git commit when hexdrake runs from a checkout)."""
    if argv is None:  # a script's own command line: `hexdrake ...` or `python x.py ...`
        name = Path(sys.argv[0]).name
        argv = (["hexdrake"] if name in ("hexdrake", "__main__.py") else [sys.argv[0]]) + sys.argv[
            1:
        ]
    versions = {"python": platform.python_version()}
    for name in VERSIONED:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    info = {
        "command": shlex.join(argv),
        "cwd": os.getcwd(),
        "finished_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
        "platform": platform.platform(),
        "versions": versions,
    }
    commit = _git_commit()
    if commit:
        info["git_commit"] = commit
    return info


def _git_commit() -> str | None:
    here = Path(__file__).resolve().parent
    try:
        r = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "--short=12", "HEAD"],
            capture_output=True, text=True, timeout=5,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    if r.returncode != 0:
        return None
    dirty = subprocess.run(
        ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
        capture_output=True, text=True, timeout=5,
    ).stdout.strip()  # fmt: skip
    return r.stdout.strip() + ("+edits" if dirty else "")


def write_coverage_csv(path, samples: list[dict]) -> Path:
    buf = io.StringIO()
    cols = ("sim_time_s", "wall_time_s", "coverage", "explored_area_m2")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for s in samples:
        w.writerow([f"{float(s.get(c, float('nan'))):.6g}" for c in cols])
    return write_text(path, buf.getvalue())


def read_coverage_csv(path) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def run_title(metrics: dict) -> str:
    seed = metrics.get("seed")
    return " | ".join(
        [
            str(metrics.get("scenario", "?")),
            f"seed {seed}" if seed is not None else "the scenario's seeds",
            str(metrics.get("status", "?")),
            f"{metrics.get('fidelity', '?')}, {metrics.get('localization', '?')} localization",
        ]
    )


def write_run_files(run, result, out_dir, *, checkpoint: bool = False) -> list[Path]:
    """The pictures beside write_outputs' files: map.png, and unless this is a checkpoint
    trajectory.png, errors.png, coverage.png, coverage.csv, scenario.yaml, run_info.json and
    report.html (from those files and result.metrics, which write_outputs writes last). After a
    run that ended in an error, a part that cannot be drawn is skipped with a note."""
    from hexdrake.evaluation import plots
    from hexdrake.evaluation.exploration import error_cells

    out = Path(out_dir)
    exp, m = run.exp, result.metrics
    title = run_title(m)
    t_true, p_true, _ = result.true_trajectory
    t_est, p_est, _ = result.est_trajectory
    layers = result.map_layers
    has_map = min(layers.shape, default=0) > 0
    samples = result.extras.get("progress", [])

    def map_png():
        fig = plots.map_figure(
            layers,
            true_xy=p_true if len(t_true) else None,
            est_xy=p_est if len(t_est) else None,
            waypoints=result.waypoints,
            title=title,
        )
        return plots.save_figure(fig, out / "map.png")

    def errors_png():
        cells = error_cells(layers, run.truth, run.reachable)
        return plots.save_figure(
            plots.errors_figure(layers, cells, title=title), out / "errors.png"
        )

    def trajectory_png():
        fig = plots.trajectory_figure(result.true_trajectory, result.est_trajectory, title=title)
        return plots.save_figure(fig, out / "trajectory.png")

    def coverage_png():
        return plots.save_figure(plots.coverage_figure(samples, title=title), out / "coverage.png")

    def scenario_yaml():
        from hexdrake.scenarios import scenario_as_run_yaml

        text = scenario_as_run_yaml(exp.scenario, exp.fidelity, exp.source)
        return write_text(out / "scenario.yaml", text)

    def info_json():
        info = run_info(getattr(run.options, "command", None))
        return write_text(out / "run_info.json", json.dumps(info, indent=2) + "\n")

    def report_html():
        # the caller writes replay.html when the run had a Meshcat (hexdrake explore --out does)
        replay = True if exp.meshcat is not None else None
        return write_report(out, replay=replay, metrics=m)

    parts = [map_png] if has_map else []
    if not checkpoint:
        parts += [errors_png] if has_map else []
        parts += [
            trajectory_png,
            lambda: write_coverage_csv(out / "coverage.csv", samples),
            coverage_png,
            scenario_yaml,
            info_json,
            report_html,
        ]
    written = []
    for part in parts:
        try:
            written.append(part())
        except Exception as e:
            if m.get("status") != "error":
                raise
            print(f"note: after the run's error, skipped a report part: {e}", file=sys.stderr)
    return written


# -- the page -------------------------------------------------------------------------------------
def _fmt(v, unit: str = "", scale: float = 1.0, digits: int = 3) -> str:
    """A metric for the page: integers as they are, floats scaled and rounded, None as a dash."""
    if v is None:
        return "–"
    if isinstance(v, bool) or not isinstance(v, int | float):
        return html.escape(str(v))
    s = str(v) if isinstance(v, int) and scale == 1.0 else f"{v * scale:.{digits}f}"
    return f"{s} {unit}".strip()


METRIC_ROWS = (
    # key, label, unit, scale, digits
    ("status", "status", "", 1.0, 0),
    ("exploration_time_s", "exploration time", "s", 1.0, 1),
    ("traversed_distance_m", "traversed distance", "m", 1.0, 2),
    ("explored_area_m2", "explored area", "m²", 1.0, 2),
    ("reachable_area_m2", "truly reachable area", "m²", 1.0, 2),
    ("coverage", "coverage", "", 1.0, 3),
    ("map_rmse_m", "map RMSE (walkable ground)", "cm", 100.0, 2),
    ("map_rmse_all_m", "map RMSE (every known cell)", "cm", 100.0, 2),
    ("misclassified_fraction", "misclassified", "", 1.0, 3),
    ("untraversable_entries", "untraversable entries", "", 1.0, 0),
    ("falls", "falls", "", 1.0, 0),
    ("wall_time_s", "wall time", "s", 1.0, 1),
    ("real_time_factor", "real-time factor", "", 1.0, 2),
)

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:2em auto;
max-width:1250px;padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em;margin-bottom:.2em}h2{margin-top:1.6em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:.25em .7em}
th{background:#f3f3f3;text-align:left}td.n{text-align:right;font-variant-numeric:tabular-nums}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #ddd}
figcaption{color:#555;font-size:.95em}pre{background:#f7f7f7;padding:.8em;overflow:auto;
font-size:.85em;border:1px solid #e3e3e3}code{background:#f3f3f3;padding:0 .2em}
.row{display:flex;gap:2.5em;flex-wrap:wrap;align-items:flex-start}.row h3{margin-top:0}
.status{display:inline-block;padding:.1em .6em;border-radius:.8em;color:#fff;background:#777}
.status.complete{background:#2e8b3e}.status.fell,.status.error,.status.stuck{background:#c0392b}
"""


def _table(head: list[str], rows: list[list[str]], numeric_from: int = 1) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in head)
    body = []
    for r in rows:
        cells = "".join(
            f'<td class="n">{c}</td>' if k >= numeric_from else f"<td>{c}</td>"
            for k, c in enumerate(r)
        )
        body.append(f"<tr>{cells}</tr>")
    return f"<table><tr>{h}</tr>{''.join(body)}</table>"


def build_report(out_dir, replay: bool | None = None, metrics: dict | None = None) -> str:
    """The HTML text of report.html from the files in out_dir and the metrics (default: its
    metrics.json). `replay`: link replay.html (None: if the file is there; a run writes it after
    the report)."""
    out = Path(out_dir)
    if replay is None:
        replay = (out / "replay.html").is_file()
    mpath = out / "metrics.json"
    if metrics is not None:
        m = metrics
    elif not mpath.is_file():
        raise FileNotFoundError(f"{out}: no metrics.json (not the --out folder of a run?)")
    else:
        try:
            m = json.loads(mpath.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{mpath}: not valid JSON ({e})") from e
        if not isinstance(m, dict):
            raise ValueError(
                f"{mpath}: not a run's metrics (a JSON object), but a {type(m).__name__}"
            )
    info = {}
    if (out / "run_info.json").is_file():
        try:
            info = json.loads((out / "run_info.json").read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{out / 'run_info.json'}: not valid JSON ({e})") from e
        if not isinstance(info, dict):
            info = {}  # the run's facts are optional: the report goes on without them
    status = str(m.get("status", "?"))
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>hexdrake run: {html.escape(run_title(m))}</title>",
        f"<style>{CSS}</style></head><body>",
        f"<h1>hexdrake run: {html.escape(str(m.get('scenario', '?')))} "
        f"<span class='status {html.escape(status)}'>{html.escape(status)}</span></h1>",
        f"<p>{html.escape(run_title(m))}</p>",
    ]
    if info.get("command"):
        parts.append(f"<p><code>{html.escape(info['command'])}</code></p>")
    if replay:
        parts.append("<p><a href='replay.html'>Open the replay (replay.html)</a></p>")
    # metrics
    rows = []
    for key, label, unit, scale, digits in METRIC_ROWS:
        if key in m:
            v = m[key]
            rows.append([label, _fmt(v, unit, scale, digits) if key != "status" else v])
    if "seed" in m:
        rows.insert(1, ["seed (--seed)", _fmt(m["seed"])])
    parts += ["<h2>Metrics</h2><div class='row'><div>", _table(["metric", "value"], rows), "</div>"]
    for key, heading in (("slam", "SLAM back end"), ("loop_closure", "Loop closure")):
        sub = m.get(key)
        if isinstance(sub, dict) and sub:  # flat figures; nested counts (rejected by reason) too
            srows = []
            for k, v in sub.items():
                if isinstance(v, dict):
                    srows += [[html.escape(f"{k}: {r}"), _fmt(n)] for r, n in v.items()]
                else:
                    srows.append([html.escape(k.replace("_", " ")), _fmt(v)])
            parts += [f"<div><h3>{heading}</h3>", _table(["", "value"], srows), "</div>"]
    parts.append("</div>")
    # pictures
    pics = [(name, cap) for name, cap in PICTURES if (out / name).is_file()]
    if pics:
        parts.append("<h2>Pictures</h2>")
    for name, cap in pics:
        data = base64.b64encode((out / name).read_bytes()).decode("ascii")
        parts.append(
            f"<figure id='{name[:-4]}'><img alt='{name}' src='data:image/png;base64,{data}'>"
            f"<figcaption><b>{name}</b>: {html.escape(cap)}</figcaption></figure>"
        )
    # modules
    mods = m.get("modules") or {}
    if mods:
        mrows = [
            [
                html.escape(name),
                _fmt(mod.get("rate_hz"), "", 1.0, 1) if "rate_hz" in mod else "",
                _fmt(mod.get("mean_ms"), "", 1.0, 2) if "mean_ms" in mod else "",
                _fmt(mod.get("max_ms"), "", 1.0, 1) if "max_ms" in mod else "",
                f"{100 * mod.get('wall_share', 0.0):.1f} %",
                html.escape(", ".join(mod.get("systems", []))),
            ]
            for name, mod in mods.items()
        ]
        parts += [
            "<h2>Per-module timing (thesis Table 4)</h2>",
            _table(["module", "rate [Hz]", "mean [ms]", "max [ms]", "share of wall time",
                    "systems"], mrows),
        ]  # fmt: skip
    # files
    frows = [
        [f"<a href='{n}'>{n}</a>", html.escape(d)]
        for n, d in FILES
        # replay.html and, when the metrics come from memory, metrics.json are written after
        if (out / n).is_file()
        or (n == "replay.html" and replay)
        or (n == "metrics.json" and metrics is not None)
    ]
    frows += [
        [f"<a href='{p.name}'>{p.name}</a>", "map saved from the Meshcat button"]
        for p in sorted(out.glob("*.hxmap"))
    ]
    parts += ["<h2>Files</h2>", _table(["file", "what"], frows, numeric_from=9)]
    # scenario and run
    if (out / "scenario.yaml").is_file():
        parts += [
            "<h2>Scenario as run</h2><details><summary>scenario.yaml</summary>",
            f"<pre>{html.escape((out / 'scenario.yaml').read_text())}</pre></details>",
        ]
    if info:
        irows = [[k, html.escape(str(info[k]))] for k in ("command", "cwd", "finished_utc",
                 "platform", "git_commit") if k in info]  # fmt: skip
        irows += [[f"version: {k}", html.escape(v)] for k, v in info.get("versions", {}).items()]
        parts += ["<h2>Run</h2>", _table(["", ""], irows, numeric_from=9)]
    parts.append("</body></html>\n")
    return "\n".join(parts)


def write_report(out_dir, replay: bool | None = None, metrics: dict | None = None) -> Path:
    out = Path(out_dir)
    return write_text(out / "report.html", build_report(out, replay, metrics))
