"""Autonomous frontier exploration of a scenario (thesis 4.1): the hexapod maps the unknown
terrain, picks the nearest frontier by A* path cost, walks there, and repeats until no reachable
frontier is left. Prints a progress line and a summary table; --out writes metrics.json,
map.npz, map.png, trajectory_true.tum, trajectory_est.tum, replay.html and diagram.svg, and a
checkpoint of them (not the replay) every --checkpoint-s simulated seconds. Ctrl-C or SIGTERM
stops the run at the next step and writes the outputs for the time reached (status
interrupted); a second Ctrl-C aborts at once.
"""

import argparse
import json
import math
import signal
import sys
from pathlib import Path

from hexdrake.commands import explore_meshcat, nonnegative_float, positive_seconds


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scenario", required=True, help="built-in scenario name (models/scenarios) or a YAML path"
    )
    parser.add_argument("--seed", type=int, default=None, help="seed of all sensor noise")
    parser.add_argument(
        "--localization",
        choices=("truth", "tracking", "vo", "vo_fused", "lidar", "odometry"),
        default=None,
        help="pose source (default: the scenario's, normally tracking; tracked robot: lidar, "
        "odometry or truth)",
    )
    parser.add_argument(
        "--fidelity",
        choices=("dynamic", "kinematic"),
        default=None,
        help="dynamic contact simulation (default) or kinematic walker",
    )
    parser.add_argument("--time-limit", type=float, default=None, help="simulated seconds")
    parser.add_argument(
        "--meshcat", action="store_true", help="live view in the browser (on localhost)"
    )
    parser.add_argument(
        "--meshcat-host",
        default=None,
        metavar="HOST",
        help="serve the live view on the address you name instead of localhost (anyone who can "
        "reach that address can watch and press the buttons); implies --meshcat",
    )
    parser.add_argument(
        "--keep-serving",
        action="store_true",
        help="after the run keep the Meshcat page (and its buttons) alive until Ctrl-C; implies "
        "--meshcat",
    )
    parser.add_argument(
        "--realtime-rate",
        type=nonnegative_float,
        default=0.0,
        help="pace the simulation at this multiple of real time (0: as fast as possible)",
    )
    parser.add_argument("--out", default=None, help="folder for the outputs")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="--out may hold a previous run: its files are removed before this run starts",
    )
    parser.add_argument(
        "--checkpoint-s",
        type=float,
        default=60.0,
        metavar="S",
        help="write the outputs so far to --out every S simulated seconds (default 60; 0: never)",
    )
    parser.add_argument(
        "--share",
        default=None,
        metavar="URL",
        help="publish the map, pose, path and status and take operator commands over ZeroMQ "
        "at this URL (tcp://127.0.0.1:PORT; the robot binds it, `hexdrake operator --connect "
        "URL` connects)",
    )
    parser.add_argument(
        "--log",
        default=None,
        metavar="FILE.lcmlog",
        help="record every message (map updates, pose, path, status, commands, acks) as an LCM "
        "event log, timestamps in simulated microseconds (`hexdrake replay FILE`)",
    )
    parser.add_argument(
        "--robots",
        type=int,
        default=None,
        metavar="N",
        help="a team of N robots (the scenario's first N `robots:`, or N at multi.offsets from "
        "its start; --fidelity kinematic unless given): one diagram, a simulated radio between them "
        "(docs/multi.md)",
    )
    parser.add_argument(
        "--record-mapper-inputs",
        action="store_true",
        help="record the mapping stage's inputs (each update's time, pose, cloud and clear "
        "request) into --out's mapper_inputs/ for `hexdrake bench slam --replay OUT` (one "
        "robot; about 2.5-3 MB per simulated second)",
    )
    parser.add_argument("--json", action="store_true", help="print metrics as the last line")
    parser.add_argument(
        "--quiet",
        action="store_true",
        help="no progress (on a terminal a bar; otherwise a plain line every 10 s)",
    )


