"""The SICK LMS151 on a rotating mount (issue 12, thesis 5.6) and its sweeps (numpy only).

Scanner frame S: beams in its x-y plane at angles -fov/2 .. +fov/2 from x_S (0.5 deg apart,
541 beams for 270 deg). The servo turns S about the robot's forward axis x_B by the servo angle
phi = 2 pi t / servo_period_s, so the scan plane always holds x_B and half a revolution
(`sweep_fraction` 0.5: 1 s, 50 scans at 50 Hz) covers every direction except a cone of
(360 - fov) / 2 = 45 deg around -x_B once: that is one 3-D sweep.

A scan is stamped with its time and servo angle; a sweep is deskewed (motion-compensated) by
mapping each scan's points with the pose at that scan's time (`sweep_points_W`).
"""

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class LidarParams:
    fov_deg: float = 270.0  # LMS151 field of view
    step_deg: float = 0.5  # angular step (at 50 Hz)
    scan_rate_hz: float = 50.0
    min_range: float = 0.5  # m, datasheet
    max_range: float = 50.0  # m, datasheet (10 % remission: 18 m); capped by sensor_range
    range_sigma: float = 0.012  # m, 1-sigma statistical error (datasheet)
    systematic_error: float = 0.03  # m, +- datasheet systematic error: a bias per run
    servo_period_s: float = 2.0  # s, one revolution of the mount
    sweep_fraction: float = 0.5  # revolutions per 3-D sweep (0.5 sees every direction once)
    seed: int = 0  # noise seed (0 bias and noise: range_sigma = systematic_error = 0)

    def validate(self) -> None:
        for name in ("fov_deg", "step_deg", "scan_rate_hz", "min_range", "max_range"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"lidar.{name} must be a finite number > 0, got {v!r}")
        if not self.fov_deg <= 360:
            raise ValueError(f"lidar.fov_deg must be at most 360, got {self.fov_deg}")
        if not self.min_range < self.max_range:
            raise ValueError(
                f"lidar.min_range {self.min_range} must be below max_range {self.max_range}"
            )
        for name in ("range_sigma", "systematic_error"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"lidar.{name} must be a finite number >= 0, got {v!r}")
        if not (math.isfinite(self.servo_period_s) and self.servo_period_s > 0):
            raise ValueError(f"lidar.servo_period_s must be > 0 s, got {self.servo_period_s}")
        if not (0 < self.sweep_fraction <= 1) or self.scans_per_sweep() < 2:
            raise ValueError(
                f"lidar.sweep_fraction must be in (0, 1] and give at least 2 scans, got "
                f"{self.sweep_fraction}"
            )

    def scans_per_sweep(self) -> int:
        return int(round(self.sweep_fraction * self.servo_period_s * self.scan_rate_hz))

    def beam_angles(self) -> np.ndarray:
        """(N,) beam angles in S, rad: -fov/2 .. +fov/2 every step (541 for the LMS151)."""
        n = int(round(self.fov_deg / self.step_deg)) + 1
        return np.radians(np.linspace(-self.fov_deg / 2, self.fov_deg / 2, n))

    def servo_angle(self, t: float) -> float:
        """rad in [0, 2 pi), the mount's angle at time t (0: scan plane level)."""
        return (2 * math.pi * t / self.servo_period_s) % (2 * math.pi)


def R_BS(phi: float) -> np.ndarray:
    """Rotation of the scanner frame S in B at servo angle phi (about x_B)."""
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def beam_dirs_S(angles: np.ndarray) -> np.ndarray:
    """(N, 3) unit beam directions in S."""
    return np.c_[np.cos(angles), np.sin(angles), np.zeros_like(angles)]


@dataclass
class LidarSweep:
    """One 3-D sweep: K scans of N beams. ranges NaN = no return (out of range, sky)."""

    times: np.ndarray  # (K,) s, each scan's time stamp
    servo: np.ndarray  # (K,) rad, the mount's angle at each scan
    ranges: np.ndarray  # (K, N) m
    angles: np.ndarray  # (N,) rad, beam angles in S
    p_BS: np.ndarray  # (3,) m, the scanner's origin in B (on the servo axis)

    @property
    def stamp(self) -> float:
        """s, the time of the sweep's last scan (-inf for an empty sweep)."""
        return float(self.times[-1]) if len(self.times) else -math.inf

    def points_B(self, k: int) -> np.ndarray:
        """(M, 3) the valid returns of scan k in B at that scan's time."""
        r = self.ranges[k]
        ok = np.isfinite(r)
        d = beam_dirs_S(self.angles[ok]) @ R_BS(float(self.servo[k])).T
        return self.p_BS + d * r[ok, None]


