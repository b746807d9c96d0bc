"""A depth image rendered by Drake's VTK renderer of boxes on flat ground, seen by the RGB-D camera
(SensorsConfig defaults) on a body 0.25 m up at the origin: shared by the mapping-stage tests."""

import numpy as np
from pydrake.geometry import Box, MakeRenderEngineVtk, RenderEngineVtkParams
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from hexdrake.diagrams.sensors import make_rgbd_sensor, rgbd_cameras
from hexdrake.localization.params import SensorsConfig


def render_boxes(boxes, pitch_deg: float = 30.0):
    """boxes: (x, y, yaw, size_x, size_y, height) standing on the ground. The camera C is 0.1 m
    above the body B, looking along +x of the body, pitched down by pitch_deg (Drake camera
    frame: +z optical, +y down). Returns (depth image, CameraInfo, X_WB, X_BC)."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    W = plant.world_body()
    plant.RegisterVisualGeometry(
        W, RigidTransform([0, 0, -0.5]), Box(20, 20, 1.0), "ground", [0.5, 0.5, 0.5, 1]
    )
    for k, (x, y, yaw, sx, sy, h) in enumerate(boxes):
        X = RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, h / 2])
        plant.RegisterVisualGeometry(W, X, Box(sx, sy, h), f"box{k}", [0.8, 0.2, 0.2, 1])
    plant.Finalize()
    X_WB = RigidTransform([0.0, 0.0, 0.25])
    R_BC = RollPitchYaw(-np.pi / 2 - np.radians(pitch_deg), 0, -np.pi / 2).ToRotationMatrix()
    X_BC = RigidTransform(R_BC, [0.08, 0.0, 0.1])
    params = SensorsConfig()
    sensor = builder.AddSystem(make_rgbd_sensor(scene_graph.world_frame_id(), X_WB @ X_BC, params))
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    depth = sensor.depth_image_32F_output_port().Eval(sensor.GetMyContextFromRoot(ctx))
    _, depth_camera = rgbd_cameras(params)
    return depth, depth_camera.core().intrinsics(), X_WB, X_BC
