"""A run never loses its results and never listens beyond this machine (issue 16): `--out` checked
before anything starts, SIGINT / SIGTERM stop at the next step and keep every output, checkpoints
while running, a raising stage ends with status `error` and its outputs, `--overwrite` clears a
previous run, Meshcat binds loopback. On the `tiny` scenario, kinematic."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hexdrake.cli import main as cli_main
from hexdrake.localization.trajectory import read_tum
from hexdrake.runs.interrupt import StopRequest, stop_on_signals
from hexdrake.runs.outputs import (
    OutputDirError,
    check_out_dir,
    previous_run_files,
    remove_previous_run,
)

ROOT = Path(__file__).resolve().parent.parent
TINY = ["--scenario", "tiny", "--fidelity", "kinematic", "--localization", "truth"]


# -- listening sockets, read from /proc (no psutil) -------------------------------------------
def _hex_address(text: str, v6: bool) -> str:
    raw = bytes.fromhex(text)
    if not v6:
        return socket.inet_ntop(socket.AF_INET, raw[::-1])
    # /proc/net/tcp6 holds the address as four host-order 32-bit words
    words = b"".join(raw[k : k + 4][::-1] for k in range(0, 16, 4))
    return socket.inet_ntop(socket.AF_INET6, words)


def listening_addresses(pid: int) -> list[tuple[str, int]]:
    """(address, port) of every TCP socket in LISTEN state that process `pid` holds."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            link = os.readlink(fd)
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    for table, v6 in (("tcp", False), ("tcp6", True)):
        path = Path(f"/proc/{pid}/net/{table}")
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:  # 0A: TCP_LISTEN
                addr, port = f[1].split(":")
                out.append((_hex_address(addr, v6), int(port, 16)))
    return out


LOOPBACK = ("127.0.0.1", "::1")


@pytest.mark.timeout(60)
def test_listening_addresses_reads_a_socket_of_ours():
    """The /proc reader against sockets whose address is known."""
    with socket.socket() as s, socket.socket() as w:
        s.bind(("127.0.0.1", 0))
        s.listen()
        w.bind(("0.0.0.0", 0))
        w.listen()
        found = listening_addresses(os.getpid())
        assert ("127.0.0.1", s.getsockname()[1]) in found
        assert ("0.0.0.0", w.getsockname()[1]) in found


@pytest.mark.timeout(60)
def test_meshcat_for_recording_binds_loopback_on_a_free_port():
    from hexdrake.runs.meshcat import open_meshcat

    before = set(listening_addresses(os.getpid()))
    m = open_meshcat(show=False)
    new = set(listening_addresses(os.getpid())) - before
    assert new == {("127.0.0.1", m.port())}
    assert not 7000 <= m.port() <= 7099  # a free port, not Drake's fixed range
    shown = open_meshcat(show=True)  # the live view: localhost too
    new = set(listening_addresses(os.getpid())) - before - {("127.0.0.1", m.port())}
    assert new and all(addr in LOOPBACK for addr, _ in new)
    assert "localhost" in shown.web_url()
    del m, shown


# -- the output folder ------------------------------------------------------------------------
@pytest.mark.timeout(30)
def test_out_dir_checks(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x")
    with pytest.raises(OutputDirError, match="is a file"):
        check_out_dir(f)
    with pytest.raises(OutputDirError, match="file, not a folder"):
        check_out_dir(f / "sub")
    with pytest.raises(OutputDirError, match="cannot create|not writable"):
        check_out_dir("/proc/hexdrake-out")  # /proc takes no new folders, not even from root
    new = check_out_dir(tmp_path / "new" / "deeper")
    assert new.is_dir() and list(new.iterdir()) == []  # created, and the probe file is gone
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.json").write_text("{}")
    with pytest.raises(OutputDirError, match="previous run.*--overwrite"):
        check_out_dir(run)
    assert check_out_dir(run, overwrite=True) == run


@pytest.mark.timeout(30)
def test_overwrite_removes_the_previous_runs_files_only(tmp_path):
    for name in ("metrics.json", "map.npz", "trajectory_est.tum", "map_t30.hxmap",
                 ".map.npz.abc123.tmp", "notes.txt", "my_scenario.yaml"):  # fmt: skip
        (tmp_path / name).write_text("old")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "metrics.json").write_text("{}")
    names = {p.name for p in previous_run_files(tmp_path)}
    assert names == {"metrics.json", "map.npz", "trajectory_est.tum", "map_t30.hxmap",
                     ".map.npz.abc123.tmp"}  # fmt: skip
    remove_previous_run(tmp_path)
    assert {p.name for p in tmp_path.iterdir()} == {"notes.txt", "my_scenario.yaml", "sub"}
    assert (tmp_path / "sub" / "metrics.json").exists()


