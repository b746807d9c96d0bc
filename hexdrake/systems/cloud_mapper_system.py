"""CloudMapperSystem: the elevation mapper fed by a deskewed LIDAR sweep instead of a depth image
(issue 12): ElevationMapperSystem with its `point_cloud` input connected, the LIDAR's mount as
its sensor frame C and no camera (same pipeline, same outputs).

The `point_cloud` input is a StampedCloud (world points of the sweep deskewed with the pose
estimate); ElevationMapperSystem inserts each sweep once, at the first map update after it
completes. C is the LIDAR's mount frame (x_C forward, the noise model's depth axis along
+z_C = x_B).
"""

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.sensors import CameraInfo

from hexdrake.systems.elevation_mapper_system import ElevationMapperSystem


def mount_frame(p_BS) -> RigidTransform:
    """X_BC of the LIDAR: at its origin, +z_C along the robot's forward axis."""
    R = RotationMatrix(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))
    return RigidTransform(R, np.asarray(p_BS, dtype=float))


class CloudMapperSystem(ElevationMapperSystem):
    def __init__(self, params, X_BC: RigidTransform, *, period_s: float = 0.2, **kwargs):
        super().__init__(params, CameraInfo(2, 2, 1.0), X_BC, period_s=period_s, **kwargs)