def empty_sweep(params: LidarParams, p_BS) -> LidarSweep:
    a = params.beam_angles()
    return LidarSweep(np.zeros(0), np.zeros(0), np.zeros((0, a.size)), a, np.asarray(p_BS, float))


def sweep_points_W(sweep: LidarSweep, X_WB: np.ndarray) -> np.ndarray:
    """(M, 3) the deskewed sweep in W: scan k's returns mapped with X_WB[k] (K, 4, 4), the pose
    at that scan's time."""
    X_WB = np.asarray(X_WB, dtype=float)
    if X_WB.shape != (len(sweep.times), 4, 4):
        raise ValueError(
            f"deskewing needs one 4x4 pose per scan ({len(sweep.times)}), got {X_WB.shape}"
        )
    out = []
    for k in range(len(sweep.times)):
        p = sweep.points_B(k)
        out.append(p @ X_WB[k, :3, :3].T + X_WB[k, :3, 3])
    return np.vstack(out) if out else np.zeros((0, 3))


def interpolate_poses(t_query, times, X: np.ndarray) -> np.ndarray:
    """(Q, 4, 4) poses at t_query from a history (times ascending, X (K, 4, 4)): translation
    linear, rotation by the relative rotation's axis-angle (slerp); clamped at the ends."""
    t_query = np.atleast_1d(np.asarray(t_query, dtype=float))
    times = np.asarray(times, dtype=float)
    out = np.empty((len(t_query), 4, 4))
    for q, t in enumerate(t_query):
        k = int(np.searchsorted(times, t, side="right")) - 1
        if k < 0:
            out[q] = X[0]
            continue
        if k >= len(times) - 1 or times[k + 1] <= times[k]:
            out[q] = X[min(k, len(times) - 1)]
            continue
        a = (t - times[k]) / (times[k + 1] - times[k])
        R0, R1 = X[k, :3, :3], X[k + 1, :3, :3]
        out[q] = np.eye(4)
        out[q, :3, :3] = R0 @ _rotvec_to_R(a * _R_to_rotvec(R0.T @ R1))
        out[q, :3, 3] = (1 - a) * X[k, :3, 3] + a * X[k + 1, :3, 3]
    return out


def _R_to_rotvec(R: np.ndarray) -> np.ndarray:
    """The rotation vector (axis times angle) of a rotation matrix."""
    c = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    th = math.acos(c)
    if th < 1e-9:
        return np.zeros(3)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if math.pi - th < 1e-6:  # near a half turn: the axis from the symmetric part
        w, V = np.linalg.eigh((R + R.T) / 2)
        return V[:, -1] * th
    return v * th / (2 * math.sin(th))


def _rotvec_to_R(r: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(r))
    if th < 1e-12:
        return np.eye(3)
    k = r / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


def simulate_scan(params: LidarParams, cast, X_WB: np.ndarray, p_BS, phi: float, max_range,
                  rng: np.random.Generator | None = None, bias: float = 0.0) -> np.ndarray:  # fmt: skip
    """(N,) ranges of one scan from pose X_WB (4x4) at servo angle phi: `cast(origins, dirs,
    max_range)` gives true distances; returns outside [min_range, max_range] become NaN, and
    the others get the bias and the Gaussian range noise of rng (None: exact)."""
    angles = params.beam_angles()
    R_WS = X_WB[:3, :3] @ R_BS(phi)
    dirs = beam_dirs_S(angles) @ R_WS.T
    o = X_WB[:3, :3] @ np.asarray(p_BS, dtype=float) + X_WB[:3, 3]
    r = cast(np.broadcast_to(o, dirs.shape), dirs, max_range)
    ok = np.isfinite(r) & (r >= params.min_range) & (r <= max_range)
    if rng is not None:
        r = r + bias + rng.normal(0.0, params.range_sigma, r.shape)
    return np.where(ok, r, np.nan)
