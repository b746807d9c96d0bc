"""Draw the Drake diagram of a scenario's walking station (plant, scene graph, gait controller,
command source) as an SVG, from `Diagram.GetGraphvizString` rendered by pydot/Graphviz `dot`.
"""

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="flat", help="built-in scenario name or YAML path")
    parser.add_argument("--out", default="diagram.svg", help="output file (.svg, .png or .dot)")
    parser.add_argument(
        "--depth", type=int, default=1, help="levels of nested diagrams to expand (default 1)"
    )


def main(args: argparse.Namespace) -> int:
    from hexdrake.scenarios import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as e:
        print(f"hexdrake diagram: {e}", file=sys.stderr)
        return 2
    import pydot

    from hexdrake.diagrams.hexapod import build_walk_diagram

    diagram = build_walk_diagram(scenario, [0.0, 0.0])
    dot = diagram.GetGraphvizString(max_depth=args.depth)
    out = str(args.out)
    if out.endswith(".dot"):
        with open(out, "w") as f:
            f.write(dot)
    else:
        (graph,) = pydot.graph_from_dot_data(dot)
        fmt = "png" if out.endswith(".png") else "svg"
        try:
            graph.write(out, format=fmt)
        except FileNotFoundError:
            print("hexdrake diagram: Graphviz 'dot' is not installed", file=sys.stderr)
            return 2
    print(f"wrote {out}")
    return 0
