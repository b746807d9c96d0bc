"""Builders that mount hexdrake's simulated sensors on the station (thesis 5.3.1, 5.4).

The RGB-D camera is Drake's RgbdSensor (VTK renderer "vtk") on the robot's `rgbd_optical` frame;
IMU, GNSS, tracking camera and reference localization are hexdrake systems fed by the plant.
"""

import numpy as np
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    RenderCameraCore,
)
from pydrake.math import RigidTransform
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from hexdrake.localization.params import SensorsConfig

RENDERER = "vtk"


def rgbd_range(params: SensorsConfig) -> tuple[float, float]:
    rng = params.rgbd_range or [0.2, 10.0]  # D435 (5.3.1)
    if len(rng) != 2 or not (0 < rng[0] < rng[1]):
        raise ValueError(f"sensors.rgbd_range must be [near, far] with 0 < near < far m, got {rng}")
    return float(rng[0]), float(rng[1])


def rgbd_cameras(params: SensorsConfig) -> tuple[ColorRenderCamera, DepthRenderCamera]:
    """The D435-class colour and depth cameras (same intrinsics, pixel-aligned)."""
    if params.rgbd_width <= 0 or params.rgbd_height <= 0:
        raise ValueError(
            f"sensors.rgbd_width/height must be positive pixels, got "
            f"{params.rgbd_width} x {params.rgbd_height}"
        )
    near, far = rgbd_range(params)
    info = CameraInfo(params.rgbd_width, params.rgbd_height, np.radians(params.rgbd_fov_y_deg))
    core = RenderCameraCore(RENDERER, info, ClippingRange(0.5 * near, 1.2 * far), RigidTransform())
    return ColorRenderCamera(core, False), DepthRenderCamera(core, DepthRange(near, far))


def camera_intrinsics(params: SensorsConfig) -> np.ndarray:
    """3x3 K of the RGB-D camera, as Drake's CameraInfo defines it."""
    return rgbd_cameras(params)[0].core().intrinsics().intrinsic_matrix()


def make_rgbd_sensor(parent_id, X_PC: RigidTransform, params: SensorsConfig) -> RgbdSensor:
    color, depth = rgbd_cameras(params)
    return RgbdSensor(parent_id, X_PC, color, depth)
