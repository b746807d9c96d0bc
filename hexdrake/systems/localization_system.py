"""LocalizationSystem: the robot's pose estimate from the scenario's source (thesis 4.2, 5.4).

Sources: `truth` (X_WB_true), `tracking` (the T265-like camera), `vo` (the visual odometry alone,
held while lost), `vo_fused` (visual odometry + IMU [+ GNSS] through
hexdrake.localization.fusion.PoseFusion, updated at the IMU rate). Outputs `pose_estimate`
(RigidTransform), `pose_covariance` (6x6 over [p, rotation] row-major, 36-vector),
`localization_ok`, and `estimate_time` (the time the estimate refers to, its last update).
Only the inputs the source needs have to be connected. The fusion filter is the Context's
abstract state (two contexts of one diagram are independent; Simulator.Initialize on a fresh
context starts from the start pose).
"""

import copy

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from hexdrake.localization.fusion import PoseFusion
from hexdrake.localization.params import LocalizationConfig, SensorsConfig
from hexdrake.systems.reference_localization import pose_to_pq, pq_to_pose

SOURCES = ("truth", "tracking", "vo", "vo_fused")
UPDATE_OFFSET = 1e-4  # s, the fused update runs this long after the sensors' updates


class LocalizationSystem(LeafSystem):
    def __init__(self, config: LocalizationConfig, sensors: SensorsConfig, X_WB0: RigidTransform,
                 source: str | None = None):  # fmt: skip
        super().__init__()
        self.source = source or config.source
        if self.source not in SOURCES:
            raise ValueError(
                f"localization.source must be one of {', '.join(SOURCES)}, got {self.source!r}"
            )
        self.config, self.sensors, self._X_WB0 = config, sensors, X_WB0
        pose = AbstractValue.Make(RigidTransform())
        self._in = {
            name: self.DeclareAbstractInputPort(name, pose)
            for name in ("X_WB_true", "X_WB_tracking", "X_WB_vo")
        }
        for name, n in (("vo_tracked", 1), ("vo_stamp", 1), ("angular_velocity", 3),
                        ("linear_acceleration", 3), ("imu_stamp", 1), ("gnss_position", 3),
                        ("gnss_valid", 1), ("tracking_stamp", 1),
                        ("gnss_stamp", 1), ("velocity_command", 2)):  # fmt: skip
            self._in[name] = self.DeclareVectorInputPort(name, n)
        deps = {self.all_input_ports_ticket()}
        if self.source == "vo_fused":
            p0, q0 = pose_to_pq(X_WB0)
            # [p (3), q (4), cov (36), ok, last vo stamp, last gnss stamp, time of the estimate,
            #  last imu stamp]
            x0 = np.r_[p0, q0, np.zeros(36), 1.0, -1.0, -1.0, 0.0, -1.0]
            self._state = self.DeclareDiscreteState(BasicVector(x0))
            self._filter = self.DeclareAbstractState(
                AbstractValue.Make(_Filter(self._new_fusion()))
            )
            rate = sensors.imu.rate_hz
            # just after the sensors' updates at the same instants, so it sees their new samples
            self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / rate, UPDATE_OFFSET, self._update)
            deps = {self.discrete_state_ticket(self._state)}
        self.DeclareAbstractOutputPort(
            "pose_estimate", lambda: AbstractValue.Make(RigidTransform()), self._calc_pose,
            prerequisites_of_calc=deps,
        )  # fmt: skip
        self.DeclareVectorOutputPort(
            "pose_covariance", 36, self._calc_cov, prerequisites_of_calc=deps
        )
        self.DeclareVectorOutputPort(
            "localization_ok", 1, self._calc_ok, prerequisites_of_calc=deps | {self.time_ticket()}
        )
        # 1 while the source has stopped delivering (the tracking camera's newest pose older than
        # sensors.tracking.lost_after_s): the follower stops rather than drive on a frozen pose
        self.DeclareVectorOutputPort(
            "localization_lost", 1, self._calc_lost,
            prerequisites_of_calc=deps | {self.time_ticket()},
        )  # fmt: skip
        lost_after = sensors.tracking.lost_after_s
        if not (np.isfinite(lost_after) and lost_after > 0):
            raise ValueError(
                f"sensors.tracking.lost_after_s must be a number > 0 (s), got {lost_after!r}"
            )
        self.DeclareVectorOutputPort(
            "estimate_time", 1, self._calc_time, prerequisites_of_calc=deps | {self.time_ticket()}
        )

    def _new_fusion(self) -> PoseFusion:
        p0, q0 = pose_to_pq(self._X_WB0)
        return PoseFusion(self.config.fusion, self.sensors.imu, self.config.vo, p0, q0)

    def fusion(self, context) -> PoseFusion:
        """The fused source's filter in this system's context (read it, never write it)."""
        return context.get_abstract_state(self._filter).get_value().fusion

    # -- fused source --------------------------------------------------------------------------
    def _update(self, context, state):
        x = context.get_discrete_state(self._state).get_value().copy()
        t = context.get_time()
        fz = state.get_mutable_abstract_state(self._filter).get_mutable_value().fusion
        cmd = self._in["velocity_command"]
        if cmd.HasValue(context):
            fz.set_command(cmd.Eval(context))
        self._on_imu(context, fz, x, t)
        stamp = float(self._in["vo_stamp"].Eval(context)[0])
        if stamp > x[44]:
            x[44] = stamp
            if self._in["vo_tracked"].Eval(context)[0] > 0.5:
                p, q = pose_to_pq(self._in["X_WB_vo"].Eval(context))
                fz.on_vo(stamp, p, q)
            else:
                fz.on_vo_lost(stamp)
        gnss = self._in["gnss_stamp"]
        if self.sensors.gnss.enabled and gnss.HasValue(context):
            g_stamp = float(gnss.Eval(context)[0])
            if g_stamp > x[45] and self._in["gnss_valid"].Eval(context)[0] > 0.5:
                x[45] = g_stamp
                g = self.sensors.gnss  # the receiver's noise: horizontal and vertical
                sigma = np.array([g.noise_sigma, g.noise_sigma, g.vertical_noise_sigma])
                fz.on_position_fix(g_stamp, self._in["gnss_position"].Eval(context), sigma)
        p, q, cov = fz.estimate(t)
        x[0:3], x[3:7], x[7:43], x[43], x[46] = p, q, cov.ravel(), float(fz.ok()), t
        state.get_mutable_discrete_state(self._state).set_value(x)

    def _on_imu(self, context, fz: PoseFusion, x: np.ndarray, t: float) -> None:
        """The IMU's sample, if it is a new one: with `imu_stamp` connected, a stamp that did not
        advance (an IMU that stopped) is no sample; after such a gap the rotation over it is
        unknown, so the orientation is predicted with zero rate (its covariance grows) up to one
        period before the new sample."""
        w = self._in["angular_velocity"].Eval(context)
        a = self._in["linear_acceleration"].Eval(context)
        stamp_port = self._in["imu_stamp"]
        if not stamp_port.HasValue(context):
            fz.on_imu(t, w, a)
            return
        stamp = float(stamp_port.Eval(context)[0])
        if stamp <= x[47]:
            return  # no new sample
        period = 1.0 / self.sensors.imu.rate_hz
        if x[47] >= 0.0 and stamp - x[47] > 2.5 * period:
            fz.on_imu(t - period, np.zeros(3))
        x[47] = stamp
        fz.on_imu(t, w, a)

    # -- outputs -------------------------------------------------------------------------------
    def _calc_pose(self, context, output):
        if self.source == "vo_fused":
            x = context.get_discrete_state(self._state).get_value()
            output.set_value(pq_to_pose(x[0:3], x[3:7]))
        else:
            port = {"truth": "X_WB_true", "tracking": "X_WB_tracking", "vo": "X_WB_vo"}
            output.set_value(self._in[port[self.source]].Eval(context))

    def _calc_cov(self, context, output):
        if self.source == "vo_fused":
            output.SetFromVector(context.get_discrete_state(self._state).get_value()[7:43])
        else:
            vo = self.config.vo
            sig = {"truth": (0.0, 0.0), "tracking": (0.01, 0.01),
                   "vo": (vo.position_sigma, vo.angle_sigma)}[self.source]  # fmt: skip
            output.SetFromVector(np.diag([sig[0] ** 2] * 3 + [sig[1] ** 2] * 3).ravel())

    def _calc_time(self, context, output):
        if self.source == "vo_fused":
            output.SetAtIndex(0, context.get_discrete_state(self._state).GetAtIndex(46))
        else:
            output.SetAtIndex(0, context.get_time())

    def _calc_ok(self, context, output):
        if self.source == "vo_fused":
            ok = context.get_discrete_state(self._state).GetAtIndex(43)
        elif self.source == "vo":
            ok = float(self._in["vo_tracked"].Eval(context)[0] > 0.5)
        elif self.source == "tracking":
            ok = 1.0 - self._tracking_stale(context)
        else:
            ok = 1.0
        output.SetAtIndex(0, ok)

    def _tracking_stale(self, context) -> float:
        """1.0 if the tracking camera's newest pose is older than lost_after_s (its own period is
        the normal age; before its first sample, stamp < 0, the pose is the start's: not stale)."""
        port = self._in["tracking_stamp"]
        if not port.HasValue(context):
            return 0.0
        stamp = float(port.Eval(context)[0])
        age = context.get_time() - stamp
        return float(stamp >= 0.0 and age > self.sensors.tracking.lost_after_s + 1e-9)

    def _calc_lost(self, context, output):
        output.SetAtIndex(0, self._tracking_stale(context) if self.source == "tracking" else 0.0)


class _Filter:
    """The fusion filter as the Context holds it: its deep copy (two around every update)
    shares the parameter sets, which never change."""

    def __init__(self, fusion: PoseFusion):
        self.fusion = fusion

    def __deepcopy__(self, memo):
        f = self.fusion
        for params in (f.prm, f.vo_prm, f.kf.prm, f.ekf.prm, getattr(f, "imu", None)):
            if params is not None:
                memo[id(params)] = params
        return _Filter(copy.deepcopy(f, memo))
