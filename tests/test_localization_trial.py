"""The localization trial: the teleoperation script and (slow) one short end-to-end trial."""

import json
import subprocess
import sys

import numpy as np
import pytest

from hexdrake.diagrams.localization_trial import TrailParams, teleoperation_script


def _integrate(times, cmds, dt=0.001):
    """Unicycle integration of the zero-order-hold script: the commanded path."""
    x = y = th = 0.0
    for k in range(len(times) - 1):
        v, w = cmds[:, k]
        n = int(round((times[k + 1] - times[k]) / dt))
        for _ in range(n):
            x += v * np.cos(th) * dt
            y += v * np.sin(th) * dt
            th += w * dt
    return x, y, th


def test_script_trails_are_closed_rectangles():
    trail = TrailParams(length=1.0, width=0.5, speed=0.1, turn_rate=0.5)
    times, cmds = teleoperation_script(2, trail)
    assert cmds.shape == (2, len(times))
    x, y, th = _integrate(times, cmds)
    assert abs(x) < 1e-3 and abs(y) < 1e-3
    assert th == pytest.approx(2 * 2 * np.pi, abs=5e-3)  # two full turns (1 ms steps)
    walked = np.sum(np.diff(times) * cmds[0, :-1])
    assert walked == pytest.approx(2 * 2 * (1.0 + 0.5))
    assert np.all(cmds[:, -1] == 0)  # ends standing


def test_script_rejects_bad_trails():
    with pytest.raises(ValueError, match="at least one trail"):
        teleoperation_script(0, TrailParams())
    with pytest.raises(ValueError, match="must be positive"):
        teleoperation_script(1, TrailParams(length=-1.0))
    with pytest.raises(ValueError, match="must be positive"):
        teleoperation_script(1, TrailParams(width=float("nan")))


def test_command_rejects_bad_trail_list():
    r = subprocess.run(
        [sys.executable, "-m", "hexdrake", "localization-trial", "--trails", "10,x"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "trail counts" in r.stderr


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_short_trial_end_to_end(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "hexdrake", "localization-trial", "--trials", "1", "--trails",
         "1", "--scenario", "flat", "--trail-length", "0.3", "--trail-width", "0.2",
         "--out", str(tmp_path), "--json", "--quiet"],
        capture_output=True, text=True, timeout=1200,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    src = out["trials"][0]["sources"]
    assert set(src) == {"vo", "vo_fused", "tracking"}
    assert src["tracking"]["loc_failed"] == 0
    assert src["vo_fused"]["ate_t_mean_cm"] < 10.0
    for name in ("reference", "vo", "vo_fused", "tracking"):
        assert (tmp_path / f"trial1_{name}.tum").is_file()
    assert (tmp_path / "trial1_trajectories.png").is_file()


def test_each_trial_has_its_own_world_and_noise():
    from hexdrake.commands.localization_trial import _seeded
    from hexdrake.scenarios import load_scenario

    s = load_scenario("blocks")
    t1, t2, t3 = (_seeded(s, 0, k) for k in (1, 2, 3))
    assert t1.terrain.seed == s.terrain.seed  # trial 1 is the scenario's own world
    assert len({t1.terrain.seed, t2.terrain.seed, t3.terrain.seed}) == 3
    assert len({t.sensors.tracking.seed for t in (t1, t2, t3)}) == 3
    assert s.terrain.seed == load_scenario("blocks").terrain.seed  # the scenario is not changed
