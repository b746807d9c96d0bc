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
    import tempfile
    import time

    from hexdrake.runs.terrain_bench import benchmark
    from hexdrake.terrain.generators import KINDS

    cache = tempfile.mkdtemp(prefix="hexdrake-bench-")  # one cache: textures made once
    res, wall0 = [], time.perf_counter()
    for i, kind in enumerate(KINDS):
        print(
            f"[{i + 1}/{len(KINDS)}] {kind} {args.size:g} x {args.size:g} m "
            f"(wall {time.perf_counter() - wall0:.0f} s so far)",
            file=sys.stderr,
            flush=True,
        )
        try:
            res += benchmark(kinds=(kind,), size=args.size, cache_dir=cache)
        except ValueError as e:  # a size too small for this kind (the tunnel's minimum)
            print(f"skipped {kind}: {e}", file=sys.stderr)
    if not res:
        print(f"error: no terrain kind can be built at --size {args.size:g}", file=sys.stderr)
        return 2
    for r in res:  # the textures are generated once, before the first kind
        r["textures_s"] = res[0]["textures_s"]
    cols = list(res[0])
    print(" ".join(f"{c:>19s}" for c in cols))
    for r in res:
        print(" ".join(f"{r[c]!s:>19s}" for c in cols))
    if args.json:
        print(json.dumps({"terrain": res}))
    return 0
