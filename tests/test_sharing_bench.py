"""`hexdrake bench sharing`: the stream figures on a hand-made recording (a robot mapping a
growing area), the byte accounting against the messages sent, convergence after losses, and
the command's JSON keys (a contract) on a short tiny run."""

import json

import numpy as np
import pytest

from hexdrake.mapping import MapParams
from hexdrake.mapping.elevation_map import ElevationMap
from hexdrake.sharing import SharingParams
from hexdrake.sharing.stream import Frame, play


def recording(seconds=40, seed=0):
    import copy

    rng = np.random.default_rng(seed)
    m = ElevationMap(MapParams(resolution=0.15))
    frames = []
    for t in range(seconds):
        p = np.array([0.1 * t, 0.0, 0.3])
        xy = p[:2] + rng.uniform(-2.5, 2.5, (4000, 2))
        m.insert(np.c_[xy, 0.1 * np.sin(2 * xy[:, 0])], p + [0, 0, 0.2])
        m.process(p, time=float(t))
        frames.append(Frame(float(t), copy.deepcopy(m), p, np.array([[0.0, 0.0], [1.0, 0.0]])))
    return frames


@pytest.mark.timeout(120)
def test_play_lossless_and_under_loss():
    frames = recording()
    prm = SharingParams()
    a = play(frames, prm, 0.0)
    assert a["max_height_error_m"] <= 0.0025 + 1e-6 and a["class_mismatch_fraction"] == 0.0
    assert a["map_updates"] == len(frames)
    assert 0 < a["mean_kbps"] <= a["peak_kbps"] <= (prm.burst_bytes + prm.rate_bytes_s) * 8e-3
    assert a["other_kbps"] > 0
    b = play(frames, prm, 0.3, seed=1, loss_until=25.0)
    assert b["last_loss_s"] is not None and b["last_loss_s"] < 25.0
    assert b["converged_s"] is not None and 0 < b["converged_s"] <= 10.0
    assert b["resends_asked"] > 0


@pytest.mark.timeout(300)
def test_bench_sharing_json_keys(capsys):
    from hexdrake.cli import main

    assert main(["bench", "sharing", "--scenario", "tiny", "--time-limit", "8", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("window_m", "resolution_m", "mean_kbps", "peak_kbps", "other_kbps",
                "max_height_error_m", "class_mismatch_fraction", "loss", "converged_s"):  # fmt: skip
        assert key in out, key
    assert out["window_m"] == 18.0 and out["resolution_m"] == 0.15 and out["loss"] == 0.1
