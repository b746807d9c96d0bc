"""Closed-form forward and inverse kinematics of a 3-DoF hexapod leg (coxa, femur, tibia).

The motion gait of thesis 5.3 defines curves for the leg endpoints and turns them into servo
angles by inverse kinematics; this module is that step. Angles follow HexapodGeometry's
conventions (leg frame L, q = 0 stretched, elevation angles positive up, knee-up solution).
All functions are vectorised over leading axes.
"""

from functools import lru_cache

import numpy as np

from hexdrake.locomotion.geometry import LEG_NAMES, PHANTOMX, HexapodGeometry


class UnreachableError(ValueError):
    """A foot target outside the leg's workspace or joint limits."""


def leg_fk(q: np.ndarray, geom: HexapodGeometry = PHANTOMX) -> np.ndarray:
    """Foot-sphere centre p_L (..., 3) in the leg frame from joint angles q (..., 3)."""
    q = np.asarray(q, dtype=float)
    if q.shape[-1] != 3:
        raise ValueError(f"leg_fk: q must have shape (..., 3) [coxa, femur, tibia], got {q.shape}")
    q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
    r = geom.coxa_length + geom.femur_length * np.cos(q2) + geom.tibia_length * np.cos(q2 + q3)
    z = geom.femur_length * np.sin(q2) + geom.tibia_length * np.sin(q2 + q3)
    return np.stack([r * np.cos(q1), r * np.sin(q1), z], axis=-1)


def leg_ik_unchecked(p_L: np.ndarray, geom: HexapodGeometry = PHANTOMX) -> tuple:
    """Knee-up IK without raising: returns (q (..., 3), ok (...) bool mask).

    ok is False where the target is out of reach, too close to the coxa axis, or where the
    solution violates a joint limit; q holds NaN where the target is out of reach.
    """
    p_L = np.asarray(p_L, dtype=float)
    if p_L.shape[-1] != 3:
        raise ValueError(f"leg_ik: p_L must have shape (..., 3) [x, y, z], got {p_L.shape}")
    x, y, z = p_L[..., 0], p_L[..., 1], p_L[..., 2]
    l2, l3 = geom.femur_length, geom.tibia_length
    rho = np.hypot(x, y)
    q1 = np.arctan2(y, x)
    u = rho - geom.coxa_length  # horizontal distance from the femur joint
    d2 = u * u + z * z
    c3 = (d2 - l2 * l2 - l3 * l3) / (2.0 * l2 * l3)
    in_reach = (np.abs(c3) <= 1.0) & (rho > 1e-3)
    with np.errstate(invalid="ignore"):
        q3 = -np.arccos(np.where(in_reach, c3, np.nan))  # knee up: tibia bends down
        q2 = np.arctan2(z, u) - np.arctan2(l3 * np.sin(q3), l2 + l3 * np.cos(q3))
    q = np.stack([q1, q2, q3], axis=-1)
    lo = np.array([geom.coxa_limits[0], geom.femur_limits[0], geom.tibia_limits[0]])
    hi = np.array([geom.coxa_limits[1], geom.femur_limits[1], geom.tibia_limits[1]])
    with np.errstate(invalid="ignore"):
        in_limits = np.all((q >= lo - 1e-9) & (q <= hi + 1e-9), axis=-1)
    return q, in_reach & in_limits


def leg_ik(p_L: np.ndarray, geom: HexapodGeometry = PHANTOMX) -> np.ndarray:
    """Joint angles (..., 3) that put the foot-sphere centre at p_L (..., 3) in the leg frame.

    Raises UnreachableError naming the first target that is out of reach or out of limits.
    """
    q, ok = leg_ik_unchecked(p_L, geom)
    if not np.all(ok):
        bad = np.argwhere(~np.atleast_1d(ok))[0]
        target = np.asarray(p_L, dtype=float).reshape(-1, 3)[
            np.ravel_multi_index(tuple(bad), np.atleast_1d(ok).shape)
        ]
        raise UnreachableError(
            f"leg_ik: foot target {np.round(target, 4).tolist()} m (leg frame) is outside the "
            "leg's workspace or joint limits"
        )
    return q


@lru_cache(maxsize=8)
def _mounts(geom: HexapodGeometry) -> tuple[np.ndarray, np.ndarray]:
    """(6, 3, 3) R_BL and (6, 3) p_BL of the legs in LEG_NAMES order."""
    R, p = [], []
    for leg in LEG_NAMES:
        m = geom.mount(leg)
        c, s = np.cos(m.yaw), np.sin(m.yaw)
        R.append([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        p.append(m.p_BL)
    return np.array(R), np.array(p, dtype=float)


def body_to_leg(p_B: np.ndarray, geom: HexapodGeometry = PHANTOMX) -> np.ndarray:
    """Foot positions (6, 3) in the body frame -> each in its own leg frame (6, 3)."""
    p_B = np.asarray(p_B, dtype=float)
    if p_B.shape != (len(LEG_NAMES), 3):
        raise ValueError(f"body_to_leg: p_B must have shape (6, 3), got {p_B.shape}")
    R_BL, p_BL = _mounts(geom)
    return np.einsum("kji,kj->ki", R_BL, p_B - p_BL)  # R_BL^T (p_B - p_BL)


def leg_to_body(p_L: np.ndarray, geom: HexapodGeometry = PHANTOMX) -> np.ndarray:
    """Inverse of body_to_leg."""
    p_L = np.asarray(p_L, dtype=float)
    if p_L.shape != (len(LEG_NAMES), 3):
        raise ValueError(f"leg_to_body: p_L must have shape (6, 3), got {p_L.shape}")
    R_BL, p_BL = _mounts(geom)
    return np.einsum("kij,kj->ki", R_BL, p_L) + p_BL


def body_fk(q: np.ndarray, geom: HexapodGeometry = PHANTOMX) -> np.ndarray:
    """Foot-sphere centres (6, 3) in the body frame from the 18 joint angles (joint_names order)."""
    q = np.asarray(q, dtype=float)
    if q.shape != (3 * len(LEG_NAMES),):
        raise ValueError(f"body_fk: q must have shape (18,), got {q.shape}")
    return leg_to_body(leg_fk(q.reshape(6, 3), geom), geom)


def body_ik(p_B: np.ndarray, geom: HexapodGeometry = PHANTOMX) -> np.ndarray:
    """The 18 joint angles (joint_names order) for foot-sphere centres p_B (6, 3) in the body."""
    return leg_ik(body_to_leg(p_B, geom), geom).reshape(-1)


def body_ik_clipped(p_B: np.ndarray, geom: HexapodGeometry = PHANTOMX) -> tuple:
    """Like body_ik but never raises: unreachable legs keep `fallback` handling to the caller.

    Returns (q (18,), ok (6,) per-leg mask); legs that are not ok hold NaN or limit-violating
    angles clipped into the limits.
    """
    q, ok = leg_ik_unchecked(body_to_leg(p_B, geom), geom)
    q = q.reshape(-1)
    return np.clip(np.nan_to_num(q), geom.lower_limits, geom.upper_limits), ok
