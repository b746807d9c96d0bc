"""The thesis's localization experiment (5.4, Table 6): vo, vo_fused and tracking on closed trails.

The hexapod is teleoperated by a script around closed rectangular trails over flat ground partly
covered by irregular wooden blocks, several trails per trial without reset, with all localization
sources running at once. Each source is evaluated against the reference localization (overhead
AprilTag model): ATE_t mean (eq. 4) and RPE_t mean (eq. 7, Delta = 1) in cm after Umeyama
alignment, track lost (gaps over 2 s) and loc. failed (coverage below 75 %), in the layout of the
thesis's Table 6. With --json the last line printed is one JSON object.
"""

import argparse
import copy
import json
import math
import sys
import time
from pathlib import Path


def _int_list(text: str) -> list[int]:
    try:
        vals = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated trail counts like 10,5,5, got {text!r}"
        ) from None
    if not vals or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"trail counts must be positive integers, got {text!r}")
    return vals


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=3, help="number of trials (default: 3)")
    parser.add_argument(
        "--trails", type=_int_list, default=[10, 5, 5], metavar="N,N,...",
        help="trails per trial, the last repeated if fewer than --trials (default: 10,5,5)",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, default=0, help="sensor noise seed (default: 0)")
    parser.add_argument("--out", metavar="DIR", help="write TUM files and a PNG per trial here")
    parser.add_argument("--json", action="store_true", help="print one JSON line last")
    parser.add_argument(
        "--scenario", default="blocks",
        help="scenario name or YAML file (default: blocks, the thesis's lab trail)",
    )  # fmt: skip
    parser.add_argument("--trail-length", type=float, default=1.2, metavar="M",
                        help="trail rectangle length in m (default: 1.2)")  # fmt: skip
    parser.add_argument("--trail-width", type=float, default=0.8, metavar="M",
                        help="trail rectangle width in m (default: 0.8)")  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    parser.add_argument(
        "--workers", type=int, default=None, metavar="N",
        help="run the trials in parallel on Ray, N at a time (one process and thread each)",
    )  # fmt: skip
    parser.add_argument(
        "--address", default=None, metavar="auto|HOST:PORT",
        help="run the trials on this Ray cluster (as hexdrake batch --address)",
    )  # fmt: skip


def _seeded(scenario, seed: int, trial: int):
    """The scenario of trial k (from 1): its own sensor noise seeds and, from trial 2 on, its own
    terrain layout (the thesis's trials were separate runs, not replays of one world)."""
    s = copy.deepcopy(scenario)
    s.terrain.seed = int(s.terrain.seed) + trial - 1
    base = 1000 * seed + 10 * trial
    for k, sensor in enumerate((s.sensors.imu, s.sensors.gnss, s.sensors.tracking,
                                s.sensors.reference)):  # fmt: skip
        sensor.seed = sensor.seed + base + k
    return s


def _plot(path: Path, run, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(run.reference.p[:, 0], run.reference.p[:, 1], "k-", lw=1.5, label="reference")
    colours = {"vo": "tab:red", "vo_fused": "tab:green", "tracking": "tab:blue"}
    for name, traj in run.estimates.items():
        if len(traj):
            ax.plot(traj.p[:, 0], traj.p[:, 1], ".", ms=1.5, color=colours[name], label=name)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    from hexdrake.atomic import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)


