"""Pose fusion of thesis 4.2.2: PositionKF over [p, dr] plus the orientation EKF, asynchronously.

Inputs arrive in any order and at their own rates: gyro and accelerometer samples (200 Hz), visual
odometry poses (15 Hz, in the odometry's own frame), absolute position fixes (GNSS, reference), and
the gait's velocity command. The odometry's position differences are taken in its body frame
and rotated into the fused heading before the correction (ERRATA item 8); the displacement across
untracked frames corrects the position once tracking returns. Between corrections the estimate
runs on the gyro and the motion model.
"""

import numpy as np

from hexdrake.localization import quaternion as qt
from hexdrake.localization.kalman import GateResult, OrientationEKF, PositionKF
from hexdrake.localization.params import FusionParams, ImuParams, VisualOdometryParams

ORIENTATION_MODES = ("ekf", "ahrs")
MOTION_MODELS = ("constant_velocity", "command")


class PoseFusion:
    def __init__(
        self,
        params: FusionParams,
        imu: ImuParams,
        vo: VisualOdometryParams,
        p0,
        q0,
        t0: float = 0.0,
    ):
        if params.orientation not in ORIENTATION_MODES:
            raise ValueError(
                f"fusion.orientation must be one of {', '.join(ORIENTATION_MODES)}, "
                f"got {params.orientation!r}"
            )
        if params.motion_model not in MOTION_MODELS:
            raise ValueError(
                f"fusion.motion_model must be one of {', '.join(MOTION_MODELS)}, "
                f"got {params.motion_model!r}"
            )
        self.prm, self.vo_prm = params, vo
        self.kf = PositionKF(params, p0, t0)
        self.ekf = OrientationEKF(params, q0, imu.gyro_noise_density, imu.gyro_bias_walk)
        self.t_imu = float(t0)
        self.t_gravity = -np.inf
        self.v_cmd = np.zeros(2)  # [v_forward, w_yaw]
        self._last_vo = None  # (t, p, q) of the last tracked odometry pose
        self._q_at_last_vo = None  # fused orientation at that time
        self._p_at_last_vo = None  # fused position at that time
        self.n_rejected = 0

    # -- inputs ------------------------------------------------------------------------------
    def set_command(self, v_cmd) -> None:
        self.v_cmd = np.asarray(v_cmd, float).reshape(2)

    def _force(self, t: float):
        if self.prm.motion_model != "command":
            return None
        last = self._last_vo
        if last is not None and t - last[0] <= 2.5 * self.prm.step_s:
            return None  # the odometry is tracking: its differences, not the command, rule
        yaw = float(qt.yaw_of(self.ekf.q))
        v_W = self.v_cmd[0] * np.array([np.cos(yaw), np.sin(yaw), 0.0])
        return self.kf.force_from_command(v_W)

    def on_imu(self, t: float, w_B, a_B=None) -> None:
        dt = float(t) - self.t_imu
        if dt > 0:
            self.ekf.predict(w_B, dt)
            self.t_imu = float(t)
        if (
            a_B is not None
            and self.prm.use_accelerometer
            and t - self.t_gravity >= 1.0 / self.prm.gravity_rate_hz
        ):
            self.ekf.correct_gravity(a_B, self.prm.gravity_sigma)
            self.t_gravity = float(t)

    def on_vo(self, t: float, p_V, q_V) -> None:
        """A tracked odometry pose X_VB (position p_V, quaternion q_V) at time t."""
        p_V, q_V = np.asarray(p_V, float), qt.normalize(q_V)
        if self.prm.orientation == "ekf":
            a, tilt = self.vo_prm.angle_sigma, self.prm.vo_tilt_sigma
            sigma = (max(a, tilt), max(a, tilt), a) if self.prm.use_accelerometer else a
            if self.ekf.correct_orientation(q_V, sigma).accepted is False:
                self.n_rejected += 1
        last = self._last_vo
        ts = self.prm.step_s
        f = self._force(t)
        if last is not None and t > last[0]:
            dt = t - last[0]
            # difference in the odometry's body frame at the previous pose, then into the fused
            # heading (ERRATA item 8)
            dr_B = qt.to_rotation_matrix(last[2]).T @ (p_V - last[1])
            D_W = qt.to_rotation_matrix(self._q_at_last_vo) @ dr_B
            if dt <= 2.5 * ts:  # consecutive frames: dr of eq. (18), rescaled to one step t_s
                sigma = self.vo_prm.position_sigma * np.sqrt(2)
                self.kf.correct_displacement(t, D_W * (ts / dt), sigma, f=f)
            else:  # back after untracked frames: the odometry still knows the whole motion
                sigma = self.vo_prm.position_sigma * np.sqrt(2) + 0.02 * np.linalg.norm(D_W)
                self.kf.correct_position(t, self._p_at_last_vo + D_W, sigma, f=f)
        self.kf.predict(t, f)
        self._last_vo = (float(t), p_V, q_V)
        self._q_at_last_vo = self.ekf.q.copy()
        self._p_at_last_vo = self.kf.p

    def on_vo_lost(self, t: float) -> None:
        """An untracked frame: the estimate runs on the gyro and the motion model meanwhile."""

    def on_position_fix(self, t: float, p_W, sigma: float) -> GateResult:
        res = self.kf.correct_position(t, p_W, sigma, f=self._force(t))
        if not res.accepted:
            self.n_rejected += 1
        return res

    # -- outputs -----------------------------------------------------------------------------
    def estimate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_W, q_WB [xyzw], 6x6 covariance over [p, rotation]) predicted at time t."""
        self.kf.predict(t, self._force(t))
        cov = np.zeros((6, 6))
        cov[:3, :3] = self.kf.P[:3, :3]
        cov[3:, 3:] = self.ekf.P[:3, :3]
        return self.kf.p, self.ekf.q.copy(), cov

    def ok(self) -> bool:
        return bool(
            np.sqrt(np.max(np.linalg.eigvalsh(self.kf.P[:3, :3]))) < self.prm.ok_position_sigma
        )
