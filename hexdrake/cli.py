"""The `hexdrake` command: one subcommand per job, each implemented in `hexdrake/commands/`.

Each command module defines `add_arguments(parser)` and `main(args) -> int`, and imports its
heavy dependencies (pydrake, OpenCV) inside `main`, so `hexdrake --help` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from hexdrake import __version__

# name -> (module, one-line help). Order is the order shown by --help.
COMMANDS: dict[str, tuple[str, str]] = {
    "walk": ("hexdrake.commands.walk", "walk the hexapod with a constant velocity command"),
    "explore": ("hexdrake.commands.explore", "autonomous frontier exploration of a scenario"),
    "localization-trial": (
        "hexdrake.commands.localization_trial",
        "the thesis's localization experiment (5.4, Table 6): vo, vo_fused, tracking",
    ),
    "batch": (
        "hexdrake.commands.batch",
        "many explorations in parallel on Ray (here or on a cluster): summary and report",
    ),
    "evaluate-trajectory": (
        "hexdrake.commands.evaluate_trajectory",
        "ATE/RPE of an estimated TUM trajectory against a reference",
    ),
    "diagram": ("hexdrake.commands.diagram", "draw the Drake diagram of a scenario as SVG"),
    "report": ("hexdrake.commands.report", "rebuild report.html of an explore --out folder"),
    "map": ("hexdrake.commands.map", "show or convert a saved map file (show, convert)"),
    "operator": ("hexdrake.commands.operator", "operator station: a robot's shared map, commands"),
    "replay": ("hexdrake.commands.replay", "play back a recorded run (.lcmlog)"),
}

BENCHES: dict[str, tuple[str, str]] = {
    "walk": ("hexdrake.commands.bench_walk", "real-time factor of the dynamic walking simulation"),
    "mapping": (
        "hexdrake.commands.bench_mapping",
        "elevation map update, cache and memory vs OctoMap",
    ),
    "planning": ("hexdrake.commands.bench_planning", "A* and goal selection vs scikit-image"),
    "explore": ("hexdrake.commands.bench_explore", "per-module time breakdown (thesis Table 4)"),
    "terrain": ("hexdrake.commands.bench_terrain", "terrain export, contact and render cost"),
    "sharing": (
        "hexdrake.commands.bench_sharing",
        "map sharing: kbit/s, station vs robot map, convergence under loss",
    ),
    "slam": (
        "hexdrake.commands.bench_slam",
        "SLAM back end over a synthetic hour; libraries vs ours",
    ),
    "multi": (
        "hexdrake.commands.bench_multi",
        "a team of robots: time to 95 % coverage, speedup, overlap, link use, contacts",
    ),
    "soak": (
        "hexdrake.commands.bench_soak",
        "memory and map update time over two simulated hours of laps (kinematic)",
    ),
}


def _add(sub: argparse._SubParsersAction, name: str, module: str, help_: str) -> None:
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as e:  # a command whose module is not there yet
        if e.name != module:
            raise
        return
    # argparse %-formats a help string (not a description): a literal "%" must be doubled
    # the description is the module's docstring as written (its lists and command tables keep
    # their lines; the default formatter ran them into one paragraph)
    p = sub.add_parser(
        name,
        help=help_.replace("%", "%%"),
        description=(mod.__doc__ or help_).strip(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    mod.add_arguments(p)
    p.set_defaults(_main=mod.main)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hexdrake",
        description="Autonomous exploration of rough terrain by a hexapod or a tracked robot, "
        "simulated in Drake.",
    )
    parser.add_argument("--version", action="version", version=f"hexdrake {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_) in COMMANDS.items():
        _add(sub, name, module, help_)
    bench = sub.add_parser(
        "bench",
        help="benchmarks that print a table and JSON: " + ", ".join(BENCHES),
        description="Benchmarks: each prints a table, and with --json one JSON line.",
    )
    bench_sub = bench.add_subparsers(dest="bench", metavar="BENCH")
    for name, (module, help_) in BENCHES.items():
        _add(bench_sub, name, module, help_)
    bench.set_defaults(_main=lambda args: (bench.print_help(), 2)[1])
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.command_line = ["hexdrake", *(sys.argv[1:] if argv is None else argv)]
    if not hasattr(args, "_main"):
        parser.print_help()
        return 2
    return int(args._main(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
