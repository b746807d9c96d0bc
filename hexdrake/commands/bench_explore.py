"""Per-module computational cost of an exploration run, the layout of thesis Table 4: update
rate, mean and max milliseconds per update, and share of the run's wall time, for localization,
elevation mapping (depth rendering included), exploration (goal selection and A*), and path
following + locomotion; the rest is the contact simulation and the other sensors."""

import argparse
import json
import sys

from hexdrake.commands import positive_seconds


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="chimney-small", help="scenario name or YAML")
    parser.add_argument("--fidelity", choices=("dynamic", "kinematic"), default=None)
    parser.add_argument(
        "--localization", choices=("truth", "tracking", "vo", "vo_fused"), default=None
    )
    parser.add_argument("--time-limit", type=float, default=60.0, help="simulated seconds")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")


def main(args: argparse.Namespace) -> int:
    from hexdrake.commands.progress import ProgressPrinter
    from hexdrake.diagrams.exploration import build_exploration_diagram
    from hexdrake.runs.exploration import ExplorationRun, RunOptions
    from hexdrake.scenarios import ScenarioError, load_scenario

    problem = positive_seconds("--time-limit", args.time_limit)
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    try:
        exp = build_exploration_diagram(
            load_scenario(args.scenario), source=args.localization, fidelity=args.fidelity
        )
    except (ScenarioError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    progress = ProgressPrinter()  # stderr: a bar on a terminal, else a line every 10 s
    m = ExplorationRun(exp, RunOptions(time_limit_s=args.time_limit, progress=progress)).run()
    m = m.metrics
    progress.close()
    print(
        f"{m['scenario']} ({m['fidelity']}, localization {m['localization']}): "
        f"{m['exploration_time_s']:.0f} s simulated in {m['wall_time_s']:.1f} s "
        f"(real-time factor {m['real_time_factor']})"
    )
    print(f"{'module':<30} {'rate [Hz]':>9} {'mean [ms]':>10} {'max [ms]':>9} {'wall':>7}")
    for name, mod in m["modules"].items():
        print(
            f"{name:<30} {mod.get('rate_hz', 0):>9} {mod.get('mean_ms', 0):>10} "
            f"{mod.get('max_ms', 0):>9} {mod['wall_share']:>7.1%}"
        )
    if args.json:
        print(json.dumps({k: m[k] for k in ("scenario", "fidelity", "localization",
                                            "exploration_time_s", "wall_time_s",
                                            "real_time_factor", "modules")}))  # fmt: skip
    return 0