def _fmt(v, digits=2) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def main(args: argparse.Namespace) -> int:
    import numpy as np

    from hexdrake.diagrams.localization_trial import TRIAL_SOURCES, TrailParams
    from hexdrake.localization.metrics import MetricsParams, evaluate
    from hexdrake.localization.trajectory import write_tum
    from hexdrake.runs.localization_trial import run_localization_trial
    from hexdrake.scenarios import ScenarioError, load_scenario

    if args.trials < 1:
        print(f"error: --trials must be at least 1, got {args.trials}", file=sys.stderr)
        return 2
    try:
        scenario = load_scenario(args.scenario)
        trail = TrailParams(length=args.trail_length, width=args.trail_width)
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    trails = [args.trails[min(k, len(args.trails) - 1)] for k in range(args.trials)]
    out = Path(args.out) if args.out else None
    if out:
        from hexdrake.runs.outputs import OutputDirError, check_out_dir

        try:  # before the trials: a bad --out is found now, not after them
            check_out_dir(out)
        except OutputDirError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    if args.workers is not None and args.workers < 1:
        print(f"error: --workers must be at least 1, got {args.workers}", file=sys.stderr)
        return 2
    parallel = None
    if args.workers is not None or args.address is not None:  # every trial at once, on Ray
        from hexdrake.runs.batch import BatchError, run_trials_on_ray

        jobs = [(_seeded(scenario, args.seed, k), n, trail) for k, n in enumerate(trails, 1)]
        if not args.quiet:
            print(f"{len(jobs)} trials on Ray ...", file=sys.stderr)
        try:
            parallel = run_trials_on_ray(jobs, workers=args.workers, address=args.address)
        except (BatchError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
    metrics = MetricsParams(align="umeyama")
    results = []
    print(f"{'trial':<22}{'source':<10}{'ATE_t [cm]':>11}{'RPE_t [cm]':>11}"
          f"{'track lost':>11}{'loc. failed':>12}")  # fmt: skip
    for k, n in enumerate(trails, start=1):
        tty, last = sys.stderr.isatty(), [-1e9]

        def progress(t, d, k=k, tty=tty, last=last):
            if args.quiet:
                return
            if tty:  # one line redrawn in place
                print(f"\rtrial {k}: {t:6.0f} / {d:.0f} s simulated", end="", file=sys.stderr)
            elif t >= d or time.monotonic() - last[0] >= 10.0:  # a pipe or a file: now and then
                last[0] = time.monotonic()
                print(f"trial {k}: {t:6.0f} / {d:.0f} s simulated", file=sys.stderr, flush=True)

        if parallel is not None:
            run = parallel[k - 1]
        else:
            try:
                run = run_localization_trial(_seeded(scenario, args.seed, k), n, trail, progress)
            except ValueError as e:
                print(f"\nerror: {e}", file=sys.stderr)
                return 2
            if not args.quiet and tty:
                print("", file=sys.stderr)
        sources = {}
        for name in TRIAL_SOURCES:
            m = evaluate(run.reference, run.estimates[name], metrics)
            sources[name] = {
                "ate_t_mean_cm": None if math.isnan(m["ate_t_mean"]) else 100 * m["ate_t_mean"],
                "rpe_t_mean_cm": None if math.isnan(m["rpe_t_mean"]) else 100 * m["rpe_t_mean"],
                "track_lost": m["track_lost"],
                "loc_failed": int(m["loc_failed"]),
            }
            r = sources[name]
            label = f"Trial {k} ({n} trail{'s' if n > 1 else ''})" if name == "vo" else ""
            print(f"{label:<22}{name:<10}{_fmt(r['ate_t_mean_cm']):>11}"
                  f"{_fmt(r['rpe_t_mean_cm']):>11}{r['track_lost']:>11d}{r['loc_failed']:>12d}")  # fmt: skip
        ms = run.vo_frame_ms
        print(f"{'':<22}vo: {run.vo_frames} frames, {run.vo_lost_frames} untracked, "
              f"{np.median(ms):.1f} ms median / {np.percentile(ms, 95):.1f} ms p95 per frame "
              f"({1e3 / max(np.median(ms), 1e-9):.0f} Hz); simulated {run.sim_time:.0f} s in "
              f"{run.wall_time:.0f} s")  # fmt: skip
        results.append({"trails": n, "sources": sources})
        if out:
            write_tum(out / f"trial{k}_reference.tum", run.reference)
            for name in TRIAL_SOURCES:
                write_tum(out / f"trial{k}_{name}.tum", run.estimates[name])
            _plot(out / f"trial{k}_trajectories.png", run, f"trial {k}: {n} trails")
    print(
        "ATE_t and RPE_t are means (thesis eq. 4 and 7), Umeyama alignment, against the reference."
    )
    print("thesis Table 6 (real robot): ORB-SLAM2 ATE 10.15-12.45 cm, RPE 1.29-1.49 cm, "
          "track lost 8-19, loc. failed 1-2; T265 ATE 8.31-10.92 cm, RPE 0.49-0.55 cm, 0, 0")  # fmt: skip
    if args.json:
        print(json.dumps({"trials": results}))
    return 0
