"""RGB-D visual odometry: the ORB-SLAM2 role of thesis 4.2.1 (tracking, keyframes, relocalization).

ORB features of the colour image get their depth from the depth image. Each frame is matched
against a local map of 3D landmarks (those of the last few keyframes), guided by the pose
predicted with a constant-velocity model, and its camera pose X_WC is found by PnP with RANSAC and
refined on the inliers. A frame becomes a keyframe when too few of the local map's landmarks hold
or the camera moved far enough; its features with depth become landmarks (inlier landmarks keep
their positions, which bounds drift while the map is re-observed). Too few inliers for
`lost_after_frames` frames means the track is lost; the odometry then tries to relocalize the
frame against stored keyframes near the last pose, with no prior on the pose. Failures therefore
come from the images only (few textured features, too little overlap). No loop closing.
"""

from dataclasses import dataclass, field

import cv2
import numpy as np

from hexdrake.localization.params import VisualOdometryParams


@dataclass
class VoResult:
    tracked: bool  # a pose was estimated for this frame
    X_WB: np.ndarray | None  # 4x4 body pose in the odometry's frame (None when not tracked)
    state: str  # "init" | "tracking" | "relocalized" | "lost"
    inliers: int = 0
    matches: int = 0
    keyframe: bool = False


@dataclass
class _Keyframe:
    X_WC: np.ndarray
    desc: np.ndarray  # (N, 32) uint8
    p_W: np.ndarray  # (N, 3) landmark positions
    n_ref: int = 0  # landmarks tracked when it was made: the reference for "too few hold"


@dataclass
class _Frame:
    uv: np.ndarray  # (N, 2) px
    desc: np.ndarray  # (N, 32)
    p_C: np.ndarray  # (N, 3) back-projected point, NaN where the depth is invalid


def _inv(X: np.ndarray) -> np.ndarray:
    Xi = np.eye(4)
    Xi[:3, :3] = X[:3, :3].T
    Xi[:3, 3] = -X[:3, :3].T @ X[:3, 3]
    return Xi


