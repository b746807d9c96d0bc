"""The command-line commands (hexdrake.cli adds each module's arguments and main).

Argument types shared by the commands: a value argparse refuses names its flag
("argument --size: ...") and exits 2, instead of a traceback deep in a run."""

import argparse
import math


def int_at_least(low: int):
    """An argparse type: a whole number >= low."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        return value

    parse.__name__ = f"int >= {low}"
    return parse


def nonnegative_float(text: str) -> float:
    """An argparse type: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def tile_sizes(text: str) -> list[int]:
    """An argparse type: comma-separated whole numbers >= 1 ('' for none)."""
    if not text.strip():
        return []
    parse = int_at_least(1)
    return [parse(part.strip()) for part in text.split(",")]


def positive_seconds(flag: str, value: float | None) -> str | None:
    """An error line for a flag that must be a positive, finite number of seconds, else None."""
    if value is not None and not (math.isfinite(value) and value > 0):
        return f"{flag} must be a positive number of simulated seconds, got {value}"
    return None


def explore_meshcat(args: argparse.Namespace):
    """The Meshcat of an `explore` run (one robot or a team): a live view with --meshcat,
    --meshcat-host or --keep-serving (its URL printed), else with --out one on loopback, quiet,
    only to record replay.html; None without either."""
    import sys

    show = bool(args.meshcat or args.meshcat_host is not None or args.keep_serving)
    if not (show or args.out):
        return None
    from hexdrake.runs.meshcat import open_meshcat

    meshcat = open_meshcat(show=show, host=args.meshcat_host)
    if show:
        print(f"Meshcat: {meshcat.web_url()}", file=sys.stderr)
    return meshcat