@pytest.mark.timeout(60)
def test_cli_refuses_a_bad_out_before_anything_starts(tmp_path, capsys):
    f = tmp_path / "taken"
    f.write_text("x")
    assert cli_main(["explore", *TINY, "--out", str(f), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "is a file" in err and str(f) in err
    old = tmp_path / "old_run"
    old.mkdir()
    (old / "metrics.json").write_text('{"status": "complete"}')
    assert cli_main(["explore", *TINY, "--out", str(old), "--quiet"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert (old / "metrics.json").read_text() == '{"status": "complete"}'  # untouched


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    "flags, expect",
    [
        (["--time-limit", "0"], "--time-limit must be a positive number"),
        (["--time-limit", "-1"], "got -1.0"),
        (["--time-limit", "nan"], "got nan"),
        (["--checkpoint-s", "-5"], "--checkpoint-s must be >= 0"),
    ],
)
def test_cli_refuses_meaningless_time_flags(flags, expect, capsys):
    assert cli_main(["explore", *TINY, *flags, "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expect in err[0]


# -- signals ------------------------------------------------------------------------------------
@pytest.mark.timeout(30)
def test_first_signal_asks_a_stop_and_the_second_is_not_softened():
    # Python's own handlers to start from, as a fresh `hexdrake` process has them (another
    # test's library may have left others: the conftest fixture puts them back after it)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    stop = StopRequest()
    with stop_on_signals(stop):
        os.kill(os.getpid(), signal.SIGINT)
        assert stop and stop.reason == "SIGINT" and stop.signal == signal.SIGINT
        with pytest.raises(KeyboardInterrupt):  # a second Ctrl-C: Python's own behaviour
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)  # the handler runs at the next bytecode; never reached
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def _wait_for(predicate, proc, timeout_s: float, what: str):
    """Polls until predicate() is true; fails if the process ends first or time runs out."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"exited {proc.returncode} before {what}:\n{err[-3000:]}")
        time.sleep(0.2)
    proc.kill()
    pytest.fail(f"no {what} within {timeout_s} s")


def _metrics_status(path: Path):
    try:
        return json.loads(path.read_text())["status"]
    except (FileNotFoundError, json.JSONDecodeError, KeyError):
        return None


@pytest.mark.timeout(300)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_the_run_and_keeps_every_output(tmp_path, sig):
    """A checkpoint (status running) appears while the run goes on; the signal then stops it at
    the next step and every output is written for the time reached. Paced at real time, so the
    46 s the tiny world takes to explore cannot end the run first."""
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hexdrake", "explore", *TINY, "--out", str(out), "--quiet",
         "--checkpoint-s", "2", "--realtime-rate", "1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
        env=os.environ | {"PYTHONPATH": str(ROOT)},
    )  # fmt: skip
    try:
        _wait_for(lambda: _metrics_status(out / "metrics.json") == "running", proc, 240,
                  "checkpoint")  # fmt: skip
        checkpoint = json.loads((out / "metrics.json").read_text())
        assert checkpoint["exploration_time_s"] >= 2.0
        assert {"map.npz", "map.png", "trajectory_true.tum", "trajectory_est.tum"} <= {
            p.name for p in out.iterdir()
        }
        assert not (out / "replay.html").exists()  # written at the end only
        # Nothing listens beyond this machine (the replay's Meshcat, started without --meshcat).
        addresses = listening_addresses(proc.pid)
        assert addresses and all(addr in LOOPBACK for addr, _ in addresses), addresses
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + sig, stderr[-3000:]
    assert "meshcat" not in (stdout + stderr).lower()  # not asked for: nothing said about it
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "interrupted" and m["interrupted_by"] == signal.Signals(sig).name
    t_end = m["exploration_time_s"]
    assert checkpoint["exploration_time_s"] <= t_end < 46.0
    true = read_tum(out / "trajectory_true.tum")
    est = read_tum(out / "trajectory_est.tum")
    assert len(true) == len(est) > 40  # 20 Hz
    assert t_end - 0.05 - 1e-6 <= true.t[-1] <= t_end + 1e-6
    assert np.allclose(true.p[0, :2], [1.0, 1.0], atol=0.02)  # tiny's start
    with np.load(out / "map.npz", allow_pickle=False) as z:
        assert np.isfinite(z["elevation"]).sum() > 100
    assert "<html" in (out / "replay.html").read_text()[:2000].lower()
    assert not list(out.glob(".*.tmp"))


# -- a stage that raises ------------------------------------------------------------------------
@pytest.mark.timeout(300)
def test_a_stage_raising_ends_the_run_with_its_outputs(tmp_path):
    from hexdrake.diagrams.exploration import build_exploration_diagram
    from hexdrake.runs.exploration import ExplorationRun, RunOptions, write_outputs
    from hexdrake.scenarios import load_scenario
    from hexdrake.systems.exploration_system import ExplorationSystem

    class BrokenExplorer(ExplorationSystem):
        """The explorer with a bug that shows at t = 3 s."""

        def __init__(self, params):
            super().__init__(params)
            self.DeclarePeriodicPublishEvent(0.5, 0.0, self._check)

        def _check(self, context):
            if context.get_time() >= 3.0:
                raise RuntimeError("explorer bug at t=3")

    exp = build_exploration_diagram(
        load_scenario("tiny"), fidelity="kinematic", source="truth", explorer_system=BrokenExplorer
    )
    run = ExplorationRun(exp, RunOptions(out_dir=str(tmp_path), checkpoint_s=0))
    result = run.run()
    m = result.metrics
    assert m["status"] == "error"
    assert "explorer bug at t=3" in m["error"] and "RuntimeError" in m["error"]
    assert "Traceback" in m["traceback"] and "_check" in m["traceback"]
    assert 2.9 <= m["exploration_time_s"] <= 3.01
    write_outputs(run, result, tmp_path)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["status"] == "error" and saved["traceback"] == m["traceback"]
    true = read_tum(tmp_path / "trajectory_true.tum")
    assert len(true) >= 59 and true.t[-1] <= 3.0 + 1e-9  # 20 Hz up to the failure
    assert (tmp_path / "map.npz").exists()


@pytest.mark.timeout(180)
def test_a_checkpoint_leaves_no_cyclic_garbage_for_a_map_update_to_collect(tmp_path):
    """The checkpoint's pictures (matplotlib figures: reference cycles) are collected in the
    checkpoint, between updates: a full collection inside a later map update took 60 ms."""
    import gc

    from hexdrake.diagrams.exploration import build_exploration_diagram
    from hexdrake.runs.exploration import ExplorationRun, RunOptions
    from hexdrake.scenarios import load_scenario

    exp = build_exploration_diagram(load_scenario("tiny"), fidelity="kinematic", source="truth")
    run = ExplorationRun(exp, RunOptions(out_dir=str(tmp_path), time_limit_s=2.0, checkpoint_s=0,
                                         catch_signals=False))  # fmt: skip
    run.run()
    gc.collect()
    gc.disable()  # nothing collects behind the test's back
    try:
        run.write_checkpoint(1.0)
        left = gc.collect()
    finally:
        gc.enable()
    assert (tmp_path / "map.png").exists()
    assert left < 200, f"{left} objects of cyclic garbage left by the checkpoint"


# -- the run reads exported ports ---------------------------------------------------------------
@pytest.mark.timeout(300)
def test_run_reads_slam_stats_and_the_whole_map_from_exported_ports():
    """metrics.json `slam` is the value of the diagram's `slam_stats` port, and the map scored
    is the value of its `elevation_map` port: here both replaced by constants."""
    import dataclasses

    from pydrake.common.value import AbstractValue
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantValueSource

    from hexdrake.diagrams.exploration import build_exploration_diagram
    from hexdrake.mapping import ElevationMap
    from hexdrake.runs.exploration import ExplorationRun, RunOptions
    from hexdrake.scenarios import load_scenario

    s = load_scenario("tiny")
    exp = build_exploration_diagram(s, fidelity="kinematic", source="tracking")
    builder = DiagramBuilder()
    inner = builder.AddSystem(exp.diagram)
    for k in range(exp.diagram.num_output_ports()):
        port = exp.diagram.get_output_port(k)
        if port.get_name() not in ("slam_stats", "elevation_map"):  # replaced below
            builder.ExportOutput(port, port.get_name())
    stats = {"submaps": 2, "closures_accepted": 1, "closures_rejected": {"gate": 3},
             "kept_megabytes": np.float64(1.5), "max_update_ms": 12.0, "mean_update_ms": 4.0}  # fmt: skip
    src = builder.AddSystem(ConstantValueSource(AbstractValue.Make(stats)))
    builder.ExportOutput(src.get_output_port(), "slam_stats")
    empty = builder.AddSystem(ConstantValueSource(AbstractValue.Make(ElevationMap(s.mapping))))
    builder.ExportOutput(empty.get_output_port(), "elevation_map")
    outer = builder.Build()
    assert inner is exp.diagram
    run = ExplorationRun(dataclasses.replace(exp, diagram=outer), RunOptions(time_limit_s=3.0))
    m = run.run().metrics
    assert m["status"] == "time_limit"
    assert m["slam"] == {**stats, "kept_megabytes": 1.5}
    assert m["explored_area_m2"] == 0.0  # the exported (empty) map, not the mapper's
    real = exp.diagram.GetOutputPort("elevation_map").Eval(inner.GetMyContextFromRoot(run.context))
    assert np.isfinite(real.dense_all().elevation).sum() > 100
    assert json.dumps(m)  # plain JSON
    # The run samples the exported pose ports itself (its monitor, 20 Hz): the very samples the
    # diagram's own loggers take.
    result = run._result("running", 0, 1.0, None)
    for ours, logger in ((result.true_trajectory, exp.true_logger),
                         (result.est_trajectory, exp.est_logger)):  # fmt: skip
        theirs = logger.arrays()
        assert len(theirs[0]) == 61  # 0 ... 3 s
        for a, b in zip(ours, theirs, strict=True):
            assert a.shape == b.shape and np.allclose(a, b, atol=1e-12)


@pytest.mark.timeout(300)
def test_cli_overwrite_replaces_the_previous_run_whole(tmp_path, capsys):
    """A seed-3 run into a seed-4 folder left seed-4 trajectories and a stale map_t30.hxmap
    beside the new files: with --overwrite the old run's files go first, the user's stay."""
    out = tmp_path / "out"
    out.mkdir()
    for name in ("metrics.json", "map_t30.hxmap", "trajectory_est.tum", ".map.npz.x1.tmp"):
        (out / name).write_text("old run")
    (out / "notes.txt").write_text("mine")
    argv = ["explore", *TINY, "--out", str(out), "--quiet", "--time-limit", "1", "--overwrite"]
    assert cli_main(argv) == 0, capsys.readouterr().err
    names = {p.name for p in out.iterdir()}
    assert "map_t30.hxmap" not in names and ".map.npz.x1.tmp" not in names
    assert {"metrics.json", "trajectory_est.tum", "notes.txt"} <= names
    assert json.loads((out / "metrics.json").read_text())["status"] == "time_limit"
    assert (out / "trajectory_est.tum").read_text().startswith("# t x y z")
    assert (out / "notes.txt").read_text() == "mine"
