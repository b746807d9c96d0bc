"""Visual odometry on images rendered by Drake's VTK RgbdSensor of a textured scene."""

import cv2
import numpy as np
import pytest
from pydrake.geometry import (
    Box,
    GeometryInstance,
    MakeRenderEngineVtk,
    PerceptionProperties,
    RenderEngineVtkParams,
    RenderLabel,
    SceneGraph,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import DiagramBuilder

from hexdrake.diagrams.sensors import camera_intrinsics, make_rgbd_sensor
from hexdrake.localization.params import SensorsConfig, VisualOdometryParams
from hexdrake.localization.visual_odometry import VisualOdometry

# Camera looking along world +x, pitched 0.6 rad down, 0.3 m above a textured floor.
X_WC1 = RigidTransform(RollPitchYaw(-np.pi / 2 - 0.6, 0.0, -np.pi / 2), [0.0, 0.0, 0.3])
MOTION = RigidTransform(RollPitchYaw(0.01, -0.02, 0.05), [0.04, 0.01, 0.005])  # in world


def _texture(path):
    rng = np.random.default_rng(0)
    img = (rng.random((64, 64, 3)) * 255).astype(np.uint8)
    img = cv2.resize(img, (1024, 1024), interpolation=cv2.INTER_NEAREST)
    for _ in range(400):  # sharp blobs: corners at many scales
        c = tuple(int(v) for v in rng.integers(0, 1024, 2))
        cv2.circle(img, c, int(rng.integers(4, 30)), tuple(int(v) for v in rng.integers(0, 255, 3)),
                   -1)  # fmt: skip
    cv2.imwrite(str(path), img)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """Colour and depth images at a list of camera poses, plus the intrinsics."""
    folder = tmp_path_factory.mktemp("vo")
    tex = folder / "tex.png"
    _texture(tex)
    poses = {
        "a": X_WC1,
        "b": MOTION.multiply(X_WC1),
        "c": RigidTransform(RollPitchYaw(0, 0, 0.02), [0.01, -0.01, 0.0]).multiply(X_WC1),
        # looking up at the empty sky: no features at all
        "sky": RigidTransform(RollPitchYaw(-np.pi / 2 + 0.8, 0.0, -np.pi / 2), [0.0, 0.0, 0.3]),
    }
    cfg = SensorsConfig()
    builder = DiagramBuilder()
    sg = builder.AddSystem(SceneGraph())
    sg.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    src = sg.RegisterSource("scene")
    boxes = [
        ("floor", [0.6, 0.0, -0.05], [1.6, 1.6, 0.1]),
        ("b1", [0.7, 0.25, 0.08], [0.2, 0.25, 0.16]),
        ("b2", [0.55, -0.3, 0.05], [0.25, 0.2, 0.1]),
    ]
    for name, xyz, size in boxes:
        g = GeometryInstance(RigidTransform(xyz), Box(*size), name)
        props = PerceptionProperties()
        props.AddProperty("phong", "diffuse_map", str(tex))
        props.AddProperty("label", "id", RenderLabel(1))
        g.set_perception_properties(props)
        sg.RegisterAnchoredGeometry(src, g)
    sensors = {}
    for k, X in poses.items():
        s = builder.AddSystem(make_rgbd_sensor(sg.world_frame_id(), X, cfg))
        builder.Connect(sg.get_query_output_port(), s.query_object_input_port())
        sensors[k] = s
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    images = {}
    for k, s in sensors.items():
        sc = s.GetMyContextFromRoot(ctx)
        rgb = s.color_image_output_port().Eval(sc).data.copy()
        depth = s.depth_image_32F_output_port().Eval(sc).data[..., 0].copy()
        images[k] = (rgb, depth)
    return images, poses, camera_intrinsics(cfg)


def _relative_error(X_est_12: np.ndarray, X_true_12: RigidTransform) -> tuple[float, float]:
    T = X_true_12.GetAsMatrix4()
    dt = np.linalg.norm(X_est_12[:3, 3] - T[:3, 3])
    R = X_est_12[:3, :3].T @ T[:3, :3]
    return float(dt), float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))


def test_vo_recovers_known_camera_motion(rendered):
    images, poses, K = rendered
    vo = VisualOdometry(VisualOdometryParams(), K)  # body = camera, starting at identity
    r1 = vo.process(0.0, *images["a"])
    r2 = vo.process(1 / 15, *images["b"])
    assert r1.tracked and r2.tracked and r2.state == "tracking"
    assert r2.inliers >= 50
    true_12 = poses["a"].inverse().multiply(poses["b"])
    dt, dang = _relative_error(r2.X_WB, true_12)
    assert dt < 0.004  # m: within a few mm of the 4.2 cm motion
    assert dang < np.radians(0.3)


def test_vo_body_frame_and_start_pose(rendered):
    images, poses, K = rendered
    X_BC = RigidTransform(RollPitchYaw(-np.pi / 2 - 0.6, 0.0, -np.pi / 2), [0.1, 0.0, 0.05])
    X_WB0 = poses["a"].multiply(X_BC.inverse())  # start the odometry at the true body pose
    vo = VisualOdometry(VisualOdometryParams(), K, X_BC.GetAsMatrix4(), X_WB0.GetAsMatrix4())
    vo.process(0.0, *images["a"])
    r = vo.process(1 / 15, *images["b"])
    X_WB_true = poses["b"].multiply(X_BC.inverse()).GetAsMatrix4()
    assert np.linalg.norm(r.X_WB[:3, 3] - X_WB_true[:3, 3]) < 0.006


def test_vo_loses_track_on_a_featureless_view_and_relocalizes(rendered):
    images, poses, K = rendered
    prm = VisualOdometryParams()
    vo = VisualOdometry(prm, K)
    assert vo.process(0.0, *images["a"]).tracked
    assert vo.process(0.07, *images["b"]).tracked
    states = [vo.process(0.14 + 0.07 * k, *images["sky"]) for k in range(prm.lost_after_frames)]
    assert not any(s.tracked for s in states)
    assert states[-1].state == "lost"
    r = vo.process(1.0, *images["c"])  # back over the textured floor
    assert r.tracked and r.state == "relocalized"
    true_1c = poses["a"].inverse().multiply(poses["c"])
    dt, dang = _relative_error(r.X_WB, true_1c)
    assert dt < 0.006 and dang < np.radians(0.5)


def test_vo_rejects_bad_intrinsics():
    with pytest.raises(ValueError, match="3x3"):
        VisualOdometry(VisualOdometryParams(), np.eye(4))
