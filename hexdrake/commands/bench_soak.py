"""Soak the mapping stage (issue 16): the localization trial's trail driver walks the kinematic
hexapod round one closed trail for hours (default two simulated hours on `blocks`) with the
tracking-camera localization, the elevation mapper and the SLAM back end running. Prints, every
--sample-s simulated seconds, the process's resident memory, the map updates' median wall time and
the back end's kept memory; at the end the figures (RSS growth and slope after the first lap, the
median update time in the first and the last quarter). --plot writes the picture (memory and
update time vs simulated time), --save the samples as JSON, --json one JSON line at the end.
"""

import argparse
import json
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="blocks", help="scenario (blocks: the lab trail)")
    parser.add_argument("--duration", type=float, default=7200.0, help="simulated s (7200)")
    parser.add_argument("--sample-s", type=float, default=60.0, help="simulated s per sample")
    parser.add_argument("--plot", metavar="PNG", help="write memory and update time vs time")
    parser.add_argument("--save", metavar="JSON", help="write the samples and figures")
    parser.add_argument("--from", dest="from_json", metavar="JSON",
                        help="print and plot a saved soak instead of running one")  # fmt: skip
    parser.add_argument("--malloc-trim", action="store_true",
                        help="return the C heap's free memory to the OS before each RSS sample "
                        "(tells memory in use from memory the allocator keeps)")  # fmt: skip
    parser.add_argument("--json", action="store_true", help="print one JSON line at the end")


def main(args: argparse.Namespace) -> int:
    from hexdrake.atomic import write_text
    from hexdrake.runs.soak import run_soak, soak_figures
    from hexdrake.scenarios import ScenarioError, load_scenario

    for flag, v in (("--duration", args.duration), ("--sample-s", args.sample_s)):
        if not (v > 0 and v < float("inf")):
            print(f"hexdrake bench soak: {flag} must be a positive number of s, got {v}",
                  file=sys.stderr)  # fmt: skip
            return 2
    if args.from_json:
        result = json.loads(open(args.from_json).read())
    else:
        try:
            scenario = load_scenario(args.scenario)
        except ScenarioError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(_header(), file=sys.stderr)
        result = run_soak(scenario, args.duration, sample_s=args.sample_s,
                          progress=lambda s: print(_row(s), file=sys.stderr, flush=True),
                          malloc_trim=args.malloc_trim)  # fmt: skip
    figures = soak_figures(result)
    result["figures"] = figures
    f = figures
    print(f"soak: {result['scenario']}, {f['sim_time_s']:.0f} s simulated ({f['laps']:.1f} laps "
          f"of {result['lap_s']:.1f} s) in {f['wall_s']:.0f} s wall")  # fmt: skip
    print(f"RSS after the first lap {f['rss_after_first_lap_mb']:.1f} MB, at the end "
          f"{f['rss_end_mb']:.1f} MB; largest growth after the first lap "
          f"{f['rss_growth_after_first_lap_mb']:.1f} MB, slope "
          f"{f['rss_slope_after_first_lap_mb_per_h']:.2f} MB/h")  # fmt: skip
    print(f"map update median {f['update_ms_first_quarter']:.1f} ms in the first quarter, "
          f"{f['update_ms_last_quarter']:.1f} ms in the last (CPU "
          f"{f['update_cpu_ms_first_quarter']:.1f} / {f['update_cpu_ms_last_quarter']:.1f} ms); "
          "SLAM kept "
          f"{f['kept_megabytes_end']:.2f} MB, {f['closures_accepted']} closures, "
          f"{f.get('tracking_accepted', 0)} registrations on the known trail, pose-graph nodes "
          f"{f.get('nodes_after_first_lap')} after the first lap and {f.get('nodes_end')} at the "
          f"end, position error {100 * f['position_error_end_m']:.1f} cm at the end")  # fmt: skip
    if args.save and not args.from_json:
        write_text(args.save, json.dumps(result, indent=1) + "\n")
    if args.plot:
        from pathlib import Path

        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        plot_soak(result, args.plot)
        print(f"wrote {args.plot}")
    if args.json:
        print(json.dumps(figures))
    return 0


def _header() -> str:
    return (f"{'t [s]':>7} {'wall [s]':>9} {'RSS [MB]':>9} {'update ms':>10} {'cpu ms':>7} "
            f"{'max ms':>8} "
            f"{'kept MB':>8} {'submaps':>8} {'nodes':>6} {'closures':>9} {'err [cm]':>9}")  # fmt: skip


def _row(s: dict) -> str:
    med = s["update_ms_median"] if s["update_ms_median"] is not None else float("nan")
    mx = s["update_ms_max"] if s["update_ms_max"] is not None else float("nan")
    cpu = s.get("update_cpu_ms_median")
    cpu = cpu if cpu is not None else float("nan")
    return (f"{s['t_s']:7.0f} {s['wall_s']:9.0f} {s['rss_mb']:9.1f} {med:10.1f} {cpu:7.1f} "
            f"{mx:8.0f} "
            f"{s['kept_megabytes']:8.2f} {s['submaps']:8d} {s.get('nodes') or 0:6d} "
            f"{s['closures_accepted']:9d} "
            f"{100 * s['position_error_m']:9.1f}")  # fmt: skip


def plot_soak(result: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hexdrake.atomic import atomic_path

    s = result["samples"]
    t = [x["t_s"] / 60.0 for x in s]
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    a.plot(t, [x["rss_mb"] for x in s], color="tab:blue", label="process RSS")
    a.axvline(result["lap_s"] / 60.0, color="grey", lw=0.8, ls="--", label="end of first lap")
    a.set_ylabel("RSS [MB]")
    k = a.twinx()
    k.plot(t, [x["kept_megabytes"] for x in s], color="tab:green", lw=0.9)
    k.set_ylabel("SLAM kept [MB]", color="tab:green")
    k.set_ylim(bottom=0)
    a.legend(loc="lower right")
    med = [x["update_ms_median"] for x in s]
    b.plot(t, med, color="tab:orange", label=f"median per {result['sample_s']:.0f} s (wall)")
    if any(x.get("update_cpu_ms_median") is not None for x in s):
        b.plot(t, [x.get("update_cpu_ms_median") for x in s], color="tab:purple",
               label="median CPU time")  # fmt: skip
    b.plot(t, [x["update_ms_max"] for x in s], color="tab:red", lw=0.6, alpha=0.5, label="max")
    b.set_yscale("log")
    b.set_ylabel("map update [ms]")
    b.set_xlabel("simulated time [min]")
    b.legend(loc="upper right")
    f = result.get("figures") or {}
    fig.suptitle(f"soak: {result['scenario']}, {f.get('laps', 0):.0f} laps, kinematic, "
                 "tracking camera + mapper + SLAM back end", fontsize=10)  # fmt: skip
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
