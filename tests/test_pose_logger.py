"""PoseLogger through its port: samples at its rate, scalar-last quaternions."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator

from hexdrake.systems.pose_logger import PoseLogger


def test_logs_at_its_rate_with_xyzw_quaternions():
    logger = PoseLogger(10.0, "X_WB")
    ctx = logger.CreateDefaultContext()
    X = RigidTransform(RotationMatrix.MakeZRotation(np.pi / 2), [1.0, 2.0, 3.0])
    logger.get_input_port(0).FixValue(ctx, X)
    Simulator(logger, ctx).AdvanceTo(1.0)
    t, p, q = logger.arrays()
    assert np.allclose(t, np.arange(0.0, 1.0 + 1e-9, 0.1))  # publish events include t = 1.0
    assert np.allclose(p, [1.0, 2.0, 3.0])
    s = np.sqrt(0.5)
    assert np.allclose(q, [0.0, 0.0, s, s])  # [qx qy qz qw]


def test_rejects_a_bad_rate_and_clears():
    with pytest.raises(ValueError, match="rate_hz"):
        PoseLogger(0.0)
    logger = PoseLogger(5.0)
    assert logger.arrays()[0].size == 0
