"""Plays a recorded run (`explore --log FILE.lcmlog`) back: without --meshcat prints the log's
channels, message counts, duration and the final status; with --meshcat shows the run in the
operator station's view (map, pose, path, goal, status) at --speed times real time, then keeps
the page until Ctrl-C."""

import argparse
import json
import sys
import time
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="FILE.lcmlog", help="an LCM event log of a run")
    parser.add_argument("--robot", default="robot", help="the robot's name (channel prefix)")
    parser.add_argument("--meshcat", action="store_true", help="play it back in Meshcat")
    parser.add_argument("--meshcat-port", type=int, default=None, metavar="PORT")
    parser.add_argument("--speed", type=float, default=4.0, help="times real time (--meshcat)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def main(args: argparse.Namespace) -> int:
    from hexdrake.runs.station import Station, log_robots, read_log

    if not Path(args.log).is_file():
        print(f"error: {args.log}: no such file", file=sys.stderr)
        return 2
    if not (args.speed > 0):
        print(f"error: --speed must be > 0, got {args.speed}", file=sys.stderr)
        return 2
    try:
        robots = log_robots(args.log, want=args.robot)
    except OSError as e:
        print(f"error: {args.log}: {e}", file=sys.stderr)
        return 2
    if robots and args.robot not in robots:
        print(f"error: {args.log}: no channel of robot {args.robot!r} (--robot); the log's "
              f"robots: {', '.join(robots)}", file=sys.stderr)  # fmt: skip
        return 2
    station = Station(robot=args.robot, answer=False)
    on_event = None
    view = None
    if args.meshcat:
        from hexdrake.runs.station_view import StationView

        view = StationView(port=args.meshcat_port)
        print(f"Meshcat: {view.url}", file=sys.stderr, flush=True)
        start = {"wall": None, "t": None, "drawn": 0.0}

        def on_event(ev):
            t = ev.timestamp / 1e6
            if start["wall"] is None:
                start["wall"], start["t"] = time.monotonic(), t
            ahead = (t - start["t"]) / args.speed - (time.monotonic() - start["wall"])
            if ahead > 0:
                time.sleep(ahead)
            if t - start["drawn"] >= 0.5:
                view.draw(station)
                start["drawn"] = t

    try:
        n = read_log(args.log, station, on_event)
    except OSError as e:
        print(f"error: {args.log}: {e}", file=sys.stderr)
        return 2
    if n == 0 and Path(args.log).stat().st_size > 0:
        print(f"error: {args.log}: no LCM event in it (not an LCM event log?)", file=sys.stderr)
        return 2
    summary = {"events": n, **station.summary()}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{args.log}: {n} events over {summary['duration_s']:.1f} s (simulated)")
        for ch, k in summary["channels"].items():
            print(f"  {ch:<24} {k:>7} messages")
        fs = summary["final_status"]
        if fs is not None:
            print(f"final status: {fs['mode']}, explored {fs['explored_area_m2']} m2, "
                  f"event {fs['event']!r}, operator {fs['operator_result']!r}")  # fmt: skip
    if view is not None:
        view.draw(station)
        try:
            print("replay over; Ctrl-C to close", file=sys.stderr, flush=True)
            while True:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
    return 0
