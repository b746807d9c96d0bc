"""ATE and RPE of an estimated TUM trajectory against a reference (thesis 3.1, eq. 3-7).

Associates each estimated pose with the reference pose of the nearest timestamp (within
--max-dt), aligns the estimate (umeyama, first or none), and prints the translational ATE (mean and
RMSE), the translational RPE mean (Delta = 1 pair), and the track-lost / coverage / loc.-failed
counts of thesis 5.4. With --json the last line printed is one JSON object.
"""

import argparse
import json
import math
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("ref", metavar="REF", help="reference trajectory, TUM format")
    parser.add_argument("est", metavar="EST", help="estimated trajectory, TUM format")
    parser.add_argument(
        "--align", choices=("umeyama", "first", "none"), default="umeyama",
        help="alignment of the estimate onto the reference (default: umeyama)",
    )  # fmt: skip
    parser.add_argument(
        "--max-dt", type=float, default=0.02, metavar="S",
        help="association tolerance in seconds (default: 0.02)",
    )  # fmt: skip
    parser.add_argument(
        "--rpe-delta-t", type=float, default=0.0, metavar="S",
        help="RPE over pairs S seconds apart instead of consecutive pairs (default: 0 = Delta 1)",
    )  # fmt: skip
    parser.add_argument("--json", action="store_true", help="print one JSON line last")


def _num(x: float):
    return None if isinstance(x, float) and math.isnan(x) else x


def main(args: argparse.Namespace) -> int:
    from hexdrake.localization.metrics import MetricsParams, evaluate
    from hexdrake.localization.trajectory import TrajectoryFormatError, read_tum

    for flag, value in (("--max-dt", args.max_dt), ("--rpe-delta-t", args.rpe_delta_t)):
        if not (math.isfinite(value) and value >= 0):
            print(f"error: {flag} must be a finite number of seconds >= 0, got {value}",
                  file=sys.stderr)  # fmt: skip
            return 2
    try:
        ref = read_tum(args.ref)
        est = read_tum(args.est)
    except TrajectoryFormatError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for name, traj in (("reference", ref), ("estimate", est)):
        if len(traj) == 0:
            path = args.ref if name == "reference" else args.est
            print(f"error: {path}: the {name} has no poses", file=sys.stderr)
            return 2
    params = MetricsParams(max_dt=args.max_dt, align=args.align, rpe_delta_t=args.rpe_delta_t)
    m = evaluate(ref, est, params)
    if m["pairs"] == 0:
        print(
            f"error: no estimated pose is within --max-dt {args.max_dt} s of a reference pose "
            f"(reference {ref.t[0]:.3f}-{ref.t[-1]:.3f} s, estimate {est.t[0]:.3f}-"
            f"{est.t[-1]:.3f} s)",
            file=sys.stderr,
        )
        return 1
    rows = [
        ("pairs", f"{m['pairs']}"),
        ("ATE_t mean [m]", f"{m['ate_t_mean']:.4f}"),
        ("ATE_t RMSE [m]", f"{m['ate_t_rmse']:.4f}"),
        ("RPE_t mean [m]", f"{m['rpe_t_mean']:.4f}"),
        ("track lost", f"{m['track_lost']}"),
        ("coverage", f"{m['coverage']:.3f}"),
        ("loc. failed", "yes" if m["loc_failed"] else "no"),
    ]
    print(f"alignment: {args.align}, max dt {args.max_dt} s")
    for k, v in rows:
        print(f"  {k:<16} {v:>10}")
    if args.json:
        keys = ("ate_t_mean", "ate_t_rmse", "rpe_t_mean", "pairs", "track_lost", "coverage")
        out = {k: _num(m[k]) for k in keys}
        out["loc_failed"] = m["loc_failed"]
        print(json.dumps(out))
    return 0
