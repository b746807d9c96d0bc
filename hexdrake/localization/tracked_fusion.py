"""The tracked robot's pose fusion (issue 12): the thesis's PositionKF over [p, dr] and the
quaternion OrientationEKF (hexdrake.localization.kalman, eq. 9-21) fed by

- the IMU: the gyro propagates the orientation, gravity corrects roll and pitch (as for the
  hexapod's vo_fused);
- the tracks' odometry: the body's forward speed from the wheel speeds, taken along the fused
  body axis, moves the position (dead reckoning: the odometry is the motion model,
  PositionKF.advance_by); a skidding track makes it drift, so the position's covariance grows
  as a random walk over the distance (`track_drift`);
- the LIDAR odometry (source `lidar`): each registered sweep's pose corrects the orientation
  (EKF) and the position (H = [I 0]) at the sweep's time.

Source `odometry` uses the first two only. All in the world frame; the LIDAR odometry's frame is
the world at its first sweep.
"""

import copy
from dataclasses import dataclass, replace

import numpy as np

from hexdrake.localization import quaternion as qt
from hexdrake.localization.kalman import OrientationEKF, PositionKF
from hexdrake.localization.params import FusionParams, ImuParams


@dataclass
class TrackOdometryParams:
    """The tracks' odometry (wheel encoders): a per-run scale error (belt stretch, sinkage,
    wheel radius) and white noise on the forward speed, and its weight in the fusion."""

    rate_hz: float = 50.0  # Hz, encoder readings
    scale_error_sigma: float = 0.02  # 1-sigma of the per-run scale error of the speed
    speed_noise_sigma: float = 0.01  # m/s, white noise of one reading
    # fusion: the odometry's error as a random walk over the distance travelled (slip, skid):
    # a step's displacement D has the 1-sigma track_drift sqrt(|D|) + track_sigma_floor
    track_drift: float = 0.05  # m / sqrt(m)
    # a turn slides the tracks sideways (skid steering): each track travels |w| gauge / 2 per
    # second beyond the body's motion, and the position's error grows over that travel too,
    # turn_drift sqrt(travel) (in the small mine, dynamic, turning in place at 0.8 rad/s slid
    # the robot 2-7 cm a second; the tracks' reading stays near zero)
    turn_drift: float = 0.1  # m / sqrt(m of the tracks' travel in turns)
    track_sigma_floor: float = 0.0005  # m per step
    seed: int = 15

    def validate(self) -> None:
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"odometry.rate_hz must be > 0 Hz, got {self.rate_hz!r}")
        for name in ("scale_error_sigma", "speed_noise_sigma", "track_drift", "turn_drift"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"odometry.{name} must be a finite number >= 0, got {v!r}")
        if not (np.isfinite(self.track_sigma_floor) and self.track_sigma_floor > 0):
            raise ValueError(
                f"odometry.track_sigma_floor must be > 0 m, got {self.track_sigma_floor!r}"
            )


def tracked_fusion_params(fusion: FusionParams, step_s: float, mass: float, top_speed: float):
    """The scenario's fusion parameters with the tracked robot's step (its odometry period),
    mass and top speed; constant-velocity model (the tracks measure the motion at 50 Hz)."""
    return replace(
        fusion,
        step_s=step_s,
        robot_mass=mass,
        dr_max_speed=max(fusion.dr_max_speed, top_speed),
        motion_model="constant_velocity",
    )


