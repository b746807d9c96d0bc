"""Many explorations in parallel on Ray, on this machine or a cluster, with a report to look at.

The cross product of --scenarios, --seeds, --localization, --fidelity and --robots is the run
set; --set KEY=VALUE changes a scenario key for every run (checked against the schema before
anything starts). One Ray task per run, each in its own process with one thread. Each run's
usual outputs go to DIR/runs/<scenario>/<settings>/seed<k>/; running the same command again
skips the runs whose folder holds a final metrics.json. At the end DIR/summary.csv (one row a
run), DIR/summary.json (per group: n, mean, std, 95 % confidence interval of every metric) and
DIR/report.html (one self-contained page). Without --address Ray starts here with --workers CPUs,
listening on 127.0.0.1 only; with it the batch joins that Ray cluster (`ray start --head` on the
head node, `ray start --address HEAD:6379` on the others).
"""

import argparse
import json
import math
import sys
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scenarios", required=True, metavar="A,B",
        help="comma-separated built-in scenario names or YAML paths",
    )  # fmt: skip
    parser.add_argument(
        "--seeds", required=True, metavar="SEEDS",
        help="seeds as ranges and lists: 1-10, 13,21,34,55,89 (each reseeds all sensor noise, "
        "as explore --seed)",
    )  # fmt: skip
    parser.add_argument(
        "--localization", default=None, metavar="L,L",
        help="pose sources to compare: truth, tracking, vo, vo_fused; a tracked robot: lidar, "
        "odometry (default: the scenario's)",
    )  # fmt: skip
    parser.add_argument(
        "--fidelity", default=None, metavar="F,F",
        help="dynamic and/or kinematic (default: the scenario's, normally dynamic)",
    )  # fmt: skip
    parser.add_argument(
        "--robots", default="1", metavar="N,N",
        help="robots per run: 1, or a team (at the run's --fidelity; the team's metrics.json)",
    )  # fmt: skip
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", dest="sets",
        help="override a scenario key for all runs, e.g. mapping.resolution=0.1 (repeatable)",
    )  # fmt: skip
    parser.add_argument("--out", required=True, metavar="DIR", help="folder of the batch")
    parser.add_argument(
        "--workers", type=int, default=None, metavar="N",
        help="runs at a time (default: all cores here; on a cluster its CPUs)",
    )  # fmt: skip
    parser.add_argument(
        "--address", default=None, metavar="auto|HOST:PORT",
        help="join this Ray cluster instead of starting Ray here",
    )  # fmt: skip
    parser.add_argument(
        "--timeout-s", type=float, default=None, metavar="T",
        help="wall seconds a run may take; past it the run stops and is recorded as failed",
    )  # fmt: skip
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


class BatchProgress:
    """The batch's progress: runs done / failed / running of the total, and an estimate of the
    rest from the pace so far. A bar redrawn in place on a terminal, else a line every 10 s."""

    def __init__(self, stream=None, every_s: float = 10.0, width: int = 24):
        self.stream = stream if stream is not None else sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty())
        self.every_s = every_s
        self.width = width
        self._last = -math.inf
        self._shown = None
        self._drawn = False

    def line(self, s: dict) -> str:
        from hexdrake.commands.progress import format_duration

        total, todo = s["total"], s["todo"]
        done = s["completed"] + s["failed"]
        frac = (s["skipped"] + done) / total if total else 1.0
        k = int(round(self.width * frac))
        eta = s["elapsed_s"] / done * (todo - done) if done else float("nan")
        parts = [
            f"[{'#' * k}{'.' * (self.width - k)}] {s['skipped'] + done}/{total} runs",
            f"done {s['completed']}",
            f"failed {s['failed']}",
            f"running {s['running']}",
        ]
        if s["skipped"]:
            parts.append(f"skipped {s['skipped']} (done before)")
        parts += [f"wall {format_duration(s['elapsed_s'])}", f"ETA {format_duration(eta)}"]
        return "  ".join(parts)

    def __call__(self, s: dict) -> None:
        key = (s["completed"], s["failed"])
        now = time.perf_counter()
        if self.tty:
            self.stream.write("\r" + self.line(s) + "\x1b[K")
            self._drawn = True
        elif key != self._shown or now - self._last >= self.every_s:
            self.stream.write(self.line(s) + "\n")
            self._last, self._shown = now, key
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()


def _error(text: str) -> int:
    print(f"error: {text}", file=sys.stderr)
    return 2


def main(args: argparse.Namespace) -> int:
    wall0 = time.perf_counter()
    from hexdrake.runs.batch import (
        FIDELITIES,
        LOCALIZATIONS,
        BatchError,
        parse_list,
        parse_robots,
        parse_seeds,
        parse_sets,
        plan_batch,
        run_batch,
    )
    from hexdrake.runs.outputs import OutputDirError
    from hexdrake.scenarios import ScenarioError

    if args.workers is not None and args.workers < 1:
        return _error(f"--workers must be at least 1, got {args.workers}")
    if args.timeout_s is not None and not (math.isfinite(args.timeout_s) and args.timeout_s > 0):
        return _error(
            f"--timeout-s must be a positive number of wall seconds, got {args.timeout_s}"
        )
    try:  # everything is checked before Ray starts or any run is laid out
        plan = plan_batch(
            [s.strip() for s in args.scenarios.split(",") if s.strip()],
            parse_seeds(args.seeds),
            localizations=parse_list("--localization", args.localization, LOCALIZATIONS)
            if args.localization
            else None,
            fidelities=parse_list("--fidelity", args.fidelity, FIDELITIES)
            if args.fidelity
            else None,
            robots=parse_robots(args.robots),
            overrides=parse_sets(args.sets),
        )
    except (BatchError, ScenarioError) as e:
        return _error(str(e))
    if not plan.runs:
        return _error("--scenarios: no scenario given")
    progress = None if args.quiet else BatchProgress()
    command = getattr(args, "command_line", None)
    try:
        result = run_batch(
            plan, args.out, workers=args.workers, address=args.address,
            timeout_s=args.timeout_s, progress=progress, command=command, wall0=wall0,
        )  # fmt: skip
    except (BatchError, OutputDirError) as e:
        return _error(str(e))
    except KeyboardInterrupt:
        if progress is not None:
            progress.close()
        print("\nhexdrake batch: interrupted; the same command resumes it", file=sys.stderr)
        return 130
    if progress is not None:
        progress.close()
    where = (
        "written by the workers straight into --out"
        if not result.shipped
        else f"{result.shipped} runs' files sent back to this machine"
    )
    print(
        f"{result.runs} runs: {result.completed} done now, {result.failed} failed, "
        f"{result.skipped} done before; {result.wall_time_s:.1f} s "
        f"(runs {result.runs_wall_time_s:.1f} s; {where if result.completed + result.failed else 'nothing run'})"
    )
    print(f"wrote {result.summary_csv}, {result.summary_json}, {result.report_html}")
    if args.json:
        print(json.dumps(result.json()))
    return 1 if result.failed else 0
