"""LIDAR odometry on the deskewed sweeps (issue 12): each sweep registered on a local map of the
sweeps before it, from the pose the fusion predicts.

The sweeps arrive already deskewed (motion-compensated with the fused track + IMU motion over
the sweep) and expressed in the body frame B at the sweep's last scan. Two registrations:

- `small_gicp` (the default): Generalized-ICP (Segal et al. 2009; Koide's small_gicp) of the
  sweep, voxel-downsampled with local covariances, on the last `local_sweeps` registered sweeps.
- `kiss_icp`: KISS-ICP (Vizzo et al. 2023, the `kiss-icp` package) step by step, its own
  deskewing off and one thread, its constant-velocity guess replaced by ours. Its point-to-point
  ICP is biased here: the rotating 2-D scanner samples the floor along rings that move with the
  robot, and matching points to points on those rings pulls each sweep back towards the last
  one (measured: 3 % of the motion per sweep, tests/test_lidar_odometry.py). GICP matches
  planes to planes, which the rings do not bias.

Either way the initial guess is the fused pose at the sweep's time (the tracks and the IMU, a
few cm off over 1 s), not a constant-velocity extrapolation, so a turn started between two
sweeps does not start the registration half a radian off. Poses are in the world frame: the
odometry's frame is the world at the first sweep (its first pose is the guess given with it).
"""

from dataclasses import dataclass

import numpy as np

METHODS = ("small_gicp", "kiss_icp")


@dataclass
class LidarOdometryParams:
    method: str = "small_gicp"  # small_gicp (GICP) | kiss_icp (see the module docstring)
    voxel_size: float = 0.0  # m, downsampling voxel; 0: sensor range / 50, at least 0.05 m
    local_sweeps: int = 8  # small_gicp: registered sweeps (keyframes) in the local map
    # small_gicp: a registered sweep joins the local map only this far (m of the fused
    # position) from the last one that joined (0: every sweep joins). A map of the last
    # sweeps whatever the motion is rebuilt every 2-5 m at the poses that already drifted;
    # keyframes keep content seen up to local_sweeps m back (LOAM's and LIO-SAM's key poses),
    # and the local map is preprocessed once per keyframe (the dynamic mine: 43 -> 34 ms of
    # registration a sweep; docs/tracked.md)
    keyframe_distance: float = 1.0  # m
    neighbours: int = 10  # small_gicp: points in a local covariance
    max_iterations: int = 30  # registration's iterations at most
    kiss_initial_threshold: float = 0.3  # m, KISS-ICP's adaptive threshold at the start (its
    # default 2 m is for its constant-velocity guess; ours is a few cm off)
    deskew_passes: int = 2  # registrations per sweep, each deskewing with the last's pose
    min_points: int = 200  # fewer valid returns in a sweep: skipped (counted), no correction
    position_sigma: float = 0.01  # m, 1-sigma of a registered sweep's position (fusion)
    angle_sigma: float = 0.005  # rad, 1-sigma of its heading (fusion)
    # rad, 1-sigma of its roll and pitch. The sweep's floor gives the tilt against the local
    # map, which is only as good as the poses that built it: at 5 mrad the map and the fused
    # tilt held each other 4-6 mrad off on the dynamic mine and the height drifted 0.45 cm per
    # m by it. Gravity is the absolute reference and the gyro holds the tilt between: with
    # the tracks' acceleration taken out of the accelerometer and the gyro-bias prior of the
    # IMU (robot.tracked.gyro_bias_sigma), the sweeps' tilt is weighed loosely (docs/tracked.md)
    tilt_sigma: float = 0.05
    max_correction: float = 0.5  # m, a registration this far from the prediction is refused
    # small_gicp: a direction the sweep constrains weakly (along a corridor) gets the position
    # sigma scaled by sqrt(information ratio), at most this (the fusion then keeps the tracks')
    max_position_sigma: float = 0.5  # m

    def validate(self) -> None:
        if self.method not in METHODS:
            raise ValueError(
                f"lidar_odometry.method must be one of {', '.join(METHODS)}, got {self.method!r}"
            )
        for name in ("position_sigma", "angle_sigma", "tilt_sigma", "max_correction",
                     "kiss_initial_threshold", "max_position_sigma"):  # fmt: skip
            v = getattr(self, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and v > 0):
                raise ValueError(f"lidar_odometry.{name} must be a finite number > 0, got {v!r}")
        for name in ("voxel_size", "keyframe_distance"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and v >= 0):
                raise ValueError(f"lidar_odometry.{name} must be a finite number >= 0 m, got {v!r}")
        for name in ("local_sweeps", "neighbours", "min_points", "max_iterations", "deskew_passes"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"lidar_odometry.{name} must be an integer >= 1, got {v!r}")


