"""Localization precision metrics (thesis 3.1, eq. 3-7; 5.4; ERRATA item 9).

Association by nearest timestamp, alignment S of the estimate onto the reference (Umeyama
least squares without scale, first pose S = Q_1 P'_1^-1, or none), the translational ATE (mean of
eq. 4 and RMSE), the translational RPE mean with Delta = 1 pair (eq. 6-7) or a time Delta, and the
reliability counts of 5.4: ``track_lost`` (gaps over 2 s), ``coverage`` and ``loc_failed``.
"""

from dataclasses import dataclass

import numpy as np

from hexdrake.localization.trajectory import Trajectory

ALIGNMENTS = ("umeyama", "first", "none")


@dataclass
class MetricsParams:
    max_dt: float = 0.02  # s, association tolerance
    align: str = "umeyama"  # umeyama | first | none
    gap_s: float = 2.0  # s, a gap in the estimate longer than this is a "track lost" (5.4)
    min_coverage: float = 0.75  # below this fraction of the reference covered: "loc. failed" (5.4)
    rpe_delta_t: float = 0.0  # s; 0 = Delta of one associated pair (the thesis's choice)


def associate(ref_t: np.ndarray, est_t: np.ndarray, max_dt: float) -> tuple[np.ndarray, np.ndarray]:
    """For each estimated time, the reference index of the nearest time, kept if |dt| <= max_dt.

    Returns (i_ref, i_est) index arrays of equal length, ordered by estimate time.
    """
    ref_t, est_t = np.asarray(ref_t, float), np.asarray(est_t, float)
    if len(ref_t) == 0 or len(est_t) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    k = np.clip(np.searchsorted(ref_t, est_t), 1, len(ref_t) - 1) if len(ref_t) > 1 else None
    if k is None:
        nearest = np.zeros(len(est_t), int)
    else:
        left = k - 1
        nearest = np.where(np.abs(ref_t[left] - est_t) <= np.abs(ref_t[k] - est_t), left, k)
    ok = np.abs(ref_t[nearest] - est_t) <= max_dt
    return nearest[ok], np.flatnonzero(ok)


def umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid (R, t), no scale, minimising sum |dst_i - (R src_i + t)|^2 (Umeyama 1991)."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"umeyama needs two (N, 3) arrays, got {src.shape} and {dst.shape}")
    if len(src) < 3:
        raise ValueError(f"umeyama needs at least 3 point pairs, got {len(src)}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    C = (dst - mu_d).T @ (src - mu_s) / len(src)
    U, _, Vt = np.linalg.svd(C)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    return R, mu_d - R @ mu_s


def _alignment(Q: np.ndarray, P: np.ndarray, how: str) -> np.ndarray:
    """4x4 S mapping the estimate's frame onto the reference's."""
    S = np.eye(4)
    if how == "umeyama":
        S[:3, :3], S[:3, 3] = umeyama(P[:, :3, 3], Q[:, :3, 3])
    elif how == "first":
        S = Q[0] @ np.linalg.inv(P[0])
    elif how != "none":
        raise ValueError(f"align must be one of {', '.join(ALIGNMENTS)}, got {how!r}")
    return S


def _inv(T: np.ndarray) -> np.ndarray:
    Ti = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    Ti[..., :3, :3] = Rt
    Ti[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    Ti[..., 3, 3] = 1.0
    return Ti


def rpe_errors(Q: np.ndarray, P: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """|E_t| of eq. (6): E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j), for pose pairs (i, j)."""
    dQ = _inv(Q[i]) @ Q[j]
    dP = _inv(P[i]) @ P[j]
    E = _inv(dQ) @ dP
    return np.linalg.norm(E[:, :3, 3], axis=1)


def gaps(ref_t: np.ndarray, est_t: np.ndarray, gap_s: float) -> np.ndarray:
    """Lengths [s] of the gaps longer than gap_s in est_t within [ref_t[0], ref_t[-1]].

    The span before the first and after the last estimate counts as a gap too.
    """
    if len(ref_t) == 0:
        return np.zeros(0)
    t0, t1 = float(ref_t[0]), float(ref_t[-1])
    inside = est_t[(est_t >= t0) & (est_t <= t1)]
    d = np.diff(np.concatenate([[t0], inside, [t1]]))
    return d[d > gap_s]


def evaluate(ref: Trajectory, est: Trajectory, params: MetricsParams | None = None) -> dict:
    """All metrics of one estimate against its reference, as a dict (lengths in metres).

    Keys: ate_t_mean, ate_t_rmse, rpe_t_mean (NaN with fewer than 2 pairs), pairs, track_lost,
    coverage, loc_failed.
    """
    prm = params or MetricsParams()
    if prm.align not in ALIGNMENTS:
        raise ValueError(f"align must be one of {', '.join(ALIGNMENTS)}, got {prm.align!r}")
    if prm.max_dt < 0:
        raise ValueError(f"max_dt must be >= 0 s, got {prm.max_dt}")
    i_ref, i_est = associate(ref.t, est.t, prm.max_dt)
    n = len(i_ref)
    out = {"ate_t_mean": float("nan"), "ate_t_rmse": float("nan"), "rpe_t_mean": float("nan")}
    if n > 0:
        Q = ref.matrices()[i_ref]
        P = est.matrices()[i_est]
        if prm.align == "umeyama" and n < 3:
            S = np.eye(4)
            S[:3, 3] = (Q[:, :3, 3] - P[:, :3, 3]).mean(0)
        else:
            S = _alignment(Q, P, prm.align)
        P = S @ P
        e = np.linalg.norm(P[:, :3, 3] - Q[:, :3, 3], axis=1)  # |F_t| of eq. (3)
        out["ate_t_mean"] = float(e.mean())  # eq. (4)
        out["ate_t_rmse"] = float(np.sqrt(np.mean(e * e)))
        if prm.rpe_delta_t > 0:
            t = est.t[i_est]
            j = np.searchsorted(t, t + prm.rpe_delta_t)
            i = np.flatnonzero(j < n)
            j = j[i]
        else:
            i, j = np.arange(n - 1), np.arange(1, n)
        if len(i):
            out["rpe_t_mean"] = float(rpe_errors(Q, P, i, j).mean())  # eq. (7), one Delta
    g = gaps(ref.t, est.t, prm.gap_s)
    duration = float(ref.t[-1] - ref.t[0]) if len(ref) > 1 else 0.0
    coverage = 1.0 - float(g.sum()) / duration if duration > 0 else float(n > 0)
    out.update(
        pairs=int(n),
        track_lost=int(len(g)),
        coverage=float(coverage),
        loc_failed=bool(coverage < prm.min_coverage),
    )
    return out
