"""A robot process (`hexdrake explore --share`) and an operator process (`hexdrake operator
--connect`) on 127.0.0.1, started and stopped here: a goal sent by the station is reached, pause
stops the robot, save writes the robot's and the station's file, clear empties both maps, and
at the end the station's map equals the robot's map.npz. The recorded log reads back."""

import os
import queue
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A hexdrake subprocess whose stdout lines are collected by a thread."""

    def __init__(self, args, log_path, stdin=False):
        env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
        self.err = open(log_path, "w")
        self.p = subprocess.Popen(
            [sys.executable, "-m", "hexdrake", *args],
            stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=self.err,
            text=True,
            cwd=str(log_path.parent),
            env=env,
        )
        self.lines: queue.Queue = queue.Queue()
        self.all: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.p.stdout:
            self.all.append(line.rstrip())
            self.lines.put(line.rstrip())

    def send(self, line: str) -> None:
        self.p.stdin.write(line + "\n")
        self.p.stdin.flush()

    def wait_for(self, pattern: str, timeout: float = 60.0) -> re.Match:
        end = time.monotonic() + timeout
        rx = re.compile(pattern)
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                if self.p.poll() is not None and self.lines.empty():
                    break
                continue
            m = rx.search(line)
            if m:
                return m
        raise AssertionError(f"no line matching {pattern!r}; last lines: {self.all[-8:]}")

    def stop(self):
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(10)
            except subprocess.TimeoutExpired:
                self.p.kill()
        self.err.close()


def command(proc: Proc, line: str) -> int:
    """Sends an input line; the id the station gave the command."""
    proc.send(line)
    return int(proc.wait_for(r"^sent (\d+) ").group(1))


def status(proc: Proc, pattern=r"^status ", timeout=30.0) -> dict:
    m = proc.wait_for(pattern, timeout)
    w = m.string.split()
    return {"mode": w[1], "xy": (float(w[2]), float(w[3])), "tiles": int(w[5]),
            "epoch": int(w[7]), "area": float(w[9])}  # fmt: skip


@pytest.mark.timeout(300)
def test_robot_and_operator_processes(tmp_path):
    port = free_port()
    url = f"tcp://127.0.0.1:{port}"
    out = tmp_path / "robot"
    robot = Proc(
        ["explore", "--scenario", "tiny", "--fidelity", "kinematic", "--localization", "truth",
         "--time-limit", "90", "--realtime-rate", "3", "--quiet", "--checkpoint-s", "0",
         "--share", url, "--log", str(tmp_path / "run.lcmlog"), "--out", str(out)],
        tmp_path / "robot.err",
    )  # fmt: skip
    station_map = tmp_path / "station.npz"
    op = None
    try:
        deadline = time.monotonic() + 120
        while "sharing:" not in (tmp_path / "robot.err").read_text():
            assert robot.p.poll() is None, (tmp_path / "robot.err").read_text()
            assert time.monotonic() < deadline
            time.sleep(0.2)
        op = Proc(["operator", "--connect", url, "--save-map", str(station_map)],
                  tmp_path / "operator.err", stdin=True)  # fmt: skip
        s = status(op, timeout=60)
        # garbage from a third peer: refused with the reason in the robot's log, no crash
        import math

        import zmq

        from hexdrake.messages import command_t

        bad = zmq.Context.instance().socket(zmq.DEALER)
        bad.setsockopt(zmq.LINGER, 0)
        bad.connect(url)
        nan_goal = command_t()
        nan_goal.id, nan_goal.station, nan_goal.kind = 99, "intruder", command_t.GOAL
        nan_goal.goal = [math.nan, 1.0]
        for frames in ([b"robot/telemetry", b"x"], [b"robot/command", b"\x01\x02"],
                       [b"robot/command", nan_goal.encode()], [b"only one frame"]):  # fmt: skip
            bad.send_multipart(frames)
        # pause while it explores (first: once the goal below is reached, the tiny scenario may
        # be explored and the run over before a later pause): the robot stops; then resume
        status(op, r"^status (selecting|following) ")
        k = command(op, "pause")
        op.wait_for(rf"^ack {k} pause: pause$")
        a = status(op, r"^status paused ")
        time.sleep(3.0)  # 9 simulated seconds
        b = status(op, r"^status paused ")
        assert np.hypot(a["xy"][0] - b["xy"][0], a["xy"][1] - b["xy"][1]) < 0.01
        k = command(op, "resume")
        op.wait_for(rf"^ack {k} resume: resume$")
        # a goal: planned on the robot's map, followed, reached; the robot waits there
        k = command(op, "goal 2.6 1.6 wait")
        op.wait_for(rf"^ack {k} goal: goal \(2\.60, 1\.60\) accepted \(in progress\)")
        op.wait_for(rf"^ack {k} goal: reached$", timeout=120)
        s = status(op, r"^status waiting ")
        assert np.hypot(s["xy"][0] - 2.6, s["xy"][1] - 1.6) <= 0.15
        # save: the robot's map_<t>.npz in its --out, the station's file
        k = command(op, "save")
        m = op.wait_for(rf"^ack {k} save_map: saved (map_[0-9.]+\.npz)$")
        assert (out / m.group(1)).is_file()
        assert station_map.is_file()
        from hexdrake.mapping.elevation_map import ElevationMap

        saved = ElevationMap.load(out / m.group(1))
        assert saved.tile_count > 10
        # clear: both maps start again (waiting, so the new map is what one view sees)
        before = status(op)
        k = command(op, "clear")
        op.wait_for(rf"^ack {k} clear_map: map cleared$")
        after = status(op, r"^status waiting .* epoch 1 ", timeout=30)
        assert after["area"] < 0.6 * before["area"]
        assert after["tiles"] < before["tiles"]
        k = command(op, "resume")
        op.wait_for(rf"^ack {k} resume: resume$")
        assert robot.p.wait(240) == 0
        err = (tmp_path / "robot.err").read_text()
        assert "unknown channel 'robot/telemetry'" in err
        assert "refused a message on command: command: not a command_t" in err or (
            "truncated" in err
        )
        assert "goal must be finite" in err and "refused a frame of 1 parts" in err
        bad.close(0)
        time.sleep(2.0)  # the last updates reach the station
        op.send("quit")
        assert op.p.wait(30) == 0
    finally:
        if op is not None:
            op.stop()
        robot.stop()
    # at the end the station's map is the robot's (heights within the 5 mm quantum)
    from hexdrake.mapping.elevation_map import ElevationMap

    r = ElevationMap.load(out / "map.npz")
    st = ElevationMap.load(station_map)
    b = r.known_bounds()
    A, B = r.dense(*b), st.dense(*b)
    known = np.isfinite(A.elevation)
    assert known.sum() > 500
    assert np.array_equal(known, np.isfinite(B.elevation))
    assert np.max(np.abs(A.elevation[known] - B.elevation[known])) <= 0.0025 + 1e-6
    assert np.array_equal(A.cell_class, B.cell_class)
    # the log: every channel, events in simulated microseconds, commands and acks included
    rep = subprocess.run(
        [sys.executable, "-m", "hexdrake", "replay", str(tmp_path / "run.lcmlog")],
        capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=60,
    )  # fmt: skip
    assert rep.returncode == 0, rep.stderr
    for ch in ("map", "pose", "path", "status", "command", "ack"):
        assert f"robot/{ch}" in rep.stdout
