"""ImuNoise (Drake Gyroscope/Accelerometer + noise) through its ports: noise vs densities."""

import numpy as np
import pytest
from sensor_rig import DURATION, W, _within

from hexdrake.localization.params import ImuParams
from hexdrake.localization.sensor_models import imu_step


def test_imu_noise_matches_density(run):
    logs, prm = run
    imu = logs["imu"]
    assert len(imu) == pytest.approx(DURATION * 200, abs=2)
    w, a = imu[:, :3], imu[:, 3:]
    np.testing.assert_allclose(w.mean(0), W, atol=2e-4)  # Drake's gyroscope: the true rate
    np.testing.assert_allclose(a.mean(0), 0.0, atol=3e-3)  # no gravity, constant velocity...
    sg = prm["imu"].gyro_noise_density * np.sqrt(200)
    sa = prm["imu"].accel_noise_density * np.sqrt(200)
    assert all(_within(s, sg, 0.08) for s in w.std(0))
    # ...but the spin makes the accelerometer at the centre read zero too: pure noise
    assert all(_within(s, sa, 0.08) for s in a.std(0))


def test_imu_bias_random_walk_grows_as_density_sqrt_t():
    p = ImuParams(gyro_noise_density=0.0, accel_noise_density=0.0, gyro_bias_walk=1e-3,
                  accel_bias_walk=1e-2, rate_hz=100.0)  # fmt: skip
    finals = []
    for seed in range(200):
        p.seed = seed
        b = np.zeros(6)
        for k in range(100):  # 1 s
            _, _, b = imu_step(p, b, np.zeros(3), np.zeros(3), k)
        finals.append(b)
    finals = np.array(finals)
    assert _within(finals[:, :3].std(), 1e-3, 0.15)
    assert _within(finals[:, 3:].std(), 1e-2, 0.15)
