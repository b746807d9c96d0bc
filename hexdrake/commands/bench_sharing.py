"""Map sharing's figures (issue 13, the thesis's setting: an 18 x 18 m window of 15 cm cells,
under 100 kbit/s): an exploration is recorded (kinematic, mapping.resolution 0.15 unless said
otherwise; the robot's map, pose and path at every map update) and played through the sender
and a station, losslessly and with --loss of the messages dropped in both directions: the map
channel's mean and peak (worst 1 s) kbit/s of simulated time, pose + path + status kbit/s, the
station's height error and class mismatch against the robot over the cells both know, and under
loss the simulated seconds after the last loss until the maps agree."""

import argparse
import json
import sys

from hexdrake.commands import positive_seconds


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="corridor", help="scenario name or YAML")
    parser.add_argument("--fidelity", choices=("dynamic", "kinematic"), default="kinematic")
    parser.add_argument("--localization", choices=("truth", "tracking", "vo", "vo_fused"),
                        default=None)  # fmt: skip
    parser.add_argument("--resolution", type=float, default=0.15, help="mapping.resolution, m")
    parser.add_argument("--c-min", type=int, default=3,
                        help="mapping.c_min, cells of the smallest frontier cluster (default 3: "
                        "with the 7.5 cm default of 5, a run at 15 cm stops within seconds)")  # fmt: skip
    parser.add_argument("--window", type=float, default=18.0, help="sharing.window_m, m")
    parser.add_argument("--time-limit", type=float, default=600.0, help="simulated seconds")
    parser.add_argument("--loss", type=float, default=0.1, help="fraction dropped (0: none)")
    parser.add_argument("--seed", type=int, default=0, help="of the losses")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")


def main(args: argparse.Namespace) -> int:
    import copy
    import math
    import time

    import numpy as np

    from hexdrake.commands.progress import ProgressPrinter
    from hexdrake.diagrams.exploration import build_exploration_diagram
    from hexdrake.runs.exploration import ExplorationRun, RunOptions
    from hexdrake.scenarios import ScenarioError, load_scenario
    from hexdrake.sharing.stream import Frame, play

    if not (0 <= args.loss < 1) or not (args.resolution > 0 and math.isfinite(args.resolution)):
        print(f"error: --loss must be in [0, 1) and --resolution > 0, got {args.loss}, "
              f"{args.resolution}", file=sys.stderr)  # fmt: skip
        return 2
    problem = positive_seconds("--time-limit", args.time_limit)
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    try:
        s = load_scenario(args.scenario)
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    s.mapping.resolution = args.resolution
    s.mapping.c_min = args.c_min
    s.sharing.window_m = args.window
    params = s.sharing.validate()
    exp = build_exploration_diagram(s, source=args.localization, fidelity=args.fidelity)
    progress = ProgressPrinter()
    run = ExplorationRun(
        exp, RunOptions(time_limit_s=args.time_limit, progress=progress, chunk_s=params.map_period_s)
    )  # fmt: skip
    frames = []
    d = exp.diagram

    def record(r):
        ctx = r.context
        status = d.GetOutputPort("exploration_status").Eval(ctx)
        frames.append(Frame(
            ctx.get_time(), copy.deepcopy(r.live_map()),
            d.GetOutputPort("pose_estimate").Eval(ctx).translation().copy(),
            np.asarray(d.GetOutputPort("path").Eval(ctx), dtype=float).reshape(-1, 2),
            status.get("mode", ""),
        ))  # fmt: skip

    run.chunk_hooks.append(record)
    m = run.run().metrics
    progress.close()
    record(run)
    w0 = time.perf_counter()
    runs = [play(frames, params, 0.0)]
    if args.loss > 0:
        runs.append(play(frames, params, args.loss, seed=args.seed))
    wall = time.perf_counter() - w0
    base = runs[0]
    out = {
        "scenario": s.name,
        "fidelity": m["fidelity"],
        "localization": m["localization"],
        "status": m["status"],
        "exploration_time_s": m["exploration_time_s"],
        "explored_area_m2": m["explored_area_m2"],
        "window_m": params.window_m,
        "resolution_m": s.mapping.resolution,
        "c_min": s.mapping.c_min,
        "mean_kbps": base["mean_kbps"],
        "peak_kbps": base["peak_kbps"],
        "other_kbps": base["other_kbps"],
        "max_height_error_m": base["max_height_error_m"],
        "class_mismatch_fraction": base["class_mismatch_fraction"],
        "loss": runs[-1]["loss"],
        "converged_s": runs[-1]["converged_s"],
        "runs": runs,
        "sharing_wall_s": round(wall, 2),
    }
    print(f"{s.name} ({m['fidelity']}, {m['localization']}): {m['status']} after "
          f"{m['exploration_time_s']:.0f} s, {m['explored_area_m2']:.1f} m2 at "
          f"{s.mapping.resolution} m, window {params.window_m} m")  # fmt: skip
    print(f"{'loss':>5} {'mean kbit/s':>12} {'peak kbit/s':>12} {'other kbit/s':>13} "
          f"{'height err [m]':>15} {'class mismatch':>15} {'converged [s]':>14}")  # fmt: skip
    for r in runs:
        print(f"{r['loss']:>5} {r['mean_kbps']:>12} {r['peak_kbps']:>12} {r['other_kbps']:>13} "
              f"{r.get('max_height_error_m', '-'):>15} {r.get('class_mismatch_fraction', '-'):>15} "
              f"{'-' if r['converged_s'] is None else r['converged_s']:>14}")  # fmt: skip
    if args.json:
        print(json.dumps(out))
    return 0
