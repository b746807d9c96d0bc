"""ElevationMapperSystem: the mapping stage of the exploration diagram (thesis 4.1, 4.3) with the
SLAM back end (hexdrake.slam, not in the thesis).

At the map rate (5 Hz) it back-projects the depth image (or takes the `point_cloud` input's
sweep, issue 12; points higher than mapping.max_height_above_robot above the robot are dropped)
and hands the cloud and the source's pose to hexdrake.slam.pipeline.MappingPipeline, which inserts, closes loops, re-fuses moved submaps
and processes the cache window. Its whole state (the map, submaps, pose graph, queued work) is
one abstract state of the Context (`SlamState`), so two contexts of one diagram are independent
and an update is a function of its context; the map snapshot and the pose correction are state
too, published on `map` and `pose_correction`. `slam_stats` gives the back end's figures
(metrics.json `slam`), `elevation_map` the whole live map (read it, never write it).

Without loop closure (truth, or `localization.loop_closure.enabled: false`), `pose_correction`
stays the identity and the pipeline is the thesis's.
"""

import copy
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageDepth32F

from hexdrake.localization.params import LoopClosureParams
from hexdrake.mapping import MapParams, MapSnapshot
from hexdrake.mapping.depth import depth_to_points_C
from hexdrake.mapping.layers import empty_snapshot
from hexdrake.slam.pipeline import MappingPipeline, SlamState
from hexdrake.systems.sweep_deskewer import StampedCloud
from hexdrake.timing import StageTimes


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
        bounds=None,
    ):
        """bounds: (K, 2) exploration bounds polygon, world metres (hexdrake.mapping.bounds)."""
        super().__init__()
        self.params = params
        self._intrinsics = pinhole(camera_info)
        self._X_BC = RigidTransform(X_BC)
        self._min_depth = min_depth
        lc = loop_closure if loop_closure is not None and loop_closure.enabled else None
        self.loop_closure_params = lc
        self._stride = lc.depth_stride if lc is not None else stride
        self.pipeline = MappingPipeline(params, self._X_BC.GetAsMatrix4(), lc, bounds)
        self.pipeline.warmup()  # compile the kernels now, not at the first map update
        # wall times of the Context's state copies and of whole updates (the callback plus the
        # copies since the last one: pydrake makes two around every unrestricted update),
        # bounded records for the figures
        self.copy_ms = StageTimes()
        self.update_total_ms = StageTimes()
        self._copies_seen = (0.0, 0.0)  # the copies' wall and CPU ms counted so far
        # a sink for the stage's inputs (hexdrake.slam.recording.InputRecorder), set by a run
        # that records them for an offline replay; not state: it only writes what it is given
        self.recorder = None
        self.DeclareAbstractInputPort("depth_image", AbstractValue.Make(ImageDepth32F()))
        # or a cloud of world points (a deskewed LIDAR sweep, issue 12): connect one of the two
        self.DeclareAbstractInputPort("point_cloud", AbstractValue.Make(StampedCloud()))
        self._period_s = period_s
        self.sweeps_inserted = 0
        self.DeclareAbstractInputPort("pose_estimate", AbstractValue.Make(RigidTransform()))
        # [x, y, radius] from the exploration stage: clear untraversable cells there (4.3.6).
        self.DeclareAbstractInputPort("clear_request", AbstractValue.Make(np.zeros(0)))
        self._state_index = self.DeclareAbstractState(
            AbstractValue.Make(_TimedState(self.pipeline.initial_state(), self.copy_ms))
        )
        self._snapshot_index = self.DeclareAbstractState(AbstractValue.Make(empty_snapshot()))
        self.DeclareStateOutputPort("map", self._snapshot_index)
        self._correction_index = self.DeclareAbstractState(AbstractValue.Make(RigidTransform()))
        self.DeclareStateOutputPort("pose_correction", self._correction_index)
        self.DeclareAbstractOutputPort(
            "slam_stats", lambda: AbstractValue.Make(dict()), self._calc_stats,
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)},
        )  # fmt: skip
        self.DeclareAbstractOutputPort(
            "elevation_map", lambda: AbstractValue.Make(object()), self._calc_map,
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)},
        )  # fmt: skip
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)  # update now (tests, tools)

    # -- state ---------------------------------------------------------------------------------
    def slam_state(self, context) -> SlamState:
        """The back end's state in this system's context (read it, never write it)."""
        return context.get_abstract_state(self._state_index).get_value().state

    def clear_map(self, context) -> None:
        """Starts a new, empty map in `context` (this system's, mutable): the operator's "clear
        map" (4.3.6). The pose correction reached so far is kept, so the pose does not jump."""
        value = context.get_mutable_abstract_state(self._state_index)
        old = value.get_value().state
        value.set_value(_TimedState(self.pipeline.cleared(old), self.copy_ms))
        if self.recorder is not None:  # the replay clears its map at the same point
            self.recorder.mark_reset()
        context.get_mutable_abstract_state(self._snapshot_index).set_value(empty_snapshot())

    def _update(self, context, state) -> None:
        X_WB = self.GetInputPort("pose_estimate").Eval(context)
        clear_port = self.GetInputPort("clear_request")
        clear = None
        if clear_port.HasValue(context):
            req = np.asarray(clear_port.Eval(context), dtype=float)
            clear = req if req.size == 3 else None
        st = state.get_mutable_abstract_state(self._state_index).get_mutable_value().state
        t0, c0 = time.perf_counter(), time.thread_time()
        p_C, sensor = self._points_C(context)
        prep = (  # the cloud from the sensor's data, without the render (the sensor's time)
            (time.perf_counter() - t0) * 1e3 - sensor[0],
            (time.thread_time() - c0) * 1e3 - sensor[1],
        )
        if self.recorder is not None:
            self.recorder.add(context.get_time(), X_WB.GetAsMatrix4(), p_C, clear)
        self.pipeline.update(st, context.get_time(), X_WB.GetAsMatrix4(), p_C, clear)
        c = self.copy_ms
        copies, copies_cpu = (
            c.total_ms - self._copies_seen[0],
            c.total_cpu_ms - self._copies_seen[1],
        )
        self._copies_seen = (c.total_ms, c.total_cpu_ms)
        u = self.pipeline.update_ms
        # the update: the cloud, the pipeline, and the Context's copies of the state
        self.update_total_ms.append(u.last + copies + prep[0], u.last_cpu + copies_cpu + prep[1])
        snapshot: MapSnapshot = st.map.snapshot() if st.map._window is not None else None
        if snapshot is not None:
            state.get_mutable_abstract_state(self._snapshot_index).set_value(snapshot)
        state.get_mutable_abstract_state(self._correction_index).set_value(
            RigidTransform(_rigid(st.correction()))
        )

    def _calc_stats(self, context, output) -> None:
        st = self.slam_state(context)
        stats = self.pipeline.stats(st)
        total = self.update_total_ms
        if total.count:  # an update's wall time includes the Context's copies of the state
            stats["max_update_ms"] = round(total.max_ms, 2)
            stats["mean_update_ms"] = round(total.mean_ms, 2)
            stats["max_update_cpu_ms"] = round(total.max_cpu_ms, 2)
            stats["mean_update_cpu_ms"] = round(total.mean_cpu_ms, 2)
            stats["mean_copy_ms"] = round(self.copy_ms.mean_ms, 4)
        output.set_value(stats)

    def _calc_map(self, context, output) -> None:
        output.set_value(self.slam_state(context).map)

    def _points_C(self, context) -> tuple[np.ndarray, tuple[float, float]]:
        """The cloud in C, and the (wall, CPU) ms its sensor's evaluation took (the render, the
        sweep: the sensor's time, not the update's)."""
        p_C, sensor = self._depth_points_C(context)
        if p_C is None:
            p_C, more = self._cloud_points_C(context)
            sensor = (sensor[0] + more[0], sensor[1] + more[1])
        h = self.params.max_height_above_robot
        if h > 0 and len(p_C):  # ETH's ignore_points_above: over the robot's base origin
            X_WB = self.GetInputPort("pose_estimate").Eval(context)
            X_WC = (X_WB @ self._X_BC).GetAsMatrix4()
            z_W = p_C @ X_WC[2, :3] + X_WC[2, 3]
            p_C = p_C[z_W <= X_WB.translation()[2] + h]
        return p_C, sensor

    def _cloud_points_C(self, context) -> tuple[np.ndarray, tuple[float, float]]:
        """The `point_cloud` input's sweep completed since the last map update (stamp in
        (t - period, t]; a sweep is so inserted once, however many updates it spans), in C by
        the current pose estimate (the pipeline maps it back by the same pose)."""
        port = self.GetInputPort("point_cloud")
        t0, c0 = time.perf_counter(), time.thread_time()
        cloud = port.Eval(context) if port.HasValue(context) else None  # the sweep: the sensor's
        sensor = ((time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3)
        if cloud is None:
            return np.zeros((0, 3)), sensor
        t = context.get_time()
        if not (t - self._period_s < cloud.stamp <= t + 1e-9) or len(cloud.points_W) == 0:
            return np.zeros((0, 3)), sensor
        X_CW = (self.GetInputPort("pose_estimate").Eval(context) @ self._X_BC).inverse()
        X = X_CW.GetAsMatrix4()
        self.sweeps_inserted += 1
        return cloud.points_W @ X[:3, :3].T + X[:3, 3], sensor

    def _depth_points_C(self, context) -> tuple[np.ndarray | None, tuple[float, float]]:
        depth_port = self.GetInputPort("depth_image")
        t0, c0 = time.perf_counter(), time.thread_time()
        # HasValue evaluates the port: the render happens there (the sensor's time, not ours)
        image = depth_port.Eval(context).data if depth_port.HasValue(context) else None
        render = ((time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3)
        if image is None:
            return None, render
        fx, fy, cx, cy = self._intrinsics
        return depth_to_points_C(
            image, fx, fy, cx, cy, min_depth=self._min_depth,
            max_depth=self.params.sensor_range, stride=self._stride,
        ), render  # fmt: skip


class _TimedState:
    """The SlamState as the Context holds it: its deep copy (pydrake makes two around every
    unrestricted update) is timed into a shared record, for the figures only."""

    def __init__(self, state: SlamState, copy_ms: StageTimes):
        self.state = state
        self._copy_ms = copy_ms

    def __deepcopy__(self, memo):
        t0, c0 = time.perf_counter(), time.thread_time()
        new = _TimedState(copy.deepcopy(self.state, memo), self._copy_ms)
        self._copy_ms.append((time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3)
        return new


def _rigid(T: np.ndarray) -> np.ndarray:
    """T with its rotation re-orthonormalised (RigidTransform checks it)."""
    u, _, vt = np.linalg.svd(T[:3, :3])
    out = np.array(T, dtype=float)
    out[:3, :3] = u @ vt
    return out


def pinhole(camera_info: CameraInfo) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) in pixels of a Drake CameraInfo."""
    return (
        camera_info.focal_x(),
        camera_info.focal_y(),
        camera_info.center_x(),
        camera_info.center_y(),
    )
