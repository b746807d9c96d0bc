"""PoseCorrectionSystem through its ports: pose_estimate = pose_correction * pose_odometry."""

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from hexdrake.systems.pose_correction import PoseCorrectionSystem


def test_applies_the_world_frame_correction_to_the_odometry_pose():
    sys_ = PoseCorrectionSystem()
    ctx = sys_.CreateDefaultContext()
    X_odom = RigidTransform(RotationMatrix.MakeZRotation(0.3), [2.0, 1.0, 0.25])
    C = RigidTransform(RotationMatrix.MakeZRotation(-0.05), [0.1, -0.2, 0.01])
    sys_.GetInputPort("pose_odometry").FixValue(ctx, X_odom)
    sys_.GetInputPort("pose_correction").FixValue(ctx, C)
    X = sys_.GetOutputPort("pose_estimate").Eval(ctx)
    # by hand: p = R_C p_odom + t_C, R = R_C R_odom
    c, s = np.cos(-0.05), np.sin(-0.05)
    p = np.array([[c, -s], [s, c]]) @ [2.0, 1.0] + [0.1, -0.2]
    assert np.allclose(X.translation(), [*p, 0.26])
    yaw = np.arctan2(X.rotation().matrix()[1, 0], X.rotation().matrix()[0, 0])
    assert np.isclose(yaw, 0.25)
    sys_.GetInputPort("pose_correction").FixValue(ctx, RigidTransform())
    assert sys_.GetOutputPort("pose_estimate").Eval(ctx).IsExactlyEqualTo(X_odom)
