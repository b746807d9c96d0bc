"""Walk the PhantomX hexapod under a constant velocity command [--vx, --wz] (thesis 5.3 tripod gait)
in the dynamic simulation, then print the walk's figures (speed, drift, turn, clearance, falls).

With --json the last line printed is one JSON object. --meshcat serves the live 3D view (its URL
is printed); --record FILE.html saves a self-contained Meshcat replay of the run.
"""

import argparse
import json
import sys

from hexdrake.commands import int_at_least, nonnegative_float


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scenario",
        default=None,
        help="built-in scenario name or YAML path (default: the --terrain name, else 'flat')",
    )
    parser.add_argument(
        "--terrain",
        default=None,
        help="terrain kind overriding the scenario's (flat, blocks, corridor, chimney, yard, tunnel)",
    )
    parser.add_argument("--vx", type=float, default=0.1, help="forward speed command, m/s")
    parser.add_argument("--wz", type=float, default=0.0, help="yaw rate command, rad/s")
    parser.add_argument("--duration", type=float, default=30.0, help="simulated time, s")
    parser.add_argument("--seed", type=int_at_least(0), default=None, help="terrain generator seed")
    parser.add_argument(
        "--meshcat", action="store_true", help="serve Meshcat on localhost, print its URL"
    )
    parser.add_argument(
        "--meshcat-host",
        default=None,
        metavar="HOST",
        help="serve Meshcat on the address you name instead of localhost (reachable by anyone "
        "who can reach that address); implies --meshcat",
    )
    parser.add_argument("--record", metavar="FILE.html", help="save a Meshcat HTML replay")
    parser.add_argument(
        "--realtime",
        type=nonnegative_float,
        default=None,
        help="target real-time rate (default: scenario's)",
    )
    parser.add_argument(
        "--open-loop",
        action="store_true",
        help="turn off the driver's IMU levelling and heading hold (pure motion gait)",
    )
    parser.add_argument("--json", action="store_true", help="end with one JSON line of results")


def load_walk_scenario(args: argparse.Namespace):
    """The scenario the flags describe (shared by the walk and bench commands)."""
    from hexdrake.scenarios import load_scenario

    scenario = load_scenario(args.scenario or args.terrain or "flat")
    if args.terrain:
        scenario.terrain.kind = args.terrain
        scenario.terrain.heightfield = ""
    if getattr(args, "seed", None) is not None:
        scenario.terrain.seed = args.seed
    return scenario


def main(args: argparse.Namespace) -> int:
    from hexdrake.scenarios import ScenarioError

    try:
        scenario = load_walk_scenario(args)
    except (ScenarioError, ValueError) as e:
        print(f"hexdrake walk: {e}", file=sys.stderr)
        return 2
    if args.record:  # found now, not after the walk
        from pathlib import Path

        record = Path(args.record)
        folder = record.parent if str(record.parent) else Path(".")
        if record.is_dir() or not folder.is_dir():
            print(f"hexdrake walk: --record {record}: needs a file in an existing folder",
                  file=sys.stderr)  # fmt: skip
            return 2
    if args.realtime is not None:
        scenario.simulation.realtime_rate = args.realtime
    if args.open_loop:
        scenario.robot.gait.level_gain = 0.0
        scenario.robot.gait.heading_gain = 0.0

    from hexdrake.runs.walk import simulate_walk

    meshcat = None
    show = args.meshcat or args.meshcat_host is not None
    if show or args.record:  # only to record: loopback on a free port, quiet
        from hexdrake.runs.meshcat import open_meshcat

        meshcat = open_meshcat(show=show, host=args.meshcat_host)
        if show:
            print(f"Meshcat: {meshcat.web_url()}", flush=True)
    try:
        metrics, _ = simulate_walk(
            scenario,
            [args.vx, args.wz],
            args.duration,
            meshcat=meshcat,
            record=bool(args.record),
        )
    except ValueError as e:
        print(f"hexdrake walk: {e}", file=sys.stderr)
        return 2
    if args.record:
        import numpy as np

        from hexdrake.atomic import write_text

        # The replay opens with the camera behind the robot's start, looking at it.
        x, y, yaw = scenario.robot.start
        target = np.array([x, y, 0.1])
        back = np.array([-np.cos(yaw), -np.sin(yaw), 0.0])
        meshcat.SetCameraPose(target + 0.9 * back + [0.0, 0.0, 0.6], target)
        write_text(args.record, meshcat.StaticHtml())
    result = {
        "scenario": scenario.name,
        "terrain": scenario.terrain.kind,
        "seed": scenario.terrain.seed,
        "vx_cmd": args.vx,
        "wz_cmd": args.wz,
        "open_loop": bool(args.open_loop),
        **metrics,
    }
    if args.record:
        result["record"] = args.record
    width = max(len(k) for k in result)
    for key, value in result.items():
        shown = f"{value:.4f}" if isinstance(value, float) else str(value)
        print(f"{key:<{width}}  {shown}")
    if args.json:
        print(json.dumps(result))
    return 1 if metrics["fell"] else 0
