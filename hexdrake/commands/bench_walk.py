"""Benchmark the dynamic walking simulation (no rendering): real-time factor, speed, drift and
falls of the PhantomX tripod gait on flat ground and on 1-6 cm blocks, and turning in place.

Prints a table; with --json the last line is one JSON object {"cases": [...]}.
"""

import argparse
import json
import sys
import time

CASES = (  # name, scenario, [v m/s, w rad/s], simulated s (issue 2's acceptance runs)
    ("flat", "flat", (0.1, 0.0), 30.0),
    ("turn", "flat", (0.0, 0.3), 20.0),
    ("blocks", "blocks", (0.1, 0.0), 20.0),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--duration", type=float, default=None, help="simulated s per case (default 30/20/20)"
    )
    parser.add_argument(
        "--seeds", type=int, default=1, help="blocks terrains to walk (seeds 0..N-1)"
    )
    parser.add_argument(
        "--cases", default="flat,turn,blocks", help="comma-separated subset of flat,turn,blocks"
    )
    parser.add_argument("--json", action="store_true", help="end with one JSON line")


def main(args: argparse.Namespace) -> int:
    from hexdrake.runs.walk import simulate_walk
    from hexdrake.scenarios import load_scenario

    wanted = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = set(wanted) - {c[0] for c in CASES}
    if unknown:
        raise SystemExit(f"hexdrake bench walk: unknown cases {sorted(unknown)}")
    rows = []
    todo = [
        (name, scenario_name, cmd, duration, seed)
        for name, scenario_name, cmd, duration in CASES
        if name in wanted
        for seed in (range(args.seeds) if scenario_name == "blocks" else [0])
    ]
    wall0 = time.perf_counter()
    for i, (name, scenario_name, cmd, default_duration, seed) in enumerate(todo):
        # progress on stderr, one plain line a case (the table goes to stdout)
        print(
            f"[{i + 1}/{len(todo)}] {name} seed {seed}: {args.duration or default_duration:g} s "
            f"simulated (wall {time.perf_counter() - wall0:.0f} s so far)",
            file=sys.stderr,
            flush=True,
        )
        scenario = load_scenario(scenario_name)
        scenario.terrain.seed = seed
        scenario.simulation.realtime_rate = 0.0
        m, _ = simulate_walk(scenario, list(cmd), args.duration or default_duration)
        rows.append(
            {
                "case": name,
                "seed": seed,
                "vx_cmd": cmd[0],
                "wz_cmd": cmd[1],
                **{
                    k: m[k]
                    for k in (
                        "sim_time_s",
                        "wall_time_s",
                        "real_time_factor",
                        "mean_speed_mps",
                        "lateral_drift_m",
                        "distance_m",
                        "yaw_rate_radps",
                        "max_tilt_deg",
                        "min_body_clearance_m",
                        "fell",
                    )
                },
            }
        )
    header = (
        f"{'case':<7} {'seed':>4} {'sim s':>6} {'wall s':>7} {'RTF':>5} {'speed':>6} "
        f"{'drift':>7} {'yaw/s':>6} {'tilt':>5} {'clear':>6} fell"
    )
    print(header)
    for r in rows:
        print(
            f"{r['case']:<7} {r['seed']:>4} {r['sim_time_s']:>6.1f} {r['wall_time_s']:>7.2f} "
            f"{r['real_time_factor']:>5.2f} {r['mean_speed_mps']:>6.3f} "
            f"{r['lateral_drift_m']:>7.3f} {r['yaw_rate_radps']:>6.3f} {r['max_tilt_deg']:>5.1f} "
            f"{r['min_body_clearance_m']:>6.3f} {r['fell']}"
        )
    if args.json:
        print(json.dumps({"cases": rows}))
    return 0
