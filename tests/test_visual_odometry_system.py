"""VisualOdometrySystem through its ports, on VTK-rendered frames of a textured scene."""

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U
from test_visual_odometry import rendered  # noqa: F401 - the rendered-frames fixture

from hexdrake.localization.params import VisualOdometryParams
from hexdrake.systems.visual_odometry_system import VisualOdometrySystem


def _images(rgb, depth):
    h, w = depth.shape
    color = ImageRgba8U(w, h)
    color.mutable_data[:] = rgb
    d = ImageDepth32F(w, h)
    d.mutable_data[..., 0] = depth
    return color, d


def test_tracks_a_known_motion_then_reports_the_loss(rendered):  # noqa: F811
    images, poses, K = rendered
    # Body = camera frame, starting at the first camera pose: X_WB_vo must follow the camera.
    system = VisualOdometrySystem(
        VisualOdometryParams(), K, RigidTransform(), poses["a"], rate_hz=15.0
    )
    ctx = system.CreateDefaultContext()
    sim = Simulator(system, ctx)
    color_port, depth_port = system.GetInputPort("color_image"), system.GetInputPort("depth_image")

    def frame(name, t):
        color, depth = _images(*images[name])
        color_port.FixValue(ctx, color)
        depth_port.FixValue(ctx, depth)
        sim.AdvanceTo(t)

    frame("a", 0.01)  # processed at t = 0
    frame("b", 1 / 15 + 0.01)  # processed at t = 1/15
    assert system.GetOutputPort("vo_tracked").Eval(ctx)[0] == 1.0
    assert abs(system.GetOutputPort("vo_stamp").Eval(ctx)[0] - 1 / 15) < 1e-9
    X = system.GetOutputPort("X_WB_vo").Eval(ctx)
    assert np.linalg.norm(X.translation() - poses["b"].translation()) < 0.005
    for k in range(2, 6):  # a featureless view: no features, no tracking
        frame("sky", k / 15 + 0.01)
    assert system.GetOutputPort("vo_tracked").Eval(ctx)[0] == 0.0
    assert system.GetOutputPort("vo_lost").Eval(ctx)[0] == 1.0
    # While lost, the pose output holds the last tracked pose.
    assert system.GetOutputPort("X_WB_vo").Eval(ctx).IsNearlyEqualTo(X, 1e-9)
    assert len(system.frame_ms) == 6