class TrackedFusion:
    def __init__(self, params: FusionParams, imu: ImuParams, odometry: TrackOdometryParams, p0, q0,
                 t0: float = 0.0, gauge: float = 0.48):  # fmt: skip
        self.prm, self.odo = params, odometry
        self.gauge = float(gauge)  # m, between the tracks' centres (the turns' track travel)
        self.kf = PositionKF(params, p0, t0)
        self.ekf = OrientationEKF(params, q0, imu.gyro_noise_density, imu.gyro_bias_walk)
        self.t_imu = float(t0)
        self.t_gravity = -np.inf
        self.t_track = None
        self.n_rejected = 0
        self.n_lidar = 0
        self._ok = None  # ok() of the position's covariance, until it changes

    def __deepcopy__(self, memo):
        """The filter's numbers copied, its parameter sets shared (they never change): the
        Context copies it twice around every update, at the IMU's rate."""
        new = copy.copy(self)
        new.kf, new.ekf = copy.copy(self.kf), copy.copy(self.ekf)
        new.kf.x, new.kf.P = self.kf.x.copy(), self.kf.P.copy()
        new.ekf.q, new.ekf.b, new.ekf.P = self.ekf.q.copy(), self.ekf.b.copy(), self.ekf.P.copy()
        for f in (new.kf, new.ekf):
            f.gate = copy.copy(f.gate)
            f.gate._rejected = list(f.gate._rejected)
        memo[id(self)] = new
        return new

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

    def on_tracks(self, t: float, v_forward: float, yaw_rate: float = 0.0) -> None:
        """The tracks' forward speed [m/s] and turn rate [rad/s] read at time t: the
        displacement since the last reading, along the fused body x axis; its 1-sigma grows
        with the distance (track_drift) and with the tracks' travel in the turn (turn_drift)."""
        last, self.t_track = self.t_track, float(t)
        if last is None or t <= last:
            return
        dt = t - last
        D_W = self.ekf.R_WB[:, 0] * float(v_forward) * dt
        o = self.odo
        turn_travel = abs(float(yaw_rate)) * 0.5 * self.gauge * dt
        var = o.track_drift**2 * float(np.linalg.norm(D_W)) + o.turn_drift**2 * turn_travel
        self.kf.advance_by(t, D_W, o.track_sigma_floor + float(np.sqrt(var)))
        self._ok = None

    def on_lidar(self, t: float, X_WB: np.ndarray, position_sigma, angle_sigma: float) -> bool:
        """A registered sweep's body pose X_WB (4x4) at time t; position_sigma: a 1-sigma [m]
        or a (3, 3) world-frame covariance. False when the position gate refused it."""
        q = qt.from_rotation_matrix(np.asarray(X_WB)[:3, :3])
        # the sweep's floor and walls fix the tilt as well as the heading
        if self.ekf.correct_orientation(q, angle_sigma).accepted is False:
            self.n_rejected += 1
        # at the tracks' last reading (dead reckoning predicts nothing past it)
        p_W = np.asarray(X_WB)[:3, 3]
        accepted = self.kf.correct_position(self.kf.t, p_W, position_sigma).accepted
        self._ok = None
        if not accepted:
            self.n_rejected += 1
        self.n_lidar += 1
        return bool(accepted)

    def estimate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_W, q_WB [xyzw], 6x6 covariance over [p, rotation]) at time t: the position at
        the tracks' last reading (dead reckoning predicts nothing beyond it)."""
        cov = np.zeros((6, 6))
        cov[:3, :3] = self.kf.P[:3, :3]
        cov[3:, 3:] = self.ekf.P[:3, :3]
        return self.kf.p, self.ekf.q.copy(), cov

    def pose(self, t: float) -> np.ndarray:
        """4x4 X_WB predicted at time t."""
        p, q, _ = self.estimate(t)
        X = np.eye(4)
        X[:3, :3] = qt.to_rotation_matrix(q)
        X[:3, 3] = p
        return X

    def ok(self) -> bool:
        """The position's largest 1-sigma is below ok_position_sigma (the position's covariance
        changes only with the tracks and the LIDAR: computed once after each)."""
        if self._ok is None:
            top = np.max(np.linalg.eigvalsh(self.kf.P[:3, :3]))
            self._ok = bool(np.sqrt(top) < self.prm.ok_position_sigma)
        return self._ok
