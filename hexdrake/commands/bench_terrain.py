"""Terrain benchmark: per terrain kind, generation and mesh export time (cold and cached),
collision and render triangle counts, the contact cost of six sphere feet resting on it (as a
real-time factor) and one 424 x 240 depth render."""

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--size", type=float, default=8.0, help="terrain side, m")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")


def main(args: argparse.Namespace) -> int:
    import sys

    from hexdrake.runs.terrain_bench import benchmark

    try:
        res = benchmark(size=args.size)
    except ValueError as e:  # e.g. a size too small for one of the kinds (the tunnel's minimum)
        print(f"error: {e}", file=sys.stderr)
        return 2
    cols = list(res[0])
    print(" ".join(f"{c:>19s}" for c in cols))
    for r in res:
        print(" ".join(f"{r[c]!s:>19s}" for c in cols))
    if args.json:
        print(json.dumps({"terrain": res}))
    return 0
