"""Draw the Drake diagram of a scenario as an SVG (or .png / .dot): by default the whole
exploration diagram (plant, sensors, localization, mapper, explorer, follower, gait), with
--walk the walking station alone; from `Diagram.GetGraphvizString` rendered by pydot/Graphviz.
Without Graphviz's `dot` it says how to install it and writes the .dot source instead (exit 1).
"""

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="flat", help="built-in scenario name or YAML path")
    parser.add_argument("--out", default="diagram.svg", help="output file (.svg, .png or .dot)")
    parser.add_argument(
        "--depth", type=int, default=1, help="levels of nested diagrams to expand (default 1)"
    )
    parser.add_argument(
        "--walk", action="store_true", help="the walking station only (no exploration stages)"
    )
    parser.add_argument("--fidelity", choices=("dynamic", "kinematic"), default=None)


def main(args: argparse.Namespace) -> int:
    from pathlib import Path

    from hexdrake.scenarios import ScenarioError, load_scenario

    if args.depth < 0:
        print(f"hexdrake diagram: --depth must be 0 or more, got {args.depth}", file=sys.stderr)
        return 2
    out_path = Path(args.out)
    if out_path.suffix.lower() not in (".svg", ".png", ".dot"):
        print(f"hexdrake diagram: --out {args.out}: give a .svg, .png or .dot file",
              file=sys.stderr)  # fmt: skip
        return 2
    if not out_path.parent.is_dir():
        print(f"hexdrake diagram: --out {args.out}: the folder {out_path.parent} does not exist",
              file=sys.stderr)  # fmt: skip
        return 2
    if out_path.is_dir():
        print(f"hexdrake diagram: --out {args.out} is a folder; give a file name",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as e:
        print(f"hexdrake diagram: {e}", file=sys.stderr)
        return 2
    from hexdrake.diagrams.drawing import stage_groups, write_diagram

    try:
        if args.walk:
            from hexdrake.diagrams.hexapod import build_walk_diagram

            diagram, groups = build_walk_diagram(scenario, [0.0, 0.0]), None
        else:
            from hexdrake.diagrams.exploration import build_exploration_diagram

            exp = build_exploration_diagram(scenario, fidelity=args.fidelity)
            diagram, groups = exp.diagram, stage_groups(exp)
    except ValueError as e:  # a scenario the builder refuses (e.g. --walk of a tracked robot)
        print(f"hexdrake diagram: {e}", file=sys.stderr)
        return 2
    try:
        out = write_diagram(diagram, args.out, args.depth, groups)
    except RuntimeError as e:  # no Graphviz: the source beside, which any Graphviz renders later
        dot = write_diagram(diagram, Path(args.out).with_suffix(".dot"), args.depth, groups)
        print(f"hexdrake diagram: {e}", file=sys.stderr)
        print(f"wrote {dot} instead (render it with: dot -Tsvg {dot} -o {args.out})")
        return 1
    print(f"wrote {out}")
    return 0
