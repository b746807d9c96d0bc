"""A run's mapping-stage inputs recorded (hexdrake.slam.recording) and replayed offline through
the SLAM back end (`hexdrake bench slam --replay`, hexdrake.runs.slam_replay)."""

import json

import numpy as np
import pytest

from hexdrake.cli import main as cli_main
from hexdrake.mapping.elevation_map import ElevationMap
from hexdrake.runs.slam_replay import ReplayError, replay_run
from hexdrake.slam.recording import InputRecorder, RecordingError, read_inputs, read_meta

TINY_SLAM = """\
name: tiny-slam
terrain:
  kind: chimney
  size: [4.0, 3.0]
  seed: 1
  chimney:
    chimney_radius: 0.0
    step_fraction: 0.0
robot:
  start: [1.0, 1.0, 0.0]
mapping:
  resolution: 0.075
  max_step: 0.08
  sensor_range: 3.0
localization:
  loop_closure:
    min_age: 0.3
    submap_distance: 0.5
time_limit_s: 300
"""


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    (d / "tiny-slam.yaml").write_text(TINY_SLAM)
    out = d / "run"
    code = cli_main([
        "explore", "--scenario", str(d / "tiny-slam.yaml"), "--fidelity", "kinematic",
        "--localization", "tracking", "--out", str(out), "--record-mapper-inputs", "--quiet",
    ])  # fmt: skip
    assert code == 0
    return out


@pytest.mark.timeout(600)
def test_a_replay_reproduces_the_live_run_exactly(recorded_run):
    live = json.loads((recorded_run / "metrics.json").read_text())
    meta = read_meta(recorded_run / "mapper_inputs")
    assert meta["source"] == "tracking" and meta["loop_closure"] is True
    n = sum(1 for _ in read_inputs(recorded_run / "mapper_inputs"))
    assert n == live["modules"]["mapping"]["updates"]  # every update, none twice
    r = replay_run(recorded_run, keep_map=True)
    assert r["updates"] == n and not r["interrupted"]
    # the closures happened, and the same ones: the run is not trivial
    assert live["slam"]["closures_accepted"] >= 1
    for key in ("closures_accepted", "match_accepted", "submaps", "kept_megabytes"):
        assert r["slam"][key] == live["slam"][key], key
    assert r["map_rmse_cm"] == pytest.approx(100 * live["map_rmse_m"], abs=0.005)
    assert r["coverage"] == pytest.approx(live["coverage"], abs=1e-4)
    # cell for cell the map the run wrote
    a = ElevationMap.load(recorded_run / "map.npz").dense_all()
    b = r["map"].dense_all()
    assert np.allclose(a.origin, b.origin) and a.shape == b.shape
    assert np.array_equal(a.elevation, b.elevation, equal_nan=True)
    assert np.array_equal(a.cell_class, b.cell_class)
    # the corrected pose is the run's: its ATE against the truth is the run's trajectory's
    est = np.loadtxt(recorded_run / "trajectory_est.tum")
    tru = np.loadtxt(recorded_run / "trajectory_true.tum")
    k = min(len(est), len(tru))
    live_ate = 100 * np.sqrt(np.mean(np.sum((est[:k, 1:3] - tru[:k, 1:3]) ** 2, axis=1)))
    assert r["ate_cm"] == pytest.approx(live_ate, rel=0.25, abs=0.3)


@pytest.mark.timeout(600)
def test_overrides_change_the_back_end_only(recorded_run, capsys):
    # without the loop closure the corrected pose is the odometry's, to the bit
    r = replay_run(recorded_run, {"localization.loop_closure.enabled": False})
    assert r["ate_cm"] == r["ate_odometry_cm"] and r["slam"] == {}
    assert r["overrides"] == {"localization.loop_closure.enabled": False}
    # the command prints the table and one JSON line
    assert cli_main(["bench", "slam", "--replay", str(recorded_run), "--set",
                     "localization.loop_closure.enabled=false", "--json"]) == 0  # fmt: skip
    lines = capsys.readouterr().out.strip().splitlines()
    assert "map RMSE [cm]" in "\n".join(lines)
    assert json.loads(lines[-1])["ate_cm"] == r["ate_cm"]
    # a key outside the back end's is refused (it would change the truth scored)
    assert cli_main(["bench", "slam", "--replay", str(recorded_run), "--set",
                     "robot.start=[1.0, 1.0, 0.0]"]) == 2  # fmt: skip
    assert "back end's keys" in capsys.readouterr().err
    # the recording's own folder given: its run is the one above
    r2 = replay_run(recorded_run / "mapper_inputs", {"localization.loop_closure.enabled": False})
    assert r2["ate_cm"] == r["ate_cm"]
    # a misspelt key is refused with its name
    assert cli_main(["bench", "slam", "--replay", str(recorded_run), "--set",
                     "localization.loop_closure.no_such_key=1"]) == 2  # fmt: skip
    assert "no_such_key" in capsys.readouterr().err


