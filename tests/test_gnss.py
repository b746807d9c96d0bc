"""GnssSensor through its ports: white noise, dropouts and outliers vs parameters."""

import numpy as np
import pytest
from sensor_rig import DURATION, _within


def test_gnss_noise_dropouts_and_outliers(run):
    logs, prm = run
    g = prm["gnss"]
    fixes = logs["gnss"]
    assert len(fixes) == pytest.approx(DURATION * g.rate_hz, abs=2)
    valid = fixes[fixes[:, 1] > 0.5]
    err = valid[:, 2:5] - valid[:, 5:8]
    inl = np.linalg.norm(err, axis=1) < 5.0
    frac_out = 1 - inl.mean()
    assert frac_out == pytest.approx(g.outlier_probability, abs=0.05)
    assert _within(err[inl, :2].std(), g.noise_sigma, 0.2)
    assert _within(err[inl, 2].std(), g.vertical_noise_sigma, 0.25)
    assert 0.0 < 1 - len(valid) / len(fixes) < 0.4  # some fixes lost in dropouts
