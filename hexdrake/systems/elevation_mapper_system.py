"""ElevationMapperSystem: the mapping stage of the exploration diagram (thesis 4.1, 4.3).

At the map rate (5 Hz) it back-projects the depth image, places the cloud in the world with the
*estimated* pose, inserts it, processes the cache window around the estimated position and
publishes an immutable MapSnapshot. The live ElevationMap is the system's resource (like a
driver's device handle): contexts share it, and `reset()` starts a new map.

With loop closure (hexdrake.localization.loop_closure, `localization.loop_closure.enabled`), the
pose input is the drifting odometry: every scan is kept, registered on earlier visits, and the
map is rebuilt from the kept scans whenever the pose graph moves them; `pose_correction` is the
world-frame correction to apply to the odometry pose (identity without loop closure).
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageDepth32F

from hexdrake.localization.loop_closure import LoopClosure
from hexdrake.localization.params import LoopClosureParams
from hexdrake.mapping import DenseLayers, ElevationMap, MapParams, MapSnapshot
from hexdrake.mapping.depth import depth_to_points_C
from hexdrake.mapping.elevation_map import rebuild_map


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
        loop_closure: LoopClosureParams | None = None,
    ):
        super().__init__()
        self.params = params
        self._intrinsics = pinhole(camera_info)
        self._X_BC = RigidTransform(X_BC)
        self._min_depth = min_depth
        self._stride = stride
        self.loop_closure_params = loop_closure if loop_closure and loop_closure.enabled else None
        self.map = ElevationMap(params)
        self.loop_closure: LoopClosure | None = None
        self.rebuilds = 0  # maps rebuilt after a loop closure moved the kept scans
        self.reset()
        self.DeclareAbstractInputPort("depth_image", AbstractValue.Make(ImageDepth32F()))
        self.DeclareAbstractInputPort("pose_estimate", AbstractValue.Make(RigidTransform()))
        # [x, y, radius] from the exploration stage: clear untraversable cells there (4.3.6).
        self.DeclareAbstractInputPort("clear_request", AbstractValue.Make(np.zeros(0)))
        self._snapshot_index = self.DeclareAbstractState(AbstractValue.Make(_empty_snapshot()))
        self.DeclareStateOutputPort("map", self._snapshot_index)
        self._correction_index = self.DeclareAbstractState(AbstractValue.Make(RigidTransform()))
        self.DeclareStateOutputPort("pose_correction", self._correction_index)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)  # update now (tests, tools)

    def reset(self) -> None:
        """A new, empty map and no kept scans; the pose correction reached so far is kept, so
        the corrected pose does not jump."""
        self.map = ElevationMap(self.params)
        if self.loop_closure_params is not None:
            base = None if self.loop_closure is None else self.loop_closure.correction()
            self.loop_closure = LoopClosure(
                self.loop_closure_params, self._X_BC.GetAsMatrix4(), base=base
            )

    def _update(self, context, state) -> None:
        X_WB = self.get_input_port(1).Eval(context)
        lc = self.loop_closure
        t = context.get_time()
        p_C = self._points_C(context, lc.params.depth_stride if lc is not None else self._stride)
        if lc is not None:
            X_WB = RigidTransform(lc.add_scan(t, X_WB.GetAsMatrix4(), p_C))
            p_C = lc.scans[-1].points_C.astype(np.float64)  # the kept cloud, as a rebuild sees it
        self._insert(self.map, X_WB, p_C)
        if lc is not None and lc.try_close(t):
            self._rebuild()
            X_WB = RigidTransform(lc.corrected(lc.scans[-1].X_WB_odom))
            self.map.process_all(X_WB.translation(), time=t)  # beyond the window too
        else:
            self.map.process(X_WB.translation(), time=t)
        clear = self.get_input_port(2)
        if clear.HasValue(context):
            # after process(), so this snapshot carries it; the next process() undoes it (4.3.6)
            req = np.asarray(clear.Eval(context), dtype=float)
            if req.size == 3:
                self.map.clear_untraversable(req[:2], float(req[2]))
        state.get_mutable_abstract_state(self._snapshot_index).set_value(self.map.snapshot())
        if lc is not None:
            state.get_mutable_abstract_state(self._correction_index).set_value(
                RigidTransform(lc.correction())
            )

    def _points_C(self, context, stride: int) -> np.ndarray:
        depth_port = self.get_input_port(0)
        if not depth_port.HasValue(context):
            return np.zeros((0, 3))
        fx, fy, cx, cy = self._intrinsics
        return depth_to_points_C(
            depth_port.Eval(context).data,
            fx,
            fy,
            cx,
            cy,
            min_depth=self._min_depth,
            max_depth=self.params.sensor_range,
            stride=stride,
        )

    def _insert(self, m: ElevationMap, X_WB: RigidTransform, p_C: np.ndarray) -> None:
        m.insert_from_camera(p_C, (X_WB @ self._X_BC).GetAsMatrix4(), X_WB.translation())

    def _rebuild(self) -> None:
        """The map again from every kept scan at its corrected pose (rebuild_map; a clear
        request lasts one update, so none is replayed); classes come from process_all."""
        lc = self.loop_closure
        clouds = [sc.points_C for sc in lc.scans]
        m = rebuild_map(self.params, clouds, lc.scan_poses(), self._X_BC.GetAsMatrix4())
        m.time = self.map.time
        self.map = m
        self.rebuilds += 1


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