def test_recorder_round_trip_and_bad_recordings(tmp_path):
    rng = np.random.default_rng(0)
    rec = InputRecorder(tmp_path / "r", np.eye(4), meta={"source": "tracking"}, chunk_updates=3)
    sent = []
    for k in range(7):
        X = np.eye(4)
        X[:3, 3] = rng.normal(size=3)
        pts = rng.normal(size=(k * 5, 3))  # the first update is empty
        clear = np.array([1.0, 2.0, 0.5]) if k == 4 else None
        if k == 5:
            rec.mark_reset()  # the operator cleared the map before this update
        rec.add(0.2 * k, X, pts, clear)
        sent.append((0.2 * k, X, pts, clear))
    rec.close()
    assert rec.chunks == 3  # 3 + 3 + the open chunk's 1, written at close
    got = list(read_inputs(tmp_path / "r"))
    assert len(got) == 7
    for (t, X, p, c), (t2, X2, p2, c2) in zip(sent, got, strict=True):
        assert t == t2 and np.array_equal(X, X2) and np.array_equal(p, p2)
        assert (c is None and c2 is None) or np.array_equal(c, c2)
    assert [r[4] for r in read_inputs(tmp_path / "r", with_reset=True)] == [
        k == 5 for k in range(7)
    ]
    with pytest.raises(RecordingError, match="already holds"):
        InputRecorder(tmp_path / "r", np.eye(4))
    (tmp_path / "left").mkdir()  # chunks left without a meta.json: not mixed with new ones
    (tmp_path / "left" / "chunk_000000.npz").write_bytes(b"x")
    with pytest.raises(RecordingError, match="already holds"):
        InputRecorder(tmp_path / "left", np.eye(4))
    with pytest.raises(RecordingError, match="closed"):
        rec.add(2.0, np.eye(4), np.zeros((0, 3)))
    # a lost chunk, a truncated one, an object array, another version: clear errors
    (tmp_path / "r" / "chunk_000001.npz").rename(tmp_path / "r" / "chunk_000009.npz")
    with pytest.raises(RecordingError, match="chunk 000001 is missing"):
        list(read_inputs(tmp_path / "r"))
    (tmp_path / "r" / "chunk_000009.npz").rename(tmp_path / "r" / "chunk_000001.npz")
    data = (tmp_path / "r" / "chunk_000001.npz").read_bytes()
    (tmp_path / "r" / "chunk_000001.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match="chunk_000001"):
        list(read_inputs(tmp_path / "r"))
    with open(tmp_path / "r" / "chunk_000001.npz", "wb") as f:
        np.savez(f, t=np.zeros(1), X=np.array([object()]), n=np.zeros(1, int),
                 points=np.zeros((0, 3)), clear=np.zeros((1, 3)))  # fmt: skip
    with pytest.raises(RecordingError, match="chunk_000001"):
        list(read_inputs(tmp_path / "r"))
    meta = json.loads((tmp_path / "r" / "meta.json").read_text())
    (tmp_path / "r" / "meta.json").write_text(json.dumps(meta | {"version": 99}))
    with pytest.raises(RecordingError, match="version 99"):
        read_meta(tmp_path / "r")
    with pytest.raises(RecordingError, match="no meta.json"):
        read_meta(tmp_path)
    with pytest.raises(ReplayError, match="scenario.yaml"):
        (tmp_path / "run" / "mapper_inputs").mkdir(parents=True)
        (tmp_path / "run" / "mapper_inputs" / "meta.json").write_text(json.dumps(meta))
        replay_run(tmp_path / "run")


def test_record_needs_out_and_one_robot(tmp_path, capsys):
    assert cli_main(["explore", "--scenario", "tiny", "--record-mapper-inputs", "--quiet"]) == 2
    assert "--out" in capsys.readouterr().err
    assert cli_main(["explore", "--scenario", "tiny", "--robots", "2", "--out", str(tmp_path),
                     "--record-mapper-inputs", "--quiet"]) == 2  # fmt: skip
    assert "not a team's" in capsys.readouterr().err


def test_overwrite_removes_a_previous_recording_and_nothing_else(tmp_path):
    from hexdrake.runs.outputs import previous_run_files, remove_previous_run

    rec = tmp_path / "mapper_inputs"
    rec.mkdir()
    for name in ("meta.json", "chunk_000000.npz", "chunk_000001.npz", ".chunk_000002.npz.x.tmp"):
        (rec / name).write_bytes(b"x")
    (tmp_path / "metrics.json").write_text("{}")
    (tmp_path / "notes.txt").write_text("mine")
    assert len(previous_run_files(tmp_path)) == 5
    remove_previous_run(tmp_path)
    assert not rec.exists() and (tmp_path / "notes.txt").exists()
    rec.mkdir()  # a user's own file in the folder keeps it
    (rec / "mine.txt").write_text("mine")
    (rec / "meta.json").write_text("{}")
    remove_previous_run(tmp_path)
    assert (rec / "mine.txt").exists() and not (rec / "meta.json").exists()
