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
    angles = np.asarray(angles, dtype=float)
    return np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=-1)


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
    at that scan's time (scan by scan, each scan's beams in order: `points_B(k)` of every k,
    mapped). All scans at once: beam n of scan k is p_BS + r [cos a_n, c_k sin a_n, s_k sin
    a_n] in B (R_BS(phi_k) of the scan plane's direction)."""
    X_WB = np.asarray(X_WB, dtype=float)
    K = len(sweep.times)
    if X_WB.shape != (K, 4, 4):
        raise ValueError(f"deskewing needs one 4x4 pose per scan ({K}), got {X_WB.shape}")
    if K == 0:
        return np.zeros((0, 3))
    r = np.asarray(sweep.ranges, dtype=float).reshape(K, -1)
    ok = np.isfinite(r)
    kk, nn = np.nonzero(ok)  # row-major: scan by scan, beams in order
    ca, sa = np.cos(sweep.angles)[nn], np.sin(sweep.angles)[nn]
    phi = np.asarray(sweep.servo, dtype=float)[kk]
    rr = r[kk, nn]
    p_B = np.empty((len(kk), 3))
    p_B[:, 0] = ca * rr
    p_B[:, 1] = np.cos(phi) * sa * rr
    p_B[:, 2] = np.sin(phi) * sa * rr
    p_B += sweep.p_BS
    R, t = X_WB[kk, :3, :3], X_WB[kk, :3, 3]
    return np.einsum("mij,mj->mi", R, p_B) + t


def interpolate_poses(t_query, times, X: np.ndarray) -> np.ndarray:
    """(Q, 4, 4) poses at t_query from a history (times ascending, X (K, 4, 4)): translation
    linear, rotation by the relative rotation's axis-angle (slerp); clamped at the ends."""
    t_query = np.atleast_1d(np.asarray(t_query, dtype=float))
    times = np.asarray(times, dtype=float)
    X = np.asarray(X, dtype=float)
    n = len(times)
    k = np.searchsorted(times, t_query, side="right") - 1
    out = np.empty((len(t_query), 4, 4))
    # clamped: before the first pose, at or after the last, or between two of the same time
    k1 = np.minimum(k + 1, n - 1)
    inner = (k >= 0) & (k < n - 1)
    inner &= times[k1] > times[np.clip(k, 0, n - 1)]
    out[:] = X[np.clip(k, 0, n - 1)]
    if np.any(inner):
        i, j = k[inner], k[inner] + 1
        a = (t_query[inner] - times[i]) / (times[j] - times[i])
        R0, R1 = X[i, :3, :3], X[j, :3, :3]
        rel = np.einsum("mji,mjk->mik", R0, R1)  # R0^T R1
        r = a[:, None] * _R_to_rotvec_many(rel)
        out[inner, :3, :3] = np.einsum("mij,mjk->mik", R0, _rotvec_to_R_many(r))
        out[inner, :3, 3] = (1 - a)[:, None] * X[i, :3, 3] + a[:, None] * X[j, :3, 3]
        out[inner, 3] = (0.0, 0.0, 0.0, 1.0)
    return out


def _R_to_rotvec_many(R: np.ndarray) -> np.ndarray:
    """(M, 3) rotation vectors of (M, 3, 3) rotation matrices (_R_to_rotvec of each)."""
    out = np.zeros((len(R), 3))
    c = np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    th = np.arccos(c)
    v = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], -1)
    half_turn = math.pi - th < 1e-6
    regular = ~(th < 1e-9) & ~half_turn  # (a NaN rotation gives NaN, as _R_to_rotvec)
    out[regular] = v[regular] * (th[regular] / (2 * np.sin(th[regular])))[:, None]
    for m in np.nonzero(half_turn)[0]:  # the axis from the symmetric part (rare)
        out[m] = _R_to_rotvec(R[m])
    return out


def _rotvec_to_R_many(r: np.ndarray) -> np.ndarray:
    """(M, 3, 3) rotation matrices of (M, 3) rotation vectors (Rodrigues)."""
    th = np.linalg.norm(r, axis=1)
    safe = np.where(th < 1e-12, 1.0, th)
    k = r / safe[:, None]
    Kx = np.zeros((len(r), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    Kx[:, 1, 0], Kx[:, 2, 0], Kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s = np.where(th < 1e-12, 0.0, np.sin(th))[:, None, None]
    c1 = np.where(th < 1e-12, 0.0, 1 - np.cos(th))[:, None, None]
    return np.eye(3) + s * Kx + c1 * (Kx @ Kx)


def _R_to_rotvec(R: np.ndarray) -> np.ndarray:
    """The rotation vector (axis times angle) of a rotation matrix."""
    c = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    th = math.acos(c)
    if th < 1e-9:
        return np.zeros(3)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if math.pi - th < 1e-6:  # near a half turn: the axis from the symmetric part, its sign
        w, V = np.linalg.eigh((R + R.T) / 2)  # from the antisymmetric part (v) where it has one
        axis = V[:, -1]
        return (-axis if axis @ v < 0 else axis) * th
    return v * th / (2 * math.sin(th))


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