def _angle(R: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


@dataclass
class VisualOdometry:
    """Feed frames with :meth:`process`; poses are X_WB of the body, in the frame of X_WB0."""

    params: VisualOdometryParams
    K: np.ndarray  # 3x3 camera intrinsics
    X_BC: np.ndarray = field(default_factory=lambda: np.eye(4))  # camera in body
    X_WB0: np.ndarray = field(default_factory=lambda: np.eye(4))  # pose of the first frame

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, float)
        if self.K.shape != (3, 3):
            raise ValueError(f"K must be a 3x3 intrinsic matrix, got shape {self.K.shape}")
        p = self.params
        self._orb = cv2.ORB_create(
            nfeatures=p.n_features,
            scaleFactor=p.scale_factor,
            nlevels=p.n_levels,
            fastThreshold=p.fast_threshold,
        )
        self._bf = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.reset(self.X_WB0)

    def reset(self, X_WB0: np.ndarray | None = None) -> None:
        if X_WB0 is not None:
            self.X_WB0 = np.asarray(X_WB0, float)
        self.keyframes: list[_Keyframe] = []
        self.X_WC: np.ndarray | None = None  # last tracked camera pose
        self._v = np.eye(4)  # last inter-frame motion X_C(k-1)C(k)
        self._t_last = None
        self._misses = 0
        self.state = "init"

    # -- features ------------------------------------------------------------------------------
    def _features(self, rgb: np.ndarray, depth: np.ndarray) -> _Frame:
        img = np.asarray(rgb)
        if img.ndim == 3:
            gray = cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2GRAY)
        else:
            gray = np.ascontiguousarray(img, dtype=np.uint8)
        depth = np.asarray(depth, dtype=np.float32).reshape(gray.shape[:2])
        kps, desc = self._orb.detectAndCompute(gray, None)
        if desc is None or len(kps) == 0:
            return _Frame(np.zeros((0, 2)), np.zeros((0, 32), np.uint8), np.zeros((0, 3)))
        uv = np.array([k.pt for k in kps], dtype=float)
        iu = np.clip(np.round(uv[:, 0]).astype(int), 0, gray.shape[1] - 1)
        iv = np.clip(np.round(uv[:, 1]).astype(int), 0, gray.shape[0] - 1)
        z = depth[iv, iu].astype(float)
        ok = np.isfinite(z) & (z >= self.params.min_depth) & (z <= self.params.max_depth)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        p_C = np.c_[(uv[:, 0] - cx) * z / fx, (uv[:, 1] - cy) * z / fy, z]
        p_C[~ok] = np.nan
        return _Frame(uv, desc, p_C)

    # -- matching and pose ---------------------------------------------------------------------
    def _match(self, desc_q: np.ndarray, desc_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Indices (iq, it) of ratio-tested matches from query to train descriptors."""
        if len(desc_q) < 2 or len(desc_t) < 2:
            return np.zeros(0, int), np.zeros(0, int)
        knn = self._bf.knnMatch(desc_q, desc_t, k=2)
        m = np.array(
            [(a.queryIdx, a.trainIdx, a.distance, b.distance) for a, b in knn if True], float
        ).reshape(-1, 4)
        ok = (m[:, 2] <= self.params.max_hamming) & (m[:, 2] < self.params.ratio * m[:, 3])
        return m[ok, 0].astype(int), m[ok, 1].astype(int)

    def _pnp(self, p_W: np.ndarray, uv: np.ndarray):
        """X_WC and inlier mask from 3D-2D correspondences, or (None, None)."""
        if len(p_W) < max(6, self.params.min_inliers // 2):
            return None, None
        cv2.setRNGSeed(1234)  # RANSAC samples reproducibly, whatever ran before
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            p_W.astype(np.float64), uv.astype(np.float64), self.K, None,
            iterationsCount=self.params.ransac_iterations,
            reprojectionError=self.params.ransac_reprojection_px,
            confidence=0.999, flags=cv2.SOLVEPNP_EPNP,
        )  # fmt: skip
        if not ok or inl is None or len(inl) < 6:
            return None, None
        idx = inl.ravel()
        rvec, tvec = cv2.solvePnPRefineLM(p_W[idx], uv[idx], self.K, None, rvec, tvec)
        R, _ = cv2.Rodrigues(rvec)
        X_CW = np.eye(4)
        X_CW[:3, :3], X_CW[:3, 3] = R, tvec.ravel()
        X_WC = _inv(X_CW)
        # re-score every correspondence with the refined pose
        p_C = p_W @ R.T + tvec.ravel()
        front = p_C[:, 2] > 1e-6
        proj = (p_C[:, :2] / np.where(front, p_C[:, 2], 1.0)[:, None]) * [
            self.K[0, 0], self.K[1, 1]] + [self.K[0, 2], self.K[1, 2]]  # fmt: skip
        err = np.linalg.norm(proj - uv, axis=1)
        mask = front & (err <= self.params.ransac_reprojection_px)
        return X_WC, mask

    def _guided(self, frame: _Frame, p_W: np.ndarray, desc: np.ndarray, X_WC_pred, radius):
        """Matches whose landmark projects within `radius` px of the keypoint under X_WC_pred."""
        iq, it = self._match(frame.desc, desc)
        if X_WC_pred is not None and len(iq):
            X_CW = _inv(X_WC_pred)
            p_C = p_W[it] @ X_CW[:3, :3].T + X_CW[:3, 3]
            z = np.where(p_C[:, 2] > 1e-6, p_C[:, 2], np.nan)
            u = self.K[0, 0] * p_C[:, 0] / z + self.K[0, 2]
            v = self.K[1, 1] * p_C[:, 1] / z + self.K[1, 2]
            d = np.hypot(u - frame.uv[iq, 0], v - frame.uv[iq, 1])
            keep = np.isfinite(d) & (d <= radius)
            iq, it = iq[keep], it[keep]
        return iq, it

    def _local_map(self) -> tuple[np.ndarray, np.ndarray]:
        kfs = self.keyframes[-self.params.local_keyframes :]
        return np.vstack([k.p_W for k in kfs]), np.vstack([k.desc for k in kfs])

    def _add_keyframe(self, frame: _Frame, X_WC: np.ndarray, reuse: dict | None = None) -> None:
        ok = np.all(np.isfinite(frame.p_C), axis=1)
        p_W = frame.p_C @ X_WC[:3, :3].T + X_WC[:3, 3]
        if reuse:
            for i, pw in reuse.items():  # re-observed landmarks keep their map position
                p_W[i] = pw
                ok[i] = True
        n = int(ok.sum())
        self.keyframes.append(_Keyframe(X_WC.copy(), frame.desc[ok].copy(), p_W[ok].copy(), n))
        if len(self.keyframes) > self.params.max_keyframes:
            self.keyframes.pop(0)

    # -- main entry ----------------------------------------------------------------------------
    def process(self, t: float, rgb: np.ndarray, depth: np.ndarray) -> VoResult:
        """One colour + depth frame (H x W x 3|4 uint8, H x W metres) taken at time t."""
        frame = self._features(rgb, depth)
        prm = self.params
        if not self.keyframes:
            n3d = int(np.all(np.isfinite(frame.p_C), axis=1).sum())
            if n3d < prm.min_inliers:
                return VoResult(False, None, "init", matches=n3d)
            X_WC = self.X_WB0 @ self.X_BC
            self._add_keyframe(frame, X_WC)
            self.X_WC, self._t_last, self.state = X_WC, t, "tracking"
            return VoResult(True, X_WC @ _inv(self.X_BC), "tracking", n3d, n3d, True)

        if self.state != "lost":
            X_pred = self.X_WC @ self._v if self._misses == 0 else self.X_WC
            p_W, desc = self._local_map()
            iq, it = self._guided(frame, p_W, desc, X_pred, radius=60.0 * (1 + self._misses))
            X_WC, mask = self._pnp(p_W[it], frame.uv[iq])
            n_in = int(mask.sum()) if mask is not None else 0
            if X_WC is not None and n_in >= prm.min_inliers and self._plausible(t, X_WC):
                n_ref = max(self.keyframes[-1].n_ref, 1)
                weak = n_in < max(prm.keyframe_min_tracked * n_ref, 2 * prm.min_inliers)
                return self._accept(t, frame, X_WC, iq[mask], p_W[it][mask], n_in, len(iq),
                                    "tracking", weak)  # fmt: skip
            self._misses += 1
            if self._misses >= prm.lost_after_frames:
                self.state = "lost"
            return VoResult(False, None, self.state, n_in, len(iq))
        return self._relocalize(t, frame)

    def _plausible(self, t: float, X_WC: np.ndarray) -> bool:
        dt = max(t - self._t_last, 1e-3) if self._t_last is not None else 1.0
        jump = np.linalg.norm(X_WC[:3, 3] - self.X_WC[:3, 3])
        return bool(jump <= self.params.max_speed * dt + 0.02)

    def _accept(self, t, frame, X_WC, iq_in, pw_in, n_in, n_match, state, weak) -> VoResult:
        prm = self.params
        last_kf = self.keyframes[-1].X_WC
        dX = _inv(last_kf) @ X_WC
        new_kf = (
            weak
            or np.linalg.norm(dX[:3, 3]) > prm.keyframe_translation
            or np.degrees(_angle(dX[:3, :3])) > prm.keyframe_rotation_deg
            or state == "relocalized"
        )
        if new_kf:
            self._add_keyframe(frame, X_WC, dict(zip(iq_in.tolist(), pw_in, strict=True)))
        self._v = _inv(self.X_WC) @ X_WC if self._misses == 0 else np.eye(4)
        self.X_WC, self._t_last, self._misses, self.state = X_WC, t, 0, "tracking"
        return VoResult(True, X_WC @ _inv(self.X_BC), state, n_in, n_match, bool(new_kf))

    def _relocalize(self, t: float, frame: _Frame) -> VoResult:
        """PnP of the frame against stored keyframes nearest the last pose (no pose prior)."""
        prm = self.params
        pos = np.array([k.X_WC[:3, 3] for k in self.keyframes])
        order = np.argsort(np.linalg.norm(pos - self.X_WC[:3, 3], axis=1))
        cand = list(order[: prm.reloc_candidates])
        best = (0, None)
        for k in cand:
            kf = self.keyframes[int(k)]
            iq, it = self._match(frame.desc, kf.desc)
            if len(iq) < prm.reloc_min_inliers:
                continue
            X_WC, mask = self._pnp(kf.p_W[it], frame.uv[iq])
            n_in = int(mask.sum()) if mask is not None else 0
            if n_in > best[0]:
                best = (n_in, (X_WC, iq[mask], kf.p_W[it][mask], len(iq)))
        if best[0] >= prm.reloc_min_inliers:
            X_WC, iq_in, pw_in, n_match = best[1]
            self._misses = 1  # no velocity across the gap
            return self._accept(t, frame, X_WC, iq_in, pw_in, best[0], n_match, "relocalized",
                                True)  # fmt: skip
        return VoResult(False, None, "lost", best[0], 0)
