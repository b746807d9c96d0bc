"""Stage state lives in the Drake Context (issue: SLAM back end / Context state): two contexts of
one system are independent, and a fresh context starts from the initial state."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from hexdrake.localization.params import LocalizationConfig, SensorsConfig
from hexdrake.systems.localization_system import LocalizationSystem

pytestmark = pytest.mark.timeout(60)


def test_fused_filters_of_two_contexts_are_independent():
    X0 = RigidTransform(RollPitchYaw(0, 0, 0.0), [1.0, 2.0, 0.1])
    sys = LocalizationSystem(LocalizationConfig(), SensorsConfig(), X0, "vo_fused")
    a, b = sys.CreateDefaultContext(), sys.CreateDefaultContext()
    for ctx in (a, b):
        sys.GetInputPort("linear_acceleration").FixValue(ctx, [0.0, 0.0, 9.81])
        sys.GetInputPort("vo_stamp").FixValue(ctx, [-1.0])
        sys.GetInputPort("vo_tracked").FixValue(ctx, [0.0])
        sys.GetInputPort("X_WB_vo").FixValue(ctx, X0)
    sys.GetInputPort("angular_velocity").FixValue(a, [0.0, 0.0, 0.5])  # a turns ...
    sys.GetInputPort("angular_velocity").FixValue(b, [0.0, 0.0, 0.0])  # ... b stands still
    from pydrake.systems.analysis import Simulator

    Simulator(sys, a).AdvanceTo(1.0)
    yaw = RollPitchYaw(sys.GetOutputPort("pose_estimate").Eval(a).rotation()).yaw_angle()
    assert yaw == pytest.approx(0.5, abs=0.02)  # 1 s at 0.5 rad/s
    b_pose = sys.GetOutputPort("pose_estimate").Eval(b)
    assert np.allclose(b_pose.GetAsMatrix4(), X0.GetAsMatrix4(), atol=1e-9)
    assert sys.fusion(b).t_imu == 0.0 and sys.fusion(a).t_imu == pytest.approx(1.0, abs=0.01)
    fresh = sys.CreateDefaultContext()
    assert sys.fusion(fresh).t_imu == 0.0
