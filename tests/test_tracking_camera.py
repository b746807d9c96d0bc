"""TrackingCamera through its ports: drift proportional to the distance travelled."""

import numpy as np
import pytest
from pydrake.math import RotationMatrix
from sensor_rig import DURATION, pose_to_quat

from hexdrake.localization.sensor_models import tracking_constants


def test_tracking_camera_drift_proportional_to_distance(run):
    logs, prm = run
    trk = logs["tracking"]
    assert len(trk) == pytest.approx(DURATION * 200, abs=2)
    scale, _ = tracking_constants(prm["tracking"])
    travelled = np.linalg.norm(trk[:, 8:11] - trk[0, 8:11], axis=1)
    err = np.linalg.norm(trk[:, 1:4] - trk[:, 8:11], axis=1)
    np.testing.assert_allclose(err[1:], abs(scale) * travelled[1:], rtol=1e-6, atol=1e-9)
    ang = [RotationMatrix(pose_to_quat(r[4:8])).inverse().multiply(
        RotationMatrix(pose_to_quat(r[11:15]))).ToAngleAxis().angle() for r in trk[::200]]  # fmt: skip
    assert np.std(ang) < 0.01 and np.mean(ang) < 0.01
