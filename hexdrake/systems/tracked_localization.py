"""TrackedLocalizationSystem: the tracked robot's sources `odometry` and `lidar` (issue 12).

`odometry`: the tracks' odometry and the IMU fused by TrackedFusion (the thesis's position KF
and quaternion EKF). `lidar`: the same, and every completed LIDAR sweep, deskewed with the
fused motion over it and expressed in the body frame at its last scan, is registered by the
LIDAR odometry (KISS-ICP, hexdrake.localization.lidar_odometry) from the fused pose predicted
at that time; the registered pose corrects the fusion. (Truth is LocalizationSystem's.)

Inputs `angular_velocity`, `linear_acceleration`, `imu_stamp` (ImuNoise), `track_twist`,
`track_stamp` (TrackOdometry), `lidar_sweep` (LidarSensor; `lidar` only), `X_WB_true` (unused:
the ports of LocalizationSystem). Outputs as LocalizationSystem's: `pose_estimate`,
`pose_covariance`, `localization_ok`, `estimate_time`. Updated at the IMU rate. The filter and
its pose history are the Context's abstract state; the LIDAR odometry (its local map and the
map's preprocessed target for small_gicp, the KISS-ICP map, a C++ object, for kiss_icp) is shared
by the copies Drake makes of one Context around an update, and a new Context starts its own.
"""

import copy
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from hexdrake.localization import quaternion as qt
from hexdrake.localization.lidar import empty_sweep, interpolate_poses, sweep_points_W
from hexdrake.localization.lidar_odometry import LidarOdometry
from hexdrake.localization.params import LocalizationConfig, SensorsConfig
from hexdrake.localization.tracked_fusion import TrackedFusion, tracked_fusion_params
from hexdrake.locomotion.skid_steer import TrackedParams
from hexdrake.systems.reference_localization import pose_to_pq, pq_to_pose

TRACKED_SOURCES = ("lidar", "odometry")
UPDATE_OFFSET = 1e-4  # s, after the sensors' updates at the same instants
HISTORY_S = 2.5  # s of fused poses kept for deskewing (a sweep lasts 1 s)
_HISTORY_ROWS = 1024  # the history's buffer: 2.5 s at the IMU's 200 Hz fills half of it


