"""The operator station (issue 13): connects to a robot that runs `hexdrake explore --share URL`,
builds its own map from the robot's messages and sends commands. Commands come from the
Meshcat page's controls (--meshcat: goal sliders and Go, Pause, Resume, Save map, Clear map,
Return to start) or, one a line, from standard input:

  goal X Y [wait]   go to (X, Y) m with A* on the robot's map, then explore again (or wait)
  pause | resume | save | clear | return [wait] | quit

Each command's acknowledgement is printed (and shown on the page). `save` writes the map on the
robot (map_<t>.npz in its --out) and on the station (--save-map, or map_station_<t>.npz). With
--log FILE.lcmlog instead of --connect it builds the map of a recorded run offline and exits.
"""

import argparse
import json
import queue
import signal
import sys
import threading
import time
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--connect", metavar="URL", help="the robot's --share URL (tcp://HOST:PORT)")
    src.add_argument("--log", metavar="FILE.lcmlog", help="build the map of a recorded run")
    parser.add_argument("--robot", default="robot", help="the robot's name (channel prefix)")
    parser.add_argument("--name", default="station", help="this station's name in commands")
    parser.add_argument("--save-map", default=None, metavar="FILE.npz",
                        help="write the station's map here (map.npz format) on save and at exit")  # fmt: skip
    parser.add_argument("--meshcat", action="store_true", help="map view and controls")
    parser.add_argument("--meshcat-port", type=int, default=None, metavar="PORT",
                        help="Meshcat port on 127.0.0.1 (0: any free port; default Drake's)")  # fmt: skip
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="exit after S wall seconds (default: at quit, end of input or Ctrl-C)")  # fmt: skip


def main(args: argparse.Namespace) -> int:
    from hexdrake.runs.station import Station, read_log

    station = Station(robot=args.robot, name=args.name, answer=args.log is None)
    if args.log is not None:
        if not Path(args.log).is_file():
            print(f"error: --log {args.log}: no such file", file=sys.stderr)
            return 2
        try:
            n = read_log(args.log, station)
        except OSError as e:
            print(f"error: --log {args.log}: {e}", file=sys.stderr)
            return 2
        if n == 0 and Path(args.log).stat().st_size > 0:
            print(f"error: --log {args.log}: no LCM event in it (not an LCM event log?)",
                  file=sys.stderr)  # fmt: skip
            return 2
        if args.save_map:
            station.save_map(args.save_map)
            print(f"wrote {args.save_map} ({station.receiver.tile_count} tiles)", file=sys.stderr)
        print(json.dumps({"events": n, **station.summary()}))
        return 0
    from hexdrake.runs.zmq_bridge import StationBridge, check_url

    try:
        check_url(args.connect)
    except ValueError as e:
        print(f"error: --connect: {e}", file=sys.stderr)
        return 2
    bridge = StationBridge(args.connect)
    view = None
    if args.meshcat:
        from hexdrake.runs.station_view import StationView

        view = StationView(port=args.meshcat_port)
        print(f"Meshcat: {view.url}", file=sys.stderr, flush=True)
    return _serve(args, station, bridge, view)


def _stdin_lines() -> "queue.Queue[str | None]":
    q: queue.Queue = queue.Queue()

    def read():
        for line in sys.stdin:
            q.put(line)
        q.put(None)  # end of input

    threading.Thread(target=read, daemon=True).start()
    return q


def parse_line(line: str) -> tuple[str, dict] | None:
    """('goal', {...}) etc. of one input line; None for a blank line; ValueError if unknown."""
    words = line.split()
    if not words:
        return None
    cmd, rest = words[0].lower(), words[1:]
    wait = "wait" in rest
    if cmd == "goal":
        nums = [w for w in rest if w != "wait"]
        if len(nums) != 2:
            raise ValueError("goal needs X Y (m), e.g. goal 1.5 2.0")
        return "goal", {"goal": [float(nums[0]), float(nums[1])], "wait_at_goal": wait}
    names = {"pause": "pause", "resume": "resume", "save": "save_map", "clear": "clear_map",
             "return": "return_to_start", "quit": "quit"}  # fmt: skip
    if cmd not in names:
        raise ValueError(f"unknown command {cmd!r}: goal X Y [wait], pause, resume, save, clear, "
                         "return [wait], quit")  # fmt: skip
    return names[cmd], {"wait_at_goal": wait} if cmd == "return" else {}


def _serve(args, station, bridge, view) -> int:
    stop = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.append(True))
    lines = _stdin_lines()
    t0 = time.monotonic()
    printed = 0
    input_open = True
    last_draw = last_line = 0.0
    try:
        while not stop:
            now = time.monotonic() - t0
            if args.duration is not None and now >= args.duration:
                break
            for ch, data in bridge.poll(timeout_ms=20):
                station.handle(ch, data, now)
            wanted = []
            while input_open:
                try:
                    line = lines.get_nowait()
                except queue.Empty:
                    break
                if line is None:
                    input_open = False
                    break
                try:
                    parsed = parse_line(line)
                except ValueError as e:
                    print(f"error: {e}", flush=True)
                    continue
                if parsed is not None:
                    wanted.append(parsed)
            if view is not None:
                wanted += view.pressed()
            for kind, kw in wanted:
                if kind == "quit":
                    stop.append(True)
                    break
                _send(station, bridge, kind, kw, args)
            for c in station.requests(now):
                bridge.send(station.command_channel(), c.encode())
            for a in station.acks[printed:]:
                if a.kind in ("refresh", "resend"):  # the map's own bookkeeping
                    continue
                print(f"ack {a.command_id} {a.kind}: {'' if a.accepted else 'REFUSED '}"
                      f"{a.detail}{'' if a.final else ' (in progress)'}", flush=True)  # fmt: skip
                if view is not None:
                    view.show_ack(a)
            printed = len(station.acks)
            if now - last_line >= 1.0 and station.status is not None:
                last_line = now
                print(status_line(station), flush=True)
            if view is not None and now - last_draw >= 0.5:
                view.draw(station)
                last_draw = now
    finally:
        if args.save_map:
            station.save_map(args.save_map)
            print(f"wrote {args.save_map} ({station.receiver.tile_count} tiles)", file=sys.stderr)
        bridge.close()
    print(json.dumps(station.summary()), flush=True)
    return 0


def status_line(station) -> str:
    """One line a second: mode, pose, the station's map (tiles, epoch, area)."""
    s, p, r = station.status, station.pose, station.receiver
    xy = "- -" if p is None else f"{p.position[0]:.3f} {p.position[1]:.3f}"
    return (f"status {s.mode} {xy} tiles {r.tile_count} epoch {r.epoch} area "
            f"{r.explored_area_m2():.2f} result {s.operator_result or '-'}")  # fmt: skip


def _send(station, bridge, kind: str, kw: dict, args) -> None:
    try:
        c = station.command(kind, **kw)
    except ValueError as e:
        print(f"error: {e}", flush=True)
        return
    bridge.send(station.command_channel(), c.encode())
    print(f"sent {c.id} {kind}", flush=True)
    if kind == "save_map":
        t = (station.last_utime or 0) / 1e6
        path = args.save_map or f"map_station_{t:.1f}.npz"
        station.save_map(path)
        print(f"station map: wrote {path}", flush=True)
