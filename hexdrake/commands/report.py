"""Rebuilds report.html of a `hexdrake explore --out DIR` folder from the files in it (metrics.json,
the pictures, scenario.yaml, run_info.json): one self-contained page that opens offline.
"""

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", help="the --out folder of an explore run")


def main(args: argparse.Namespace) -> int:
    from hexdrake.evaluation.report import write_report

    try:
        path = write_report(args.dir)
    except (FileNotFoundError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0
