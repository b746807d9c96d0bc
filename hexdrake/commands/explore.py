"""Autonomous frontier exploration of a scenario (thesis 4.1): the hexapod maps the unknown
terrain, picks the nearest frontier by A* path cost, walks there, and repeats until no reachable
frontier is left. Prints a progress line and a summary table; --out writes metrics.json,
map.npz, map.png, trajectory_true.tum, trajectory_est.tum, replay.html and diagram.svg.
"""

import argparse
import json
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scenario", required=True, help="built-in scenario name (models/scenarios) or a YAML path"
    )
    parser.add_argument("--seed", type=int, default=None, help="seed of all sensor noise")
    parser.add_argument(
        "--localization",
        choices=("truth", "tracking", "vo", "vo_fused"),
        default=None,
        help="pose source (default: the scenario's, normally tracking)",
    )
    parser.add_argument(
        "--fidelity",
        choices=("dynamic", "kinematic"),
        default=None,
        help="dynamic contact simulation (default) or kinematic walker",
    )
    parser.add_argument("--time-limit", type=float, default=None, help="simulated seconds")
    parser.add_argument("--meshcat", action="store_true", help="live view in the browser")
    parser.add_argument(
        "--realtime-rate",
        type=float,
        default=0.0,
        help="pace the simulation at this multiple of real time (0: as fast as possible)",
    )
    parser.add_argument("--out", default=None, help="folder for the outputs")
    parser.add_argument("--json", action="store_true", help="print metrics as the last line")
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def _progress(figures: dict) -> None:
    t, limit = figures["sim_time_s"], figures["time_limit_s"]
    n = 30
    k = int(n * min(1.0, t / limit)) if limit else 0
    print(
        f"\r[{'#' * k}{'.' * (n - k)}] t={t:7.1f}s  explored={figures['explored_area_m2']:7.2f} m2"
        f"  coverage={figures['coverage']:6.1%}",
        end="",
        file=sys.stderr,
        flush=True,
    )


def _frame_terrain(meshcat, extent) -> None:
    """Points the Meshcat camera at the terrain from above and behind its -y side."""
    import numpy as np

    xmin, ymin, xmax, ymax = extent
    c = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2, 0.0])
    span = max(xmax - xmin, ymax - ymin)
    meshcat.SetCameraPose(c + np.array([0.0, -0.75 * span, 0.9 * span]), c)


def summary_table(m: dict) -> str:
    rows = [
        ("status", m["status"]),
        ("exploration time [s]", f"{m['exploration_time_s']:.1f}"),
        ("traversed distance [m]", f"{m['traversed_distance_m']:.2f}"),
        ("explored area [m2]", f"{m['explored_area_m2']:.2f}"),
        ("coverage", f"{m['coverage']:.3f}"),
        ("map RMSE [m]", m["map_rmse_m"]),
        ("misclassified fraction", m["misclassified_fraction"]),
        ("untraversable entries", m["untraversable_entries"]),
        ("falls", m["falls"]),
        ("wall time [s]", f"{m['wall_time_s']:.1f}"),
        ("real-time factor", m["real_time_factor"]),
    ]
    w = max(len(r[0]) for r in rows)
    lines = [f"{k:<{w}}  {v}" for k, v in rows]
    lines.append("")
    lines.append(f"{'module':<30} {'rate [Hz]':>9} {'mean [ms]':>10} {'max [ms]':>9} {'wall':>7}")
    for name, mod in m["modules"].items():
        lines.append(
            f"{name:<30} {mod.get('rate_hz', 0):>9} {mod.get('mean_ms', 0):>10} "
            f"{mod.get('max_ms', 0):>9} {mod['wall_share']:>7.1%}"
        )
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    from pathlib import Path

    from hexdrake.diagrams.exploration import build_exploration_diagram
    from hexdrake.runs.exploration import ExplorationRun, RunOptions, write_outputs
    from hexdrake.scenarios import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.seed is not None:
        s = scenario.sensors
        for k, sensor in enumerate((s.imu, s.gnss, s.tracking, s.reference)):
            sensor.seed = 1000 * args.seed + k
    meshcat = None
    if args.meshcat or args.out:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
        if args.meshcat:
            print(f"Meshcat: {meshcat.web_url()}", file=sys.stderr)
    try:
        exp = build_exploration_diagram(
            scenario, meshcat=meshcat, source=args.localization, fidelity=args.fidelity
        )
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    options = RunOptions(
        time_limit_s=args.time_limit,
        out_dir=args.out,
        progress=None if args.quiet else _progress,
    )
    run = ExplorationRun(exp, options)
    run.simulator.set_target_realtime_rate(args.realtime_rate)
    if meshcat is not None:
        _frame_terrain(meshcat, exp.station.terrain.extent)
        exp.robot_visualizer.StartRecording()
    result = run.run()
    if not args.quiet:
        print(file=sys.stderr)
    if meshcat is not None:
        exp.robot_visualizer.StopRecording()
        exp.robot_visualizer.PublishRecording()
        # The final map, waypoints and paths as static objects in the replay.
        exp.visualizer.ForcedPublish(exp.visualizer.GetMyContextFromRoot(run.context))
        exp.visualizer.draw_map(run.live_map().snapshot())
    if args.out:
        out = Path(args.out)
        written = write_outputs(run, result, out)
        (out / "replay.html").write_text(meshcat.StaticHtml())
        written.append(out / "replay.html")
        print(f"wrote {', '.join(p.name for p in written)} to {out}", file=sys.stderr)
    print(summary_table(result.metrics))
    if args.json:
        print(json.dumps(result.metrics))
    return 0
