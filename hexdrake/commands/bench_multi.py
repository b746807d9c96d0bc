"""A team's figures (issue 14): the scenario explored by teams of each size of --robots over
--seeds (--fidelity: kinematic unless dynamic is asked for; one run after another), and per
team size the means over the seeds of the time to 95 % team coverage, the distance walked by
all robots, the overlap (cells mapped by more than one robot over the cells mapped), the link
use per robot (mean kbit/s sent),
robot-robot contacts and falls, and the speedup: the mean time to 95 % of one robot over that
of the team (same scenario and seeds; one robot is run for it when --robots leaves it out).
A run that never reached 95 % makes its size's time_to_95_s and speedup null.

--baseline FILE takes the one robot's figures from an earlier `bench multi --json` of the same
scenario and seeds (its last line) instead of running one robot again (one robot is not
coordinated, so a `--coordination none` bench shares the `claims` one's baseline). The JSON
object also lists every run (`runs`: size, seed, status, time to 95 %, coverage, ...)."""

import argparse
import json
import sys
from pathlib import Path

KEYS = (
    "time_to_95_s",
    "time_to_95_bound_s",
    "distance_m",
    "overlap_fraction",
    "mean_kbps",
    "contacts",
    "falls",
)
RUN_KEYS = ("time_to_95_s", "time_to_95_bound_s", "coverage", "distance_m", "overlap_fraction", "mean_kbps",
            "peak_kbps", "messages_dropped_cap", "contacts", "min_separation_m", "falls")  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", required=True, help="scenario name or YAML")
    parser.add_argument("--robots", default="1,2,3", help="team sizes, e.g. 1,2,3")
    parser.add_argument("--seeds", default="1,2,3", help="seeds (explore --seed), e.g. 1,2,3")
    parser.add_argument("--fidelity", choices=("kinematic", "dynamic"), default="kinematic")
    parser.add_argument("--coordination", choices=("none", "claims"), default="claims")
    parser.add_argument("--localization", choices=("truth", "tracking", "vo"), default=None)
    parser.add_argument("--time-limit", type=float, default=None, help="simulated seconds")
    parser.add_argument("--baseline", default=None, metavar="FILE",
                        help="the one robot's figures from this earlier bench multi --json output "
                        "(same scenario and seeds) instead of running one robot")  # fmt: skip
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")


def _ints(flag: str, text: str) -> list[int]:
    try:
        out = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{flag} {text!r}: expected integers like 1,2,3") from None
    if not out or any(v < (1 if flag == "--robots" else 0) for v in out):
        raise ValueError(f"{flag} {text!r}: expected {'positive ' if flag == '--robots' else ''}"
                         "integers like 1,2,3")  # fmt: skip
    return out


def mean_or_none(values):
    return None if not values or any(v is None for v in values) else sum(values) / len(values)


def summarize(scenario: str, seeds: list[int], sizes: list[int], runs: dict,
              base: float | None = None) -> dict:  # fmt: skip
    """The bench's JSON object from runs[(size, seed)] = the team metrics of that run; base:
    the one robot's mean time to 95 % (default: from runs[(1, seed)])."""
    teams = {}
    if base is None:
        base = mean_or_none([runs[(1, s)]["time_to_95_s"] for s in seeds])
    for n in sizes:
        row = {k: mean_or_none([runs[(n, s)].get(k) for s in seeds]) for k in KEYS}
        t = row["time_to_95_s"]
        row["speedup"] = None if base is None or t is None or t <= 0 else base / t
        teams[str(n)] = {k: (None if v is None else round(float(v), 4)) for k, v in row.items()}
    return {"scenario": scenario, "seeds": seeds, "teams": teams}


