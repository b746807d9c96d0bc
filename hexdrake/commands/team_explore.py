"""`hexdrake explore --robots N`: a team's exploration (issue 14), its summary and outputs."""

import json
import sys
from pathlib import Path

from hexdrake.commands import explore_meshcat


def team_table(m: dict) -> str:
    t = m["team"]
    rows = [
        ("status", m["status"]),
        ("coordination", m["coordination"]),
        ("exploration time [s]", f"{m['exploration_time_s']:.1f}"),
        ("team coverage", f"{t['coverage']:.3f}"),
        ("time to 95 % [s]", "-" if t["time_to_95_s"] is None else f"{t['time_to_95_s']:.1f}"),
        ("distance, all robots [m]", f"{t['distance_m']:.2f}"),
        ("overlap fraction", t["overlap_fraction"]),
        ("link mean / peak [kbit/s]", f"{t['mean_kbps']:.1f} / {t['peak_kbps']:.1f}"),
        ("messages lost / over cap", f"{t['messages_lost']} / {t['messages_dropped_cap']}"),
        ("robot-robot contacts", t["contacts"]),
        ("falls", t["falls"]),
        ("untraversable entries", t["untraversable_entries"]),
        (
            "map RMSE mean / worst [cm]",
            _cm(t["map_rmse_mean_m"]) + " / " + _cm(t["map_rmse_worst_m"]),
        ),  # fmt: skip
        ("wall time [s]", f"{m['wall_time_s']:.1f}"),
    ]
    w = max(len(r[0]) for r in rows)
    lines = [f"{k:<{w}}  {v}" for k, v in rows]
    lines.append("")
    lines.append(f"{'robot':<12} {'done':>5} {'coverage':>9} {'own':>6} {'dist [m]':>9} "
                 f"{'kbit/s':>7} {'lost':>5} {'RMSE [cm]':>10}")  # fmt: skip
    for name, r in m["robots"].items():
        lines.append(
            f"{name:<12} {str(r['done']):>5} {r['coverage']:>9.3f} {r['own_coverage']:>6.3f} "
            f"{r['distance_m']:>9.2f} {r['mean_kbps']:>7.1f} {r['messages_lost']:>5} "
            f"{_cm(r['map_rmse_m']):>10}"
        )
    return "\n".join(lines)


def _cm(v) -> str:
    return "-" if v is None else f"{100 * v:.2f}"


def main_team(args, scenario) -> int:
    from hexdrake.diagrams.team import build_team_diagram
    from hexdrake.runs.exploration import RunOptions
    from hexdrake.runs.outputs import remove_previous_run
    from hexdrake.runs.team import TeamRun, write_team_outputs

    if args.share or args.log:
        print("error: --share / --log are for one robot; a team's messages cross its simulated "
              "link (metrics.json link)", file=sys.stderr)  # fmt: skip
        return 2
    fidelity = args.fidelity or "kinematic"
    meshcat = explore_meshcat(args)
    try:
        td = build_team_diagram(scenario, args.robots, source=args.localization, fidelity=fidelity,
                                meshcat=meshcat)  # fmt: skip
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    progress = None
    if not args.quiet:
        from hexdrake.commands.progress import ProgressPrinter

        progress = ProgressPrinter()
    run = TeamRun(td, RunOptions(time_limit_s=args.time_limit, progress=progress,
                                 catch_signals=True))  # fmt: skip
    if args.out:
        remove_previous_run(args.out)
    if meshcat is not None:
        from hexdrake.runs.team import start_team_replay

        start_team_replay(td)
    result = run.run()
    if progress is not None:
        progress.close()
    m = result.metrics
    m["seed"] = args.seed
    if args.out:
        written = write_team_outputs(run, result, Path(args.out))
        if meshcat is not None:
            from hexdrake.atomic import write_text
            from hexdrake.runs.team import team_replay_html

            written.append(write_text(Path(args.out) / "replay.html", team_replay_html(run)))
        print(f"wrote {len(written)} files to {args.out}", file=sys.stderr)
    print(team_table(m))
    if args.json:
        print(json.dumps(m))
    return 1 if m["status"] == "error" else 0
