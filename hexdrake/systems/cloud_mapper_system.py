"""CloudMapperSystem: the elevation mapper fed by a deskewed LIDAR sweep instead of a depth image
(issue 12), wrapped from outside around ElevationMapperSystem (same pipeline, same outputs).

Input `point_cloud` (a StampedCloud: world points of the sweep deskewed with the pose estimate);
at each map update the sweep completed since the previous update (stamp in (t - period, t]) is
expressed in the sensor frame C by the current pose estimate and handed to the pipeline, which
maps it back by that same pose; a sweep is so inserted once, however many map updates it spans.
C is the LIDAR's mount frame (x_C forward, the noise model's depth axis along +z_C = x_B).
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.sensors import CameraInfo

from hexdrake.systems.elevation_mapper_system import ElevationMapperSystem
from hexdrake.systems.sweep_deskewer import StampedCloud


def mount_frame(p_BS) -> RigidTransform:
    """X_BC of the LIDAR: at its origin, +z_C along the robot's forward axis."""
    R = RotationMatrix(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))
    return RigidTransform(R, np.asarray(p_BS, dtype=float))


class CloudMapperSystem(ElevationMapperSystem):
    def __init__(self, params, X_BC: RigidTransform, *, period_s: float = 0.2, **kwargs):
        super().__init__(params, CameraInfo(2, 2, 1.0), X_BC, period_s=period_s, **kwargs)
        self._period_s = period_s
        self._X_CB = RigidTransform(X_BC).inverse().GetAsMatrix4()
        self.sweeps_inserted = 0
        self.DeclareAbstractInputPort("point_cloud", AbstractValue.Make(StampedCloud()))

    def _points_C(self, context) -> np.ndarray:
        port = self.GetInputPort("point_cloud")
        if not port.HasValue(context):
            return np.zeros((0, 3))
        cloud = port.Eval(context)
        t = context.get_time()
        if not (t - self._period_s < cloud.stamp <= t + 1e-9) or len(cloud.points_W) == 0:
            return np.zeros((0, 3))
        X_BW = self.GetInputPort("pose_estimate").Eval(context).inverse().GetAsMatrix4()
        X_CW = self._X_CB @ X_BW
        self.sweeps_inserted += 1
        return cloud.points_W @ X_CW[:3, :3].T + X_CW[:3, 3]