class LidarOdometry:
    """Sweep-to-local-map registration of body-frame sweeps from an external initial guess."""

    def __init__(self, params: LidarOdometryParams, max_range: float, min_range: float = 0.0):
        params.validate()
        self.params = params
        self.voxel_size = params.voxel_size or max(0.05, float(max_range) / 50.0)
        self._max_range, self._min_range = float(max_range), float(min_range)
        self._icp = None  # KISS-ICP's pipeline (kiss_icp)
        self._local: list[np.ndarray] = []  # small_gicp: registered sweeps, downsampled, in W
        self._key_xyz = None  # small_gicp: the fused position of the last sweep that joined
        self._target = None  # small_gicp: the local map preprocessed, until it changes
        self._X_WV = None  # KISS-ICP's frame V (its first pose = I) in W
        self._last = None  # the last registration's (downsampled points in B, Hessian or None)
        self.sweeps = 0  # registered sweeps accepted (joined the local map, or not a keyframe)
        self.keyframes = 0  # of them, those that joined the local map
        self.skipped = 0  # too few returns
        self.refused = 0  # registered too far from the prediction
        self.discarded = 0  # registered, but the fusion refused the pose: not in the local map

    def register(self, points_B: np.ndarray, guess_WB: np.ndarray, commit: bool = True):
        """The body pose X_WB (4x4) of a sweep whose points (N, 3) are in B, from the initial
        guess X_WB (4x4); None when the sweep is skipped (too few points) or refused (the
        registration lands more than max_correction from the guess). With commit false the
        sweep does not join the local map yet (add_to_map: at the fused pose)."""
        pts = np.asarray(points_B, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        guess_WB = np.asarray(guess_WB, dtype=float)
        if len(pts) < self.params.min_points:
            self.skipped += 1
            return None
        if self.params.method == "kiss_icp":
            X = self._register_kiss(pts, guess_WB, commit)
        else:
            X = self._register_gicp(pts, guess_WB, commit)
        return X

    def position_covariance(self, X_WB: np.ndarray) -> np.ndarray:
        """(3, 3) world-frame covariance of the last registered position: position_sigma^2 in
        the best-constrained horizontal direction and in z, larger in a horizontal direction
        where the sweep's information (GICP's Hessian, rotation marginalised out) is weaker
        (by the ratio), capped at max_position_sigma^2; isotropic without a Hessian (KISS-ICP,
        the first sweep)."""
        prm = self.params
        H = None if self._last is None else self._last[1]
        if H is None:
            return prm.position_sigma**2 * np.eye(3)
        H = 0.5 * (H + H.T)
        Hrr, Hrt, Htt = H[:3, :3], H[:3, 3:], H[3:, 3:]
        S = Htt - Hrt.T @ np.linalg.solve(Hrr + 1e-12 * np.eye(3), Hrt)
        R = np.asarray(X_WB)[:3, :3]
        S_W = R @ (0.5 * (S + S.T)) @ R.T
        # the floor makes z by far the best-constrained direction: the horizontal directions
        # are weighed against the best horizontal one, z on its own
        w, V = np.linalg.eigh(S_W[:2, :2])
        w = np.maximum(w, 1e-12 * max(w.max(), 1e-12))
        var = np.minimum(prm.position_sigma**2 * w.max() / w, prm.max_position_sigma**2)
        cov = np.zeros((3, 3))
        cov[:2, :2] = (V * var) @ V.T
        cov[2, 2] = prm.position_sigma**2
        return cov

    def add_to_map(self, X_WB: np.ndarray) -> None:
        """The last registered sweep joins the local map at the pose X_WB (the fused one: a
        sweep that slid along a corridor does not bend the map the next ones register on)."""
        if self._last is None or self._last[0] is None:
            return  # nothing registered since the last call
        P = self._last[0]
        X = np.asarray(X_WB, dtype=float)
        if self.params.method == "kiss_icp":
            icp = self._icp
            pose_V = np.linalg.inv(self._X_WV) @ X
            icp.local_map.update(P, pose_V)
            icp.last_delta = np.linalg.inv(icp.last_pose) @ pose_V
            icp.last_pose = pose_V
            self.keyframes += 1  # its voxel map takes every sweep
        else:
            d = self.params.keyframe_distance
            if self._key_xyz is None or np.linalg.norm(X[:3, 3] - self._key_xyz) >= d:
                self._local.append(P @ X[:3, :3].T + X[:3, 3])
                del self._local[: -self.params.local_sweeps]
                self._key_xyz = X[:3, 3].copy()
                self._target = None
                self.keyframes += 1
        self._last = (None, self._last[1])  # its information stays (position_covariance)
        self.sweeps += 1

    def discard(self) -> None:
        """The last registered sweep does not join the local map (the fusion refused its pose);
        its information stays for position_covariance."""
        if self._last is not None and self._last[0] is not None:
            self._last = (None, self._last[1])
            self.discarded += 1

    def _refuse(self, X_WB, guess_WB) -> bool:
        if np.linalg.norm(X_WB[:3, 3] - guess_WB[:3, 3]) > self.params.max_correction:
            self.refused += 1
            return True
        return False

    def _register_gicp(self, pts, guess_WB, commit: bool):
        import small_gicp

        v, k = self.voxel_size, self.params.neighbours
        src, _ = small_gicp.preprocess_points(pts, downsampling_resolution=v, num_neighbors=k)
        X, H = guess_WB, None
        if self._local:
            if self._target is None:  # the local map changed since the last sweep
                self._target = small_gicp.preprocess_points(
                    np.vstack(self._local), downsampling_resolution=v, num_neighbors=k
                )
            tgt, tree = self._target
            res = small_gicp.align(
                tgt, src, tree, init_T_target_source=guess_WB, registration_type="GICP",
                max_correspondence_distance=3 * v, num_threads=1,
                max_iterations=self.params.max_iterations,
            )  # fmt: skip
            X, H = np.array(res.T_target_source), np.array(res.H)
            if self._refuse(X, guess_WB):
                return None
        self._last = (np.array(src.points()[:, :3]), H)
        if commit:
            self.add_to_map(X)
        return X

    def _register_kiss(self, pts, guess_WB, commit: bool):
        if self._icp is None:
            from kiss_icp.config import KISSConfig
            from kiss_icp.kiss_icp import KissICP

            config = KISSConfig()
            config.data.deskew = False  # our sweeps come deskewed
            config.data.max_range, config.data.min_range = self._max_range, self._min_range
            config.mapping.voxel_size = self.voxel_size
            config.registration.max_num_threads = 1
            config.registration.max_num_iterations = self.params.max_iterations
            config.adaptive_threshold.initial_threshold = self.params.kiss_initial_threshold
            self._icp = KissICP(config)
            self._X_WV = guess_WB.copy()
        icp = self._icp
        guess_V = np.linalg.inv(self._X_WV) @ guess_WB
        # KissICP.register_frame step by step (no deskewing), with our initial guess in place
        # of its constant-velocity one, and its map updated only with an accepted pose
        source, frame_down = icp.voxelize(pts)
        sigma = icp.adaptive_threshold.get_threshold()
        pose_V = guess_V
        if not icp.local_map.empty():
            pose_V = icp.registration.align_points_to_map(
                points=source,
                voxel_map=icp.local_map,
                initial_guess=guess_V,
                max_correspondance_distance=3 * sigma,
                kernel=sigma,
            )
        X_WB = self._X_WV @ pose_V
        if self._refuse(X_WB, guess_WB):
            return None
        self._last = (frame_down, None)
        if commit:
            icp.adaptive_threshold.update_model_deviation(np.linalg.inv(guess_V) @ pose_V)
            self.add_to_map(X_WB)
        return X_WB