def summary_table(m: dict) -> str:
    rows = [
        ("status", m["status"]),
        ("exploration time [s]", f"{m['exploration_time_s']:.1f}"),
        ("traversed distance [m]", f"{m['traversed_distance_m']:.2f}"),
        ("explored area [m2]", f"{m['explored_area_m2']:.2f}"),
        ("coverage", f"{m['coverage']:.3f}"),
        ("map RMSE [cm]", "-" if m["map_rmse_m"] is None else f"{100 * m['map_rmse_m']:.2f}"),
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
    from hexdrake.runs.outputs import OutputDirError, check_out_dir

    problem = positive_seconds("--time-limit", args.time_limit)
    if problem is None and not (math.isfinite(args.checkpoint_s) and args.checkpoint_s >= 0):
        problem = (
            f"--checkpoint-s must be >= 0 simulated seconds (0: none), got {args.checkpoint_s}"
        )
    if problem is None and args.share:
        from hexdrake.runs.zmq_bridge import check_url

        try:
            check_url(args.share)
        except ValueError as e:
            problem = f"--share: {e}"
    if problem is None and args.out:
        try:  # before anything starts: a bad --out is found now, not after the run
            check_out_dir(args.out, overwrite=args.overwrite)
        except OutputDirError as e:
            problem = str(e)
    if problem is None and args.record_mapper_inputs and not args.out:
        problem = "--record-mapper-inputs records into --out: give --out DIR"
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 2

    from hexdrake.commands.progress import ProgressPrinter
    from hexdrake.diagrams.exploration import build_exploration_diagram
    from hexdrake.evaluation.exploration import StartNotClearError
    from hexdrake.runs.exploration import ExplorationRun, RunOptions
    from hexdrake.runs.interrupt import stop_on_signals
    from hexdrake.runs.outputs import remove_previous_run
    from hexdrake.runs.replay import start_replay
    from hexdrake.scenarios import ScenarioError, apply_seed, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.seed is not None:
        apply_seed(scenario, args.seed)
    if args.log is not None:
        log = Path(args.log)
        if not log.parent.is_dir() or log.is_dir():
            print(f"error: --log {args.log}: "
                  + ("a folder; give a file name" if log.is_dir() else
                     f"the folder {log.parent} does not exist"), file=sys.stderr)  # fmt: skip
            return 2
    if args.robots is not None or scenario.robots:  # a team (issue 14)
        from hexdrake.commands.team_explore import main_team

        if args.record_mapper_inputs:
            print("error: --record-mapper-inputs records one robot's mapping stage, not a "
                  "team's", file=sys.stderr)  # fmt: skip
            return 2

        return main_team(args, scenario)
    meshcat = explore_meshcat(args)
    sharing_lcm = bridge = None
    if args.share or args.log:
        from pydrake.lcm import DrakeLcm

        sharing_lcm = DrakeLcm("memq://")
    if args.share:  # before the diagram is built: a port in use is found at once
        from hexdrake.runs.zmq_bridge import RobotBridge

        try:
            bridge = RobotBridge(args.share)
        except OSError as e:
            print(f"error: --share {args.share}: {e}", file=sys.stderr)
            return 2
    try:
        exp = build_exploration_diagram(
            scenario,
            meshcat=meshcat,
            source=args.localization,
            fidelity=args.fidelity,
            sharing_lcm=sharing_lcm,
        )
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    progress = None if args.quiet else ProgressPrinter()
    options = RunOptions(
        time_limit_s=args.time_limit,
        out_dir=args.out,
        progress=progress,
        checkpoint_s=args.checkpoint_s,
        catch_signals=False,  # caught below, over the run and the writing of its outputs
        command=getattr(args, "command_line", None),
    )
    try:
        run = ExplorationRun(exp, options)
    except StartNotClearError as e:  # a start on an obstacle
        print(f"error: {e}", file=sys.stderr)
        return 2
    run.simulator.set_target_realtime_rate(args.realtime_rate)
    link = None
    if sharing_lcm is not None:
        link = _open_link(args, exp, sharing_lcm, bridge)
        run.step_hooks.append(link.pump)
        run.chunk_hooks.append(link.serve)
    if args.out:
        remove_previous_run(args.out)  # checked above: --overwrite was given
    recorder = None
    if args.record_mapper_inputs:
        recorder = _recorder(args, exp)
    if meshcat is not None:
        start_replay(run, with_map_history=bool(args.out))
    try:
        # A first SIGINT / SIGTERM stops the run (or, once it is over, is let pass while the
        # outputs are written); a second one aborts.
        with stop_on_signals(run.stop):
            try:
                result = run.run()
            finally:
                if recorder is not None:  # the open chunk too: what the run reached is kept
                    exp.mapper.recorder = None
                    recorder.close()
            if link is not None:
                link.flush(run)  # the final map's last changes go out before the end
                link.close()
            code = _finish(args, run, result, meshcat)
        if args.keep_serving and meshcat is not None:
            _keep_serving(meshcat)
        return code
    except KeyboardInterrupt:  # a second Ctrl-C: the first one stopped the run cleanly
        print("\nhexdrake explore: aborted", file=sys.stderr)
        return 130


def _recorder(args, exp):
    from pathlib import Path

    from hexdrake.runs.outputs import RECORDING_DIR
    from hexdrake.slam.recording import InputRecorder

    mapper = exp.mapper
    recorder = InputRecorder(
        Path(args.out) / RECORDING_DIR,
        mapper.pipeline.X_BC,
        chunk_updates=25,  # 5 s a chunk: its write (12-15 MB, synced) inside one update
        meta={
            "scenario": exp.scenario.name,
            "source": exp.source,
            "fidelity": exp.fidelity,
            "loop_closure": mapper.pipeline.lc is not None,
        },
    )
    mapper.recorder = recorder
    return recorder


def _open_link(args, exp, lcm, bridge):
    from hexdrake.runs.sharing import RobotLink

    if bridge is not None:
        print(f"sharing: {bridge.url} (robot {exp.scenario.robot.name!r})", file=sys.stderr)
    return RobotLink(
        lcm, exp.scenario.robot.name, log_path=args.log, bridge=bridge, out_dir=args.out or "."
    )


def _keep_serving(meshcat) -> None:
    """Keeps the process (and so the Meshcat server) alive until Ctrl-C or SIGTERM."""
    import signal
    import time

    stop = []
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    try:  # the line inside: a Ctrl-C right after it is this loop's, not the run's second one
        print(f"run over; Meshcat still at {meshcat.web_url()} until Ctrl-C", file=sys.stderr)
        sys.stderr.flush()
        while not stop:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
    print("Meshcat closed", file=sys.stderr)


def _finish(args, run, result, meshcat) -> int:
    """Reports the run and writes its outputs; the exit code."""
    from hexdrake.atomic import write_text
    from hexdrake.runs.exploration import write_outputs
    from hexdrake.runs.replay import replay_html

    m = result.metrics
    m["seed"] = args.seed  # None: the scenario's own sensor seeds
    if run.options.progress is not None:
        run.options.progress.close()  # the ProgressPrinter: ends a terminal's bar line
    if m["status"] == "interrupted":
        print(f"interrupted ({m.get('interrupted_by')}) at t={m['exploration_time_s']} s: "
              "writing the outputs for the time reached (Ctrl-C again aborts)", file=sys.stderr)  # fmt: skip
    elif m["status"] == "error":
        print(f"error: the run stopped at t={m['exploration_time_s']} s: {m['error']}",
              file=sys.stderr)  # fmt: skip
    replay = replay_html(run, m["status"]) if meshcat is not None else None
    if args.out:
        out = Path(args.out)
        written = write_outputs(run, result, out)
        if replay is not None:
            written.append(write_text(out / "replay.html", replay))
        print(f"wrote {', '.join(p.name for p in written)} to {out}", file=sys.stderr)
    print(summary_table(m))
    if args.json:
        print(json.dumps(m))
    if m["status"] == "error":
        return 1
    if m["status"] == "interrupted":
        return 128 + (run.stop.signal or signal.SIGINT)
    return 0
