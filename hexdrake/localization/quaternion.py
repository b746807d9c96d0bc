"""Quaternion conventions and propagation (thesis 4.2.2, eq. 19-21; ERRATA items 1 and 2).

hexdrake's pure layers store quaternions scalar-last, ``[qx, qy, qz, qw]``, as the thesis (eq. 19),
TUM files and scipy do. Drake's ``Quaternion`` is ``(w, x, y, z)``: convert only at the boundary
with :func:`xyzw_to_wxyz` / :func:`wxyz_to_xyzw`. Rotations are active, ``v_W = R_WB v_B``.
"""

import numpy as np


def _as_quat(q, name: str = "q") -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape[-1] != 4:
        raise ValueError(f"{name} must have 4 components on its last axis, got shape {q.shape}")
    return q


def xyzw_to_wxyz(q) -> np.ndarray:
    """[qx, qy, qz, qw] (thesis, TUM, scipy) -> (w, x, y, z) (Drake's Quaternion)."""
    q = _as_quat(q)
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


def wxyz_to_xyzw(q) -> np.ndarray:
    """(w, x, y, z) (Drake's Quaternion) -> [qx, qy, qz, qw] (thesis, TUM, scipy)."""
    q = _as_quat(q)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def normalize(q) -> np.ndarray:
    """Unit quaternion(s), sign chosen so that qw >= 0 (q and -q are the same rotation)."""
    q = _as_quat(q)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise ValueError("quaternion of zero norm")
    q = q / n
    return np.where(q[..., 3:4] < 0.0, -q, q)


def multiply(a, b) -> np.ndarray:
    """Hamilton product a * b of scalar-last quaternions (rotation b first, then a)."""
    a, b = _as_quat(a, "a"), _as_quat(b, "b")
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def conjugate(q) -> np.ndarray:
    q = _as_quat(q)
    return np.concatenate([-q[..., :3], q[..., 3:4]], axis=-1)


def to_rotation_matrix(q) -> np.ndarray:
    """R (..., 3, 3) of unit quaternion(s) [qx, qy, qz, qw]."""
    q = _as_quat(q)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    R = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )  # fmt: skip
    return R.reshape(q.shape[:-1] + (3, 3))


def from_rotation_matrix(R) -> np.ndarray:
    """Unit quaternion(s) [qx, qy, qz, qw] (qw >= 0) of rotation matrices (..., 3, 3)."""
    R = np.asarray(R, dtype=float)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"R must have shape (..., 3, 3), got {R.shape}")
    from scipy.spatial.transform import Rotation

    flat = R.reshape(-1, 3, 3)
    q = Rotation.from_matrix(flat).as_quat()  # scipy: scalar last
    return normalize(q).reshape(R.shape[:-2] + (4,))


def omega_matrix(w) -> np.ndarray:
    """Omega(w) of eq. (19), for q_dot = 1/2 Omega(w) q with q = [qx, qy, qz, qw].

    This is right multiplication by the pure quaternion (w, 0): q_dot = 1/2 q * w, i.e. w is the
    angular velocity in the body frame (what a gyroscope measures). The thesis prints the sign
    pattern of the JPL convention of its reference [51]; with Hamilton quaternions (Drake, scipy,
    TUM) a body-frame rate gives the transposed 3x3 skew block used here.
    """
    wx, wy, wz = np.asarray(w, dtype=float)
    return np.array(
        [
            [0.0, wz, -wy, wx],
            [-wz, 0.0, wx, wy],
            [wy, -wx, 0.0, wz],
            [-wx, -wy, -wz, 0.0],
        ]
    )


def propagation_matrix(w, dt: float) -> np.ndarray:
    """exp(1/2 Omega(w) dt) in closed form (eq. 20, ERRATA item 1), exact for a constant rate.

    Omega^2 = -|w|^2 I, hence exp(1/2 Omega dt) = cos(|w| dt/2) I + sin(|w| dt/2)/|w| Omega.
    """
    w = np.asarray(w, dtype=float)
    n = float(np.linalg.norm(w))
    half = 0.5 * n * dt
    # sin(n dt/2)/n -> dt/2 as n -> 0 (series keeps it exact to round-off near zero)
    s = np.sin(half) / n if n > 1e-9 else 0.5 * dt * (1.0 - half * half / 6.0)
    return np.cos(half) * np.eye(4) + s * omega_matrix(w)


def propagate(q, w, dt: float) -> np.ndarray:
    """q_{k+1} = exp(1/2 Omega(w) dt) q_k, renormalised (body-frame rate w [rad/s], dt [s])."""
    q1 = propagation_matrix(w, dt) @ _as_quat(q)
    return q1 / np.linalg.norm(q1)


def rotation_angle(q) -> np.ndarray:
    """Angle [rad] in [0, pi] of the rotation(s) q."""
    q = normalize(q)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., :3], axis=-1), np.abs(q[..., 3]))


def rotvec_to_quat(v) -> np.ndarray:
    """Quaternion [qx, qy, qz, qw] of the rotation vector(s) v (axis * angle) [rad]."""
    v = np.asarray(v, dtype=float)
    a = np.linalg.norm(v, axis=-1, keepdims=True)
    s = np.where(a > 1e-12, np.sin(0.5 * a) / np.where(a > 1e-12, a, 1.0), 0.5)
    return np.concatenate([v * s, np.cos(0.5 * a)], axis=-1)


def quat_to_rotvec(q) -> np.ndarray:
    """Rotation vector(s) (axis * angle, angle in [0, pi]) of q."""
    q = normalize(q)
    vn = np.linalg.norm(q[..., :3], axis=-1, keepdims=True)
    ang = 2.0 * np.arctan2(vn, q[..., 3:4])
    return np.where(vn > 1e-12, q[..., :3] * ang / np.where(vn > 1e-12, vn, 1.0), 2.0 * q[..., :3])


def yaw_of(q) -> np.ndarray:
    """Heading [rad] of the body x axis in the world xy plane."""
    R = to_rotation_matrix(q)
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])
