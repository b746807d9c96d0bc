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

from dataclasses import dataclass, replace

import numpy as np

from hexdrake.localization import quaternion as qt
from hexdrake.localization.kalman import GRAVITY, OrientationEKF, PositionKF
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
    # the fusion learns the odometry's scale (its per-run error and the tracks' slip, about 2 %
    # on a flat floor at the dynamic fidelity) from the LIDAR's corrections: the prior 1-sigma
    # of the scale (0: not learnt, the odometry taken as it reads) and its random walk over the
    # distance (the slip changes with the ground)
    learn_scale_sigma: float = 0.05
    learn_scale_walk: float = 0.002  # per sqrt(m)
    # gravity (the accelerometer's tilt) with the body's acceleration the tracks give taken out
    # (the speed's change along x, v w across); samples while the speed changes faster than
    # gravity_max_accel are skipped (without it the dynamic mine's tilt was 4-6 mrad off and the
    # height drifted by it: docs/tracked.md)
    gravity_motion: bool = True
    gravity_max_accel: float = 0.2  # m/s^2
    # rad/s: samples while the body turns faster are skipped too. A skid-steer robot turns
    # about a point off its IMU (where the tracks' slip puts it), whose centripetal and
    # tangential accelerations the motion model does not know: on the dynamic basement the
    # accelerometer's gravity read 2-4 mrad off along the body's x while turning at 0.2-1
    # rad/s, 22 mrad while a turn started or stopped (0.05-0.2 rad/s), 0.3 mrad below 0.05
    # (docs/tracked.md "Turning samples"). 0.05 took the basement's map from 3.71 to 2.22 cm
    # and the full mine's --seed 2 from 7.13 to 3.56, but its own seed from 1.90 to 10.09 (and
    # --seed 3 wedged on a rail): not the default; 100 (the default) waits out no turn
    gravity_max_turn_rate: float = 100.0
    # true: the accelerometer's samples between two gravity corrections (1 / gravity_rate_hz)
    # are averaged (summed in the world frame with the fused orientation at each one's time,
    # the mean turned into the body frame at the correction), and the mean corrects the tilt
    # (a decimating low-pass); false: one sample each time, the others dropped (the tracks'
    # jolts at the IMU's 200 Hz then alias into the 20 Hz it uses). With the platform's gravity_sigma (0.025, TrackedParams) the small mine's tilt
    # error halved, dynamic (docs/tracked.md "Gravity averaged")
    gravity_average: bool = True
    accel_filter_s: float = 0.1  # s, the speed change's low-pass (its readings' noise: 1 cm/s)
    seed: int = 15

    def validate(self) -> None:
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"odometry.rate_hz must be > 0 Hz, got {self.rate_hz!r}")
        for name in ("scale_error_sigma", "speed_noise_sigma", "track_drift", "turn_drift",
                     "learn_scale_sigma", "learn_scale_walk"):  # fmt: skip
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"odometry.{name} must be a finite number >= 0, got {v!r}")
        if not (np.isfinite(self.accel_filter_s) and self.accel_filter_s > 0):
            raise ValueError(f"odometry.accel_filter_s must be > 0 s, got {self.accel_filter_s!r}")
        if not (np.isfinite(self.gravity_max_turn_rate) and self.gravity_max_turn_rate > 0):
            raise ValueError(
                "odometry.gravity_max_turn_rate must be > 0 rad/s, got "
                f"{self.gravity_max_turn_rate!r}"
            )
        if not (np.isfinite(self.gravity_max_accel) and self.gravity_max_accel > 0):
            raise ValueError(
                f"odometry.gravity_max_accel must be > 0 m/s^2, got {self.gravity_max_accel!r}"
            )
        for name in ("gravity_motion", "gravity_average"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(
                    f"odometry.{name} must be true or false, got {getattr(self, name)!r}"
                )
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


def _shallow(obj):
    """copy.copy of a plain object (its attribute dict copied) without copy's protocol lookups:
    40 us -> 2 us a call, four calls per copy, two copies per update at the IMU's rate."""
    new = object.__new__(type(obj))
    new.__dict__.update(obj.__dict__)
    return new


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
        # the odometry's learnt scale (the tracks' reading times it is the motion), its
        # variance, and the unscaled displacement since the last LIDAR correction
        self.scale = 1.0
        # m/s, m/s^2: the tracks' scaled speed, its change; the last reading as read
        self._v, self._accel, self._v_raw = 0.0, 0.0, 0.0
        self.scale_var = float(odometry.learn_scale_sigma) ** 2
        self._D_since = np.zeros(3)
        # gravity_average: the sum (in the fused world frame) and count of the samples since
        # the last gravity correction
        self._g_sum, self._g_n = np.zeros(3), 0

    def __deepcopy__(self, memo):
        """The filter's numbers copied, its parameter sets shared (they never change): the
        Context copies it twice around every update, at the IMU's rate."""
        new = _shallow(self)
        new.kf, new.ekf = _shallow(self.kf), _shallow(self.ekf)
        new._D_since = self._D_since.copy()
        new._g_sum = self._g_sum.copy()
        new.kf.x, new.kf.P = self.kf.x.copy(), self.kf.P.copy()
        new.ekf.q, new.ekf.b, new.ekf.P = self.ekf.q.copy(), self.ekf.b.copy(), self.ekf.P.copy()
        for f in (new.kf, new.ekf):
            f.gate = _shallow(f.gate)
            f.gate._rejected = list(f.gate._rejected)
        memo[id(self)] = new
        return new

    def on_imu(self, t: float, w_B, a_B=None) -> None:
        dt = float(t) - self.t_imu
        if dt > 0:
            self.ekf.predict(w_B, dt)
            self.t_imu = float(t)
        if a_B is None or not self.prm.use_accelerometer:
            return
        due = t - self.t_gravity >= 1.0 / self.prm.gravity_rate_hz
        if not (due or self.odo.gravity_average):
            return
        a = np.asarray(a_B, float)
        if self.odo.gravity_motion:
            # the body's own acceleration out of the specific force: along x the tracks'
            # speed change, across the turn's centripetal v w; while the speed changes
            # faster than gravity_max_accel the sample is not used
            if not abs(self._accel) <= self.odo.gravity_max_accel:  # (NaN: not used)
                return
            w_z = float(np.asarray(w_B, float)[2]) - float(self.ekf.b[2])
            if not abs(w_z) <= self.odo.gravity_max_turn_rate:
                return
            a = a - np.array([self._accel, self._v * w_z, 0.0])
        if self.odo.gravity_average:
            # a jolt's sample (its norm off g as correct_gravity's gate says) stays out of the
            # mean; the others are summed in the fused world frame, so the mean is the body's
            # specific force at the correction whatever the body turned in between
            if not abs(float(np.linalg.norm(a)) - GRAVITY) <= self.prm.gravity_max_deviation:
                return
            R_WB = self.ekf.R_WB  # (a property: the quaternion's matrix, made once)
            self._g_sum += R_WB @ a
            self._g_n += 1
            if not due:
                return
            a = R_WB.T @ (self._g_sum / self._g_n)
            self._g_sum[:] = 0.0
            self._g_n = 0
        self.ekf.correct_gravity(a, self.prm.gravity_sigma)
        self.t_gravity = float(t)

    def on_tracks(self, t: float, v_forward: float, yaw_rate: float = 0.0) -> None:
        """The tracks' forward speed [m/s] and turn rate [rad/s] read at time t: the
        displacement since the last reading, along the fused body x axis; its 1-sigma grows
        with the distance (track_drift) and with the tracks' travel in the turn (turn_drift)."""
        if not (np.isfinite(v_forward) and np.isfinite(yaw_rate)):
            return  # a broken reading: skipped (the next one spans the gap)
        last, self.t_track = self.t_track, float(t)
        if last is None or t <= last:
            self._v_raw = float(v_forward)
            return
        dt = t - last
        # the speed's change (of the readings, times the scale: a scale update is no
        # acceleration), low-passed over accel_filter_s
        alpha = min(dt / self.odo.accel_filter_s, 1.0)
        dv = self.scale * (float(v_forward) - self._v_raw) / dt
        self._accel += alpha * (dv - self._accel)
        self._v_raw = float(v_forward)
        self._v = self.scale * float(v_forward)
        D_raw = self.ekf.R_WB[:, 0] * float(v_forward) * dt
        D_W = self.scale * D_raw
        o = self.odo
        turn_travel = abs(float(yaw_rate)) * 0.5 * self.gauge * dt
        dist = float(np.linalg.norm(D_W))
        var = o.track_drift**2 * dist + o.turn_drift**2 * turn_travel
        self.kf.advance_by(t, D_W, o.track_sigma_floor + float(np.sqrt(var)))
        self._ok = None
        if self.scale_var > 0.0:
            self._D_since = self._D_since + D_raw  # (a new array: copies share none)
            self.scale_var += o.learn_scale_walk**2 * dist

    def on_lidar(self, t: float, X_WB: np.ndarray, position_sigma, angle_sigma) -> bool:
        """A registered sweep's body pose X_WB (4x4) at time t; position_sigma: a 1-sigma [m]
        or a (3, 3) world-frame covariance; angle_sigma: a 1-sigma [rad] or three, about the
        body x, y, z axes (roll, pitch: the tilt; z: the heading). False when the position gate
        refused it. A correction learns the tracks' scale too (`learn_scale_sigma`)."""
        q = qt.from_rotation_matrix(np.asarray(X_WB)[:3, :3])
        # the sweep's floor and walls give the tilt (against the local map) and the heading
        if self.ekf.correct_orientation(q, angle_sigma).accepted is False:
            self.n_rejected += 1
        # at the tracks' last reading (dead reckoning predicts nothing past it)
        p_W = np.asarray(X_WB)[:3, 3]
        Q = np.asarray(position_sigma, float)
        Q = Q * Q * np.eye(3) if Q.ndim <= 1 else Q.reshape(3, 3)
        nu, S_p = p_W - self.kf.p, self.kf.P[:3, :3] + Q  # before the correction
        res = self.kf.correct_position(self.kf.t, p_W, Q)
        accepted = res.accepted
        self._ok = None
        if accepted:
            # not after a re-anchoring: the filter was off by more than its scale (a slide, an
            # outage), and S_p is the prior before the gate widened it
            if not res.reanchored:
                self._learn_scale(nu, S_p)
            self._D_since = np.zeros(3)  # (after a refused one, D spans both intervals)
        else:
            self.n_rejected += 1
        self.n_lidar += 1
        return bool(accepted)

    def _learn_scale(self, nu: np.ndarray, S_p: np.ndarray) -> None:
        """A scalar Kalman update of the odometry's scale from a LIDAR correction: had the
        scale been off by ds, the position predicted since the last correction would be off by
        ds D (D the odometry's unscaled displacement since then), so the position's innovation
        nu = D ds + e, e ~ N(0, S_p) (the predicted position's and the registration's
        covariance). Kept in [0.5, 1.5]. (A decoupled update: the position is corrected by the
        same innovation; the scale's random walk keeps it from growing overconfident.)"""
        D = self._D_since
        if self.scale_var <= 0.0 or not np.all(np.isfinite(nu)) or float(D @ D) < 1e-8:
            return
        PD = self.scale_var * D
        S = np.outer(D, PD) + S_p
        try:
            K = np.linalg.solve(S, PD)  # (3,): S^-1 D P (S symmetric)
        except np.linalg.LinAlgError:
            return
        ds = float(K @ nu)
        if not np.isfinite(ds):
            return
        self.scale = float(np.clip(self.scale + ds, 0.5, 1.5))
        self.scale_var = max(float(self.scale_var * (1.0 - K @ D)), 1e-10)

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