def main(args: argparse.Namespace) -> int:
    try:
        sizes = _ints("--robots", args.robots)
        seeds = _ints("--seeds", args.seeds)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from hexdrake.diagrams.team import build_team_diagram
    from hexdrake.runs.exploration import RunOptions
    from hexdrake.runs.team import TeamRun
    from hexdrake.scenarios import ScenarioError, apply_seed, load_scenario

    try:
        load_scenario(args.scenario)
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    base = None
    if args.baseline is not None:
        if 1 in sizes:
            print(f"error: --baseline {args.baseline} stands for one robot: leave 1 out of "
                  f"--robots (got {args.robots})", file=sys.stderr)  # fmt: skip
            return 2
        try:
            base = read_baseline(args.baseline, args.scenario, seeds, args.fidelity)
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    runs, listed = {}, []
    for n in sorted(set(sizes) | ({1} if base is None else set())):
        for seed in seeds:
            s = load_scenario(args.scenario)
            apply_seed(s, seed)
            s.multi.coordination = args.coordination
            s.multi.link.seed = seed
            try:
                td = build_team_diagram(s, n, source=args.localization, fidelity=args.fidelity)
            except ValueError as e:
                print(f"error: {e}", file=sys.stderr)
                return 2
            r = TeamRun(td, RunOptions(time_limit_s=args.time_limit)).run()
            m = r.metrics
            runs[(n, seed)] = m["team"]
            listed.append({"robots": n, "seed": seed, "status": m["status"],
                           "exploration_time_s": m["exploration_time_s"],
                           **{k: m["team"].get(k) for k in RUN_KEYS}})  # fmt: skip
            print(f"{args.scenario} robots {n} seed {seed}: {m['status']} in "
                  f"{m['exploration_time_s']:.0f} s, coverage {m['team']['coverage']:.3f}, "
                  f"95 % at {m['team']['time_to_95_s']} s, contacts {m['team']['contacts']}, "
                  f"wall {m['wall_time_s']:.0f} s", file=sys.stderr)  # fmt: skip
            if m["status"] == "interrupted":  # SIGINT / SIGTERM: the bench stops, no figures
                print(f"error: interrupted ({m.get('interrupted_by', 'signal')}); no figures",
                      file=sys.stderr)  # fmt: skip
                return 1
    out = summarize(args.scenario, seeds, sizes, runs, base)
    out["fidelity"], out["coordination"] = args.fidelity, args.coordination
    if args.baseline is not None:
        out["baseline"] = {"file": str(args.baseline), "time_to_95_s": round(base, 4)}
    out["runs"] = listed
    print(f"{'robots':>6} {'t95 [s]':>8} {'speedup':>8} {'dist [m]':>9} {'overlap':>8} "
          f"{'kbit/s':>7} {'contacts':>9} {'falls':>6}")  # fmt: skip
    for n, row in out["teams"].items():
        print(f"{n:>6} {_f(row['time_to_95_s'])} {_f(row['speedup'])} {_f(row['distance_m'], 9)} "
              f"{_f(row['overlap_fraction'])} {_f(row['mean_kbps'], 7)} "
              f"{_f(row['contacts'], 9)} {_f(row['falls'], 6)}")  # fmt: skip
    if args.json:
        print(json.dumps(out))
    return 0


def _f(v, w: int = 8) -> str:
    return f"{'-':>{w}}" if v is None else f"{v:>{w}.3g}"


def read_baseline(path, scenario: str, seeds: list[int], fidelity: str = "kinematic") -> float:
    """The one robot's mean time to 95 % from an earlier bench multi --json output (its last
    line that is a JSON object) of the same scenario, seeds and fidelity (an output without
    `fidelity` is a kinematic one: the bench had no other before)."""
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as e:
        raise ValueError(f"--baseline {path}: {e.strerror}") from None
    obj = None
    for line in reversed(lines):
        if line.startswith("{"):
            try:
                obj = json.loads(line)
            except json.JSONDecodeError:
                continue
            break
    if not isinstance(obj, dict) or "teams" not in obj:
        raise ValueError(f"--baseline {path}: no bench multi JSON object in it")
    if obj.get("scenario") != scenario or obj.get("seeds") != seeds:
        raise ValueError(f"--baseline {path}: it is scenario {obj.get('scenario')!r} seeds "
                         f"{obj.get('seeds')}, not {scenario!r} seeds {seeds}")  # fmt: skip
    if obj.get("fidelity", "kinematic") != fidelity:
        raise ValueError(f"--baseline {path}: it is the {obj.get('fidelity', 'kinematic')} "
                         f"fidelity, not {fidelity}")  # fmt: skip
    t = (obj["teams"].get("1") or {}).get("time_to_95_s")
    if t is None:
        raise ValueError(f"--baseline {path}: no one-robot time to 95 % in it")
    return float(t)