class TrackedLocalizationSystem(LeafSystem):
    def __init__(self, config: LocalizationConfig, sensors: SensorsConfig,
                 params: TrackedParams, X_WB0: RigidTransform, source: str,
                 max_range: float):  # fmt: skip
        super().__init__()
        if source not in TRACKED_SOURCES:
            raise ValueError(
                f"the tracked localization source must be one of {', '.join(TRACKED_SOURCES)}, "
                f"got {source!r}"
            )
        params.lidar_odometry.validate()
        self.source, self.config, self.sensors, self.params = source, config, sensors, params
        self._X_WB0 = X_WB0
        self._max_range = float(max_range)
        self._fusion_params = tracked_fusion_params(
            config.fusion, 1.0 / params.odometry.rate_hz, params.mass, params.max_track_speed
        )
        self.register_ms: list[float] = []  # wall time of each sweep's registration (figures)
        self.DeclareAbstractInputPort("X_WB_true", AbstractValue.Make(RigidTransform()))
        self._in = {}  # the ports the update reads (by name: 30-45 us a lookup at 200 Hz)
        for name, n in (("angular_velocity", 3), ("linear_acceleration", 3), ("imu_stamp", 1),
                        ("track_twist", 2), ("track_stamp", 1), ("velocity_command", 2)):  # fmt: skip
            self._in[name] = self.DeclareVectorInputPort(name, n)
        self._in["lidar_sweep"] = self.DeclareAbstractInputPort(
            "lidar_sweep",
            AbstractValue.Make(empty_sweep(params.lidar, np.asarray(params.lidar_mount, float))),
        )
        p0, q0 = pose_to_pq(X_WB0)
        # [p (3), q (4), cov (36), ok, time of the estimate, last imu, track, sweep stamps]
        x0 = np.r_[p0, q0, np.zeros(36), 1.0, 0.0, -1.0, -1.0, -np.inf]
        self._state = self.DeclareDiscreteState(BasicVector(x0))
        self._filter = self.DeclareAbstractState(AbstractValue.Make(_Filter(self._new_fusion())))
        rate = sensors.imu.rate_hz
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / rate, UPDATE_OFFSET, self._update)
        deps = {self.discrete_state_ticket(self._state)}
        self.DeclareAbstractOutputPort(
            "pose_estimate", lambda: AbstractValue.Make(RigidTransform()), self._calc_pose,
            prerequisites_of_calc=deps,
        )  # fmt: skip
        self.DeclareVectorOutputPort(
            "pose_covariance", 36, lambda c, o: o.SetFromVector(self._x(c)[7:43]),
            prerequisites_of_calc=deps,
        )  # fmt: skip
        self.DeclareVectorOutputPort(
            "localization_ok", 1, lambda c, o: o.SetAtIndex(0, self._x(c)[43]),
            prerequisites_of_calc=deps,
        )  # fmt: skip
        self.DeclareVectorOutputPort(
            "estimate_time", 1, lambda c, o: o.SetAtIndex(0, self._x(c)[44]),
            prerequisites_of_calc=deps,
        )  # fmt: skip

    def _new_fusion(self) -> TrackedFusion:
        p0, q0 = pose_to_pq(self._X_WB0)
        return TrackedFusion(self._fusion_params, self.sensors.imu, self.params.odometry, p0, q0,
                             gauge=self.params.gauge)  # fmt: skip

    def _x(self, context) -> np.ndarray:
        return context.get_discrete_state(self._state).get_value()

    def fusion(self, context) -> TrackedFusion:
        """The filter in this system's context (read it, never write it)."""
        return context.get_abstract_state(self._filter).get_value().fusion

    def lidar_odometry(self, context) -> LidarOdometry | None:
        """The LIDAR odometry of this context's run (None before its first sweep)."""
        return context.get_abstract_state(self._filter).get_value().odometry

    def _update(self, context, state):
        x = self._x(context).copy()
        t = context.get_time()
        holder = state.get_mutable_abstract_state(self._filter).get_mutable_value()
        fz = holder.fusion
        imu_stamp = float(self._in["imu_stamp"].Eval(context)[0])
        if imu_stamp > x[45]:
            x[45] = imu_stamp
            fz.on_imu(t, self._in["angular_velocity"].Eval(context),
                      self._in["linear_acceleration"].Eval(context))  # fmt: skip
        track_stamp = float(self._in["track_stamp"].Eval(context)[0])
        if track_stamp > x[46]:
            x[46] = track_stamp
            v, w = self._in["track_twist"].Eval(context)
            fz.on_tracks(t, float(v), float(w))
        p, q, cov = fz.estimate(t)
        holder.remember(t, p, q)
        n_lidar = fz.n_lidar
        if self.source == "lidar":
            sweep = self._in["lidar_sweep"].Eval(context)
            if sweep.stamp > x[47]:
                x[47] = sweep.stamp
                self._on_sweep(holder, sweep, t)
        if self.source == "lidar" and fz.n_lidar != n_lidar:  # a sweep corrected it
            p, q, cov = fz.estimate(t)
        x[0:3], x[3:7], x[7:43], x[43], x[44] = p, q, cov.ravel(), float(fz.ok()), t
        state.get_mutable_discrete_state(self._state).set_value(x)

    def _on_sweep(self, holder: "_Filter", sweep, t: float) -> None:
        """Deskews the sweep with the fused poses at its scans' times into the body frame at its
        last scan, registers it from the fused pose there, and corrects the fusion by it.

        The fused motion over the sweep is the tracks' (their scale error and slip included),
        so a registration's pose is used to deskew again (`deskew_passes` in all): the fused
        poses over the sweep are corrected by a world-frame correction growing linearly in time
        from none at the sweep's start to the one the registration found at its end, and the
        sweep so deskewed is registered from that pose. The fusion weighs the registered
        position by the sweep's information (weak along a corridor), and the sweep joins the
        local map at the fused pose, unless the fusion's gate refused the registered position
        (then the fused pose is not to be trusted with it: the sweep is discarded)."""
        times, poses = holder.history()
        if len(times) == 0 or len(sweep.times) == 0:
            return
        X_W = interpolate_poses(sweep.times, times, poses)
        if holder.odometry is None:
            holder.odometry = LidarOdometry(
                self.params.lidar_odometry, self._max_range, self.params.lidar.min_range
            )
        lo = holder.odometry
        t0 = time.perf_counter()
        passes = self.params.lidar_odometry.deskew_passes
        s = (sweep.times - sweep.times[0]) / max(sweep.times[-1] - sweep.times[0], 1e-9)
        X = X_W[-1]
        X_scans = X_W
        for _ in range(passes):
            X = lo.register(_in_last_body(sweep, X_scans), X, commit=False)
            if X is None:
                break
            # the fused pose at the sweep's start was corrected by the last sweep already
            C1 = X @ np.linalg.inv(X_W[-1])
            C = interpolate_poses(s, np.array([0.0, 1.0]), np.stack([np.eye(4), C1]))
            X_scans = C @ X_W
        self.register_ms.append((time.perf_counter() - t0) * 1e3)
        if X is not None:
            fz = holder.fusion
            cov = lo.position_covariance(X)
            lp = self.params.lidar_odometry  # body x, y (tilt), z (heading)
            if fz.on_lidar(t, X, cov, np.array([lp.tilt_sigma, lp.tilt_sigma, lp.angle_sigma])):
                lo.add_to_map(fz.pose(t))  # the sweep joins the local map at the fused pose
            else:
                # the fusion refused it: the fused pose is not where the sweep was taken (or
                # the registration is wrong), and the local map would be bent by it
                lo.discard()

    def _calc_pose(self, context, output):
        x = self._x(context)
        output.set_value(pq_to_pose(x[0:3], x[3:7]))


