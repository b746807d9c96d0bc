"""ReferenceLocalization through its ports: about 1 cm of slowly varying error at 20 Hz."""

import numpy as np
import pytest
from sensor_rig import DURATION, _within

from hexdrake.localization.params import ReferenceParams
from hexdrake.localization.sensor_models import reference_initial_error, reference_step


def test_reference_noise_about_1cm(run):
    logs, prm = run
    ref = logs["reference"]
    assert len(ref) == pytest.approx(DURATION * 20, abs=2)
    err = ref[:, 1:4] - ref[:, 8:11]
    p = prm["reference"]
    assert _within(err.std(), np.hypot(p.position_error_sigma, p.position_noise_sigma), 0.12)
    assert np.abs(err.mean(0)).max() < 0.003


def test_reference_error_is_slowly_varying():
    p = ReferenceParams()
    e = reference_initial_error(p)
    errs = []
    for k in range(20000):
        _, _, e = reference_step(p, e, np.zeros(3), np.array([0, 0, 0, 1.0]), k)
        errs.append(e)
    errs = np.array(errs)
    assert _within(errs.std(), p.position_error_sigma, 0.15)
    phi = np.exp(-1 / (p.rate_hz * p.error_time_constant))
    lag1 = np.mean([np.corrcoef(errs[:-1, i], errs[1:, i])[0, 1] for i in range(3)])
    assert lag1 == pytest.approx(phi, abs=0.02)
