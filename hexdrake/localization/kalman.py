"""Kalman position fusion and the quaternion EKF of thesis 4.2.2 (eq. 9-21; ERRATA items 1, 8).

PositionKF: state [p, dr] of eq. (18) -- position and the position difference over one step t_s
of the incremental localization -- with the constant-velocity model (f = 0) or a force input, a
prediction at any time, and asynchronous corrections each with its own H ([I 0] for an absolute
position, [0 I] for a position difference). The thesis's names are kept in the docstrings:
R_k is the model uncertainty, Q_k the measurement covariance.

OrientationEKF: quaternion [qx, qy, qz, qw] propagated by the gyro with the exact exponential of
eq. (20), as a multiplicative EKF (3-d attitude error and the gyro bias), corrected by a measured
orientation (visual odometry) or, for the AHRS variant, by gravity from the accelerometer.

MahalanobisGate: the chi-square test of every correction. Inside the test the prior spread is
capped, so a covariance that grew during an outage does not make an outlier look plausible; a run
of mutually consistent rejected measurements re-anchors the filter instead.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from hexdrake.localization import quaternion as qt
from hexdrake.localization.params import FusionParams

GRAVITY = 9.81  # m/s^2, the specific force an accelerometer at rest reads


def skew(v) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _exp_so3(v) -> np.ndarray:
    """R = exp([v]x) of a rotation vector (3,) by Rodrigues' formula (scalar arithmetic: the
    EKF calls it at the IMU's rate)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    th = math.sqrt(x * x + y * y + z * z)
    if th < 1e-12:
        return np.eye(3)
    s, c1 = math.sin(th) / th, (1.0 - math.cos(th)) / (th * th)
    return np.array([
        [1.0 - c1 * (y * y + z * z), c1 * x * y - s * z, c1 * x * z + s * y],
        [c1 * x * y + s * z, 1.0 - c1 * (x * x + z * z), c1 * y * z - s * x],
        [c1 * x * z - s * y, c1 * y * z + s * x, 1.0 - c1 * (x * x + y * y)],
    ])  # fmt: skip


def _propagate(q: np.ndarray, w: np.ndarray, dt: float) -> np.ndarray:
    """quaternion.propagate (q * exp(w dt / 2), renormalised) in scalar arithmetic."""
    wx, wy, wz = float(w[0]), float(w[1]), float(w[2])
    n = math.sqrt(wx * wx + wy * wy + wz * wz)
    half = 0.5 * n * dt
    s = math.sin(half) / n if n > 1e-9 else 0.5 * dt * (1.0 - half * half / 6.0)
    c = math.cos(half)
    qx, qy, qz, qw = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    # cos(half) q + s Omega(w) q (quaternion.omega_matrix)
    out = np.array([
        c * qx + s * (wz * qy - wy * qz + wx * qw),
        c * qy + s * (-wz * qx + wx * qz + wy * qw),
        c * qz + s * (wy * qx - wx * qy + wz * qw),
        c * qw + s * (-wx * qx - wy * qy - wz * qz),
    ])  # fmt: skip
    return out / math.sqrt(float(out @ out))


@dataclass
class GateResult:
    accepted: bool
    d2: float  # Mahalanobis distance squared under the capped prior
    reanchored: bool = False  # accepted by consensus after rejections


@dataclass
class MahalanobisGate:
    """chi-square gate on the innovation nu with S = cap(H P H^T) + Q (see the module docstring).

    cap() clips the eigenvalues of the prior H P H^T at max_sigma^2: while the filter is
    confident the test is the textbook one, and after an outage an innovation must still be
    within a few max_sigma of the prediction. Rejected innovations are remembered; when
    `consensus` consecutive ones agree within `radius` of their mean, the prediction is what is
    wrong (drift during the outage), and the last one is admitted with the uncapped prior.
    """

    chi2: float
    max_sigma: float
    consensus: int
    radius: float
    _rejected: list = field(default_factory=list)

    def test(self, nu: np.ndarray, HPHt: np.ndarray, Q: np.ndarray) -> GateResult:
        w, V = np.linalg.eigh(0.5 * (HPHt + HPHt.T))
        capped = (V * np.minimum(np.maximum(w, 0.0), self.max_sigma**2)) @ V.T
        S = capped + Q
        d2 = float(nu @ np.linalg.solve(S, nu))
        if d2 <= self.chi2:
            self._rejected.clear()
            return GateResult(True, d2)
        self._rejected.append(np.array(nu, float))
        if len(self._rejected) >= self.consensus > 0:
            last = np.array(self._rejected[-self.consensus :])
            if np.all(np.linalg.norm(last - last.mean(0), axis=1) <= self.radius):
                self._rejected.clear()
                return GateResult(True, d2, reanchored=True)
        return GateResult(False, d2)


