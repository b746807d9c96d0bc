"""ElevationMapperSystem: the mapping stage of the exploration diagram (thesis 4.1, 4.3).

At the map rate (5 Hz) it back-projects the depth image, places the cloud in the world with the
*estimated* pose, inserts it, processes the cache window around the estimated position and
publishes an immutable MapSnapshot. The live ElevationMap is the system's resource (like a
driver's device handle): contexts share it, and `reset()` starts a new map.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageDepth32F

from hexdrake.mapping import DenseLayers, ElevationMap, MapParams, MapSnapshot
from hexdrake.mapping.depth import depth_to_points_C, transform_points


class ElevationMapperSystem(LeafSystem):
    def __init__(
        self,
        params: MapParams,
        camera_info: CameraInfo,
        X_BC: RigidTransform,
        *,
        period_s: float = 0.2,
        min_depth: float = 0.2,
        stride: int = 1,
    ):
        super().__init__()
        self.params = params
        self._intrinsics = pinhole(camera_info)
        self._X_BC = RigidTransform(X_BC)
        self._min_depth = min_depth
        self._stride = stride
        self.map = ElevationMap(params)
        self.DeclareAbstractInputPort("depth_image", AbstractValue.Make(ImageDepth32F()))
        self.DeclareAbstractInputPort("pose_estimate", AbstractValue.Make(RigidTransform()))
        # [x, y, radius] from the exploration stage: clear untraversable cells there (4.3.6).
        self.DeclareAbstractInputPort("clear_request", AbstractValue.Make(np.zeros(0)))
        self._snapshot_index = self.DeclareAbstractState(AbstractValue.Make(_empty_snapshot()))
        self.DeclareStateOutputPort("map", self._snapshot_index)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)  # update now (tests, tools)

    def reset(self) -> None:
        self.map = ElevationMap(self.params)

    def _update(self, context, state) -> None:
        X_WB = self.get_input_port(1).Eval(context)
        X_WC = X_WB @ self._X_BC
        p_WB = X_WB.translation()
        clear = self.get_input_port(2)
        if clear.HasValue(context):
            req = np.asarray(clear.Eval(context), dtype=float)
            if req.size == 3:
                self.map.clear_untraversable(req[:2], float(req[2]))
        depth_port = self.get_input_port(0)
        if depth_port.HasValue(context):
            depth = depth_port.Eval(context).data
            fx, fy, cx, cy = self._intrinsics
            p_C = depth_to_points_C(
                depth,
                fx,
                fy,
                cx,
                cy,
                min_depth=self._min_depth,
                max_depth=self.params.sensor_range,
                stride=self._stride,
            )
            if len(p_C):
                R_WC = X_WC.rotation().matrix()
                p_W = transform_points(R_WC, X_WC.translation(), p_C)
                self.map.insert(p_W, X_WC.translation(), R_WC=R_WC, robot_position_W=p_WB)
        self.map.process(p_WB, time=context.get_time())
        state.get_mutable_abstract_state(self._snapshot_index).set_value(self.map.snapshot())


def pinhole(camera_info: CameraInfo) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) in pixels of a Drake CameraInfo."""
    return (
        camera_info.focal_x(),
        camera_info.focal_y(),
        camera_info.center_x(),
        camera_info.center_y(),
    )


def _empty_snapshot() -> MapSnapshot:
    """The map port's value before the first update: no cells."""
    z = np.zeros((0, 0))
    return MapSnapshot(DenseLayers(z, z, z.astype(np.uint8), z, np.zeros(2), 1.0), time=-1.0)