def _in_last_body(sweep, X_W: np.ndarray) -> np.ndarray:
    """(N, 3) the sweep's points, scan k mapped by X_W[k], in the body frame at its last scan."""
    X_KW = np.linalg.inv(X_W[-1])
    return sweep_points_W(sweep, X_KW[None] @ X_W)


class _Filter:
    """The fusion filter and its recent poses as the Context holds them. A deep copy copies the
    filter and shares the parameter sets and the LIDAR odometry (KISS-ICP's C++ map: one per
    run, made at its first sweep)."""

    def __init__(self, fusion: TrackedFusion, odometry=None, rows=None):
        self.fusion = fusion
        self.odometry = odometry
        # [t, p (3), q (4)] of each pose remembered, oldest first, in a buffer that is compacted
        # (the poses older than HISTORY_S dropped) when it fills: copies stay one array copy
        n = 0 if rows is None else len(rows)
        self._rows = np.empty((max(_HISTORY_ROWS, 2 * n), 8))
        if n:
            self._rows[:n] = rows
        self._n = n

    def remember(self, t: float, p: np.ndarray, q: np.ndarray) -> None:
        """The fused pose at time t: position p (3,), orientation q [xyzw] (4,)."""
        if self._n == len(self._rows):
            kept = self._rows[: self._n][self._rows[: self._n, 0] >= t - HISTORY_S]
            if len(kept) > len(self._rows) // 2:  # a faster update rate than the buffer's
                self._rows = np.empty((2 * len(self._rows), 8))
            self._rows[: len(kept)] = kept
            self._n = len(kept)
        row = self._rows[self._n]
        row[0], row[1:4], row[4:8] = t, p, q
        self._n += 1

    def _recent(self) -> np.ndarray:
        rows = self._rows[: self._n]
        if self._n == 0:
            return rows
        return rows[int(np.searchsorted(rows[:, 0], rows[-1, 0] - HISTORY_S)) :]

    def history(self) -> tuple[np.ndarray, np.ndarray]:
        """(times (K,), poses (K, 4, 4)) of the fused poses of the last HISTORY_S seconds."""
        rows = self._recent()
        X = np.zeros((len(rows), 4, 4))
        X[:, :3, :3] = qt.to_rotation_matrix(rows[:, 4:8])
        X[:, :3, 3] = rows[:, 1:4]
        X[:, 3, 3] = 1.0
        return rows[:, 0].copy(), X

    def __deepcopy__(self, memo):
        return _Filter(copy.deepcopy(self.fusion, memo), self.odometry, self._recent())