class PositionKF:
    """Linear KF over x = [p, dr] (eq. 18), p in the world frame [m], dr per step t_s [m]."""

    def __init__(self, params: FusionParams, p0, t0: float = 0.0, dr0=None):
        if params.step_s <= 0:
            raise ValueError(f"fusion.step_s must be a positive period in s, got {params.step_s}")
        self.prm = params
        self.t = float(t0)
        self.x = np.zeros(6)
        self.x[:3] = np.asarray(p0, float).reshape(3)
        if dr0 is not None:
            self.x[3:] = np.asarray(dr0, float).reshape(3)
        self.P = np.diag([params.initial_position_sigma**2] * 3 + [(0.05 * params.step_s) ** 2] * 3)
        self.gate = MahalanobisGate(
            params.gate_chi2_p,
            params.gate_max_position_sigma,
            params.gate_consensus,
            params.gate_consensus_radius,
        )

    @property
    def p(self) -> np.ndarray:
        return self.x[:3].copy()

    @property
    def dr(self) -> np.ndarray:
        return self.x[3:].copy()

    def model(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A, B and R_k (model uncertainty) for a step of dt seconds (eq. 18 when dt = t_s)."""
        ts, m = self.prm.step_s, self.prm.robot_mass
        I3 = np.eye(3)
        A = np.block([[I3, (dt / ts) * I3], [np.zeros((3, 3)), I3]])
        B = np.vstack([dt * dt / (2 * m) * I3, dt * ts / m * I3])
        # The change of dr during the step also moves p (p advances by the step's own dr), so
        # the dr noise enters both: with it a dr correction moves p consistently, and the
        # estimate does not lag one step behind the odometry.
        a = dt / ts
        G = np.vstack([a * I3, I3])
        R = self.prm.dr_process_sigma**2 * dt * (G @ G.T)
        R[:3, :3] += self.prm.position_process_sigma**2 * dt * I3
        return A, B, R

    def _propagated(self, t: float, f=None) -> tuple[np.ndarray, np.ndarray]:
        dt = float(t) - self.t
        if dt <= 0.0:
            return self.x.copy(), self.P.copy()
        A, B, R = self.model(dt)
        x = A @ self.x  # eq. (10)
        if f is not None:
            x = x + B @ np.asarray(f, float).reshape(3)
        return x, self._bounded(A @ self.P @ A.T + R)  # eq. (11)

    def predict(self, t: float, f=None) -> None:
        """Advances the state to time t (no-op if t is not after the filter's time)."""
        if float(t) > self.t:
            self.x, self.P = self._propagated(t, f)
            self.t = float(t)

    def _bounded(self, P: np.ndarray) -> np.ndarray:
        """Caps the spread of dr at dr_max_speed * t_s: the robot cannot walk faster than that,
        however long the odometry is away (a random walk alone would grow without bound)."""
        cap = self.prm.dr_max_speed * self.prm.step_s
        sd = np.sqrt(np.maximum(np.diag(P)[3:], 1e-30))
        scale = np.ones(6)
        scale[3:] = np.minimum(1.0, cap / sd)
        return P * np.outer(scale, scale)

    def predicted(self, t: float, f=None) -> tuple[np.ndarray, np.ndarray]:
        """Position and its 3x3 covariance predicted at any time t, without changing the filter."""
        x, P = self._propagated(t, f)
        return x[:3], P[:3, :3]

    def _correct(self, H: np.ndarray, z: np.ndarray, Q: np.ndarray, gate: bool) -> GateResult:
        nu = z - H @ self.x
        HPHt = H @ self.P @ H.T
        res = self.gate.test(nu, HPHt, Q) if gate else GateResult(True, 0.0)
        if res.reanchored:  # the prediction was wrong by about nu: widen the prior that way
            self.P = self.P + H.T @ np.outer(nu, nu) @ H
            HPHt = H @ self.P @ H.T
        if res.accepted:
            S = HPHt + Q
            K = np.linalg.solve(S, H @ self.P).T  # eq. (12): P H^T S^-1 (P, S symmetric)
            self.x = self.x + K @ nu  # eq. (13)
            IKH = np.eye(6) - K @ H
            self.P = IKH @ self.P @ IKH.T + K @ Q @ K.T  # eq. (14), Joseph form
        return res

    def correct_position(self, t: float, z_p, sigma, f=None, gate: bool = True):
        """Absolute position z_p (GNSS, reference) with H = [I 0], Q_p = sigma^2 I (sigma a
        number), diag(sigma^2) (sigma per axis, (3,)), or Q_p = sigma given as a (3, 3)
        covariance."""
        self.predict(t, f)
        H = np.hstack([np.eye(3), np.zeros((3, 3))])
        Q = np.asarray(sigma, float)
        Q = Q * Q * np.eye(3) if Q.ndim <= 1 else Q.reshape(3, 3)
        return self._correct(H, np.asarray(z_p, float), Q, gate)

    def correct_displacement(self, t: float, z_dr, sigma: float, f=None, gate: bool = False):
        """Position difference over one step t_s, in the world frame, with H = [0 I]."""
        self.predict(t, f)
        H = np.hstack([np.zeros((3, 3)), np.eye(3)])
        return self._correct(H, np.asarray(z_dr, float), sigma**2 * np.eye(3), gate)

    def advance_by(self, t: float, D_W, sigma: float) -> None:
        """Dead reckoning: the position moves by a measured displacement D_W [m] (wheel
        odometry as the motion input) from the filter's time to t, and its covariance grows by
        sigma^2 I; dr becomes that displacement per step t_s. Nothing else is predicted."""
        dt = float(t) - self.t
        if dt <= 0.0:
            return
        D = np.asarray(D_W, float).reshape(3)
        self.x[:3] += D
        self.x[3:] = D * (self.prm.step_s / dt)
        self.P[:3, :3] += sigma**2 * np.eye(3)
        self.P[3:, :] = 0.0
        self.P[:, 3:] = 0.0
        self.P[3:, 3:] = (sigma * self.prm.step_s / dt) ** 2 * np.eye(3)
        self.t = float(t)

    def force_from_command(self, v_W) -> np.ndarray:
        """f of eq. (16) that relaxes the velocity dr / t_s towards the commanded v_W [m/s]."""
        v = self.x[3:] / self.prm.step_s
        return self.prm.robot_mass * (np.asarray(v_W, float) - v) / self.prm.command_time_constant


class OrientationEKF:
    """Quaternion EKF (eq. 19-21): q [qx qy qz qw] of R_WB, gyro bias b [rad/s]; P over [dth, db].

    The error is on the right, q_true = q * exp(dth), so dth is in the body frame.
    """

    def __init__(self, params: FusionParams, q0, imu_noise_density: float, bias_walk: float):
        self.prm = params
        self.q = qt.normalize(q0)
        self.b = np.zeros(3)
        self.P = np.diag([params.initial_angle_sigma**2] * 3 + [params.gyro_bias_sigma**2] * 3)
        self.sigma_g = float(imu_noise_density)
        self.sigma_b = float(bias_walk)
        self.gate = MahalanobisGate(
            params.gate_chi2_p, params.gate_max_angle_sigma, params.gate_consensus, 0.1
        )

    def predict(self, w_meas, dt: float) -> None:
        """Gyro step: q <- q * exp(1/2 Omega(w - b) dt) exactly (eq. 20, ERRATA item 1)."""
        if dt <= 0:
            return
        w = np.asarray(w_meas, float) - self.b
        self.q = _propagate(self.q, w, dt)
        F = np.eye(6)
        F[:3, :3] = _exp_so3(-w * dt)
        F[0, 3] = F[1, 4] = F[2, 5] = -dt
        P = F @ self.P @ F.T
        g, b = self.sigma_g**2 * dt, self.sigma_b**2 * dt
        P.flat[::7] += (g, g, g, b, b, b)  # + Qd, diagonal
        self.P = P

    @property
    def R_WB(self) -> np.ndarray:
        # quaternion.to_rotation_matrix's arithmetic on one quaternion (called at the IMU's rate,
        # where the vectorised form's array overhead was 50-70 us a call)
        q = self.q / np.linalg.norm(self.q, axis=-1, keepdims=True)
        x, y, z, w = float(q[0]), float(q[1]), float(q[2]), float(q[3])
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])  # fmt: skip

    def _correct(self, H, r, Qm, gate: bool = True) -> GateResult:
        HPHt = H @ self.P @ H.T
        res = self.gate.test(r, HPHt, Qm) if gate else GateResult(True, 0.0)
        if res.reanchored:
            self.P = self.P + H.T @ np.outer(r, r) @ H
            HPHt = H @ self.P @ H.T
        if res.accepted:
            S = HPHt + Qm
            K = np.linalg.solve(S, H @ self.P).T
            dx = K @ r
            self.q = qt.normalize(qt.multiply(self.q, qt.rotvec_to_quat(dx[:3])))
            self.b = self.b + dx[3:]
            IKH = np.eye(6) - K @ H
            self.P = IKH @ self.P @ IKH.T + K @ Qm @ K.T
        return res

    def correct_orientation(self, q_meas, sigma, gate: bool = True) -> GateResult:
        """A measured orientation (e.g. from the visual odometry); sigma [rad] is one 1-sigma
        angle or three, about the body x, y, z axes (z: the heading of a near-level body)."""
        r = qt.quat_to_rotvec(qt.multiply(qt.conjugate(self.q), qt.normalize(q_meas)))
        H = np.hstack([np.eye(3), np.zeros((3, 3))])
        sig = np.broadcast_to(np.asarray(sigma, float), (3,))
        return self._correct(H, r, np.diag(sig**2), gate)

    def correct_gravity(self, a_B, sigma: float, g: float = GRAVITY) -> GateResult | None:
        """AHRS correction: the accelerometer's specific force at rest is R_WB^T [0, 0, g].

        Skipped (None) when |a| differs from g by more than gravity_max_deviation (the body is
        accelerating). Fixes roll and pitch; the heading is unobservable from gravity.
        """
        a = np.asarray(a_B, float)
        na = float(np.linalg.norm(a))
        if abs(na - g) > self.prm.gravity_max_deviation:
            return None
        u = self.R_WB.T @ np.array([0.0, 0.0, 1.0])
        H = np.hstack([skew(u), np.zeros((3, 3))])
        Qm = sigma**2 * np.eye(3) + 1e-9 * np.eye(3)
        return self._correct(H, a / na - u, Qm, gate=False)
