"""Sensor and localization parameters (thesis 4.2, 5.3.1): one home for every noise figure.

Units are SI; noise densities are continuous-time (per sqrt(Hz)), so a white noise sampled at rate
f has standard deviation density * sqrt(f), and a random walk grows by density * sqrt(dt).
"""

from dataclasses import dataclass, field


@dataclass
class ImuParams:
    """BMI055-class IMU (5.3.1), 200 Hz: white noise plus a bias random walk per axis."""

    rate_hz: float = 200.0  # Hz
    gyro_noise_density: float = 1e-4  # rad/s/sqrt(Hz)
    gyro_bias_walk: float = 1e-6  # rad/s^2/sqrt(Hz)
    gyro_bias_initial: float = 0.0  # rad/s, 1-sigma turn-on bias per axis
    accel_noise_density: float = 1.5e-3  # m/s^2/sqrt(Hz)
    accel_bias_walk: float = 1e-5  # m/s^3/sqrt(Hz)
    accel_bias_initial: float = 0.0  # m/s^2, 1-sigma turn-on bias per axis
    seed: int = 11
    # what a sample holds at the dynamic fidelity: "mean", the rate and specific force averaged
    # over the sample period (a MEMS IMU filters and decimates inside; a strapdown IMU gives
    # delta-angles and delta-velocities: hexdrake.systems.imu.MeanImuTruth), or "instant",
    # Drake's Gyroscope and Accelerometer read at the sample's instant (the contact plant's
    # vibrations then alias into the gyro's integral: docs/tracked.md "The IMU's samples")
    sampling: str = "mean"


IMU_SAMPLING = ("mean", "instant")


def check_sampling(imu: ImuParams) -> None:
    """A ValueError naming sensors.imu.sampling unless it is one of IMU_SAMPLING (the scenario
    loader checks it too; parameters made in code come here)."""
    if imu.sampling not in IMU_SAMPLING:
        raise ValueError(
            f"sensors.imu.sampling must be one of {', '.join(IMU_SAMPLING)}, got {imu.sampling!r}"
        )


@dataclass
class GnssParams:
    """GNSS receiver (2.2): white noise, a first-order Gauss-Markov bias, dropouts, outliers."""

    enabled: bool = False  # the thesis's localization trial is indoors
    rate_hz: float = 2.0  # Hz, 1-5 Hz receivers
    noise_sigma: float = 0.3  # m, white noise per horizontal axis
    vertical_noise_sigma: float = 0.6  # m, white noise on z
    bias_sigma: float = 0.5  # m, stationary 1-sigma of the slowly varying bias per axis
    bias_time_constant: float = 120.0  # s, correlation time of the bias
    dropout_rate: float = 0.01  # 1/s, rate at which a dropout starts
    dropout_mean_s: float = 5.0  # s, mean dropout duration (exponential)
    outlier_probability: float = 0.01  # chance that a fix is an outlier
    outlier_sigma: float = 10.0  # m, spread of an outlier fix
    seed: int = 12


@dataclass
class TrackingCameraParams:
    """T265-like tracking camera (4.2.3): drift growing with distance, small noise, no loss."""

    rate_hz: float = 200.0  # Hz, pose output
    scale_error_sigma: float = 0.01  # 1-sigma odometry scale error (about 1 % of distance)
    position_walk: float = 0.005  # m/sqrt(m), random-walk position drift per travelled distance
    yaw_drift_sigma: float = 0.005  # rad/m, 1-sigma systematic heading drift per metre
    yaw_walk: float = 0.003  # rad/sqrt(m), random-walk heading drift
    position_noise_sigma: float = 0.002  # m, white noise per axis
    angle_noise_sigma: float = 0.002  # rad, white noise per axis
    seed: int = 13
    # the tracking source counts as lost (localization_ok 0: the follower stops) once the
    # camera's newest pose is older than this (a T265 that lost track stops publishing)
    lost_after_s: float = 0.1  # s


@dataclass
class ReferenceParams:
    """The thesis's overhead AprilTag camera (5.4): true pose with about 1 cm noise at 20 Hz."""

    rate_hz: float = 20.0  # Hz
    # A tag tracked from a fixed camera errs mostly slowly (calibration, tag pose): a Gauss-Markov
    # error of 6 mm per axis (about 1 cm in 3D) plus 1 mm of white noise per frame.
    position_error_sigma: float = 0.006  # m per axis, slowly varying part
    error_time_constant: float = 2.0  # s, its correlation time
    position_noise_sigma: float = 0.001  # m per axis, white part
    angle_noise_sigma: float = 0.005  # rad per axis
    seed: int = 14


@dataclass
class SensorsConfig:
    rgbd_width: int = 424  # px
    rgbd_height: int = 240  # px
    rgbd_fov_y_deg: float = 58.0  # D435 depth vertical FOV
    rgbd_range: list[float] | None = None  # [near, far] m, D435: 0.2-10 m
    vo_rate_hz: float = 15.0  # colour + depth for the visual odometry
    imu: ImuParams = field(default_factory=ImuParams)
    gnss: GnssParams = field(default_factory=GnssParams)
    tracking: TrackingCameraParams = field(default_factory=TrackingCameraParams)
    reference: ReferenceParams = field(default_factory=ReferenceParams)


@dataclass
class VisualOdometryParams:
    """RGB-D visual odometry (the ORB-SLAM2 role of 4.2.1): ORB, PnP-RANSAC, keyframes."""

    n_features: int = 800  # ORB keypoints per frame
    scale_factor: float = 1.2  # ORB pyramid scale
    n_levels: int = 4  # ORB pyramid levels
    fast_threshold: int = 12  # FAST corner threshold (0-255 intensity)
    min_depth: float = 0.2  # m, D435 minimum range
    max_depth: float = 6.0  # m, landmarks farther than this are not used (far features, 4.2.1)
    max_hamming: int = 64  # bits, descriptor match acceptance
    ratio: float = 0.8  # Lowe ratio test between the best two matches
    ransac_reprojection_px: float = 2.5  # px, PnP-RANSAC inlier threshold
    ransac_iterations: int = 150  # PnP-RANSAC iterations
    min_inliers: int = 20  # fewer PnP inliers: the frame is not tracked
    lost_after_frames: int = 3  # consecutive untracked frames before the track is declared lost
    keyframe_min_tracked: float = 0.6  # keyframe when fewer than this fraction of its matches hold
    keyframe_translation: float = 0.15  # m, or after this much motion since the last keyframe
    keyframe_rotation_deg: float = 12.0  # deg, or this much rotation
    local_keyframes: int = 4  # keyframes whose landmarks form the local map
    max_keyframes: int = 300  # keyframes kept for relocalization
    reloc_min_inliers: int = 30  # PnP inliers needed to accept a relocalization
    reloc_candidates: int = 8  # stored keyframes tried per relocalization attempt
    max_speed: float = 1.0  # m/s, a larger apparent jump between frames is rejected
    position_sigma: float = 0.001  # m, 1-sigma of one frame's position, relative to the last
    angle_sigma: float = 0.01  # rad, 1-sigma of the orientation while tracking


@dataclass
class FusionParams:
    """Kalman position fusion over [p, dr] (eq. 16-18) and the quaternion EKF (eq. 19-21)."""

    step_s: float = 1.0 / 15.0  # s, t_s of eq. (18): the visual odometry period
    motion_model: str = "command"  # constant_velocity (f = 0) | command (force from gait command)
    robot_mass: float = 2.75  # kg, m of eq. (16), PhantomX with sensors (5.3)
    command_time_constant: float = 0.5  # s, how fast the body follows the gait command
    position_process_sigma: float = 0.01  # m/sqrt(s), process noise of p
    dr_process_sigma: float = 0.03  # m/sqrt(s), process noise of dr: the jerky gait motion
    dr_max_speed: float = 0.2  # m/s, cap of the spread of dr / t_s (the robot is not faster)
    initial_position_sigma: float = 0.01  # m
    initial_angle_sigma: float = 0.01  # rad
    orientation: str = "ekf"  # ekf (gyro + visual orientation [+ gravity]) | ahrs (gyro + gravity)
    use_accelerometer: bool = True  # gravity corrects roll and pitch (the AHRS of 4.2.2)
    vo_tilt_sigma: float = 0.1  # rad, odometry roll/pitch weighted this loosely: gravity rules
    gravity_sigma: float = 0.05  # rad, 1-sigma of the tilt seen in one accelerometer sample
    gravity_max_deviation: float = 0.5  # m/s^2, skip gravity when |a| - g is larger
    gravity_rate_hz: float = 20.0  # Hz, accelerometer corrections applied at most this often
    gyro_bias_sigma: float = 0.002  # rad/s, prior 1-sigma of the gyro bias (estimated)
    gate_chi2_p: float = 16.27  # chi-square gate, 3 dof at 99.9 %
    gate_max_position_sigma: float = 0.3  # m, prior spread cap used inside the position gate
    gate_max_angle_sigma: float = 0.15  # rad, prior spread cap used inside the orientation gate
    gate_consensus: int = 5  # consecutive mutually consistent rejected fixes re-anchor the filter
    gate_consensus_radius: float = 1.0  # m, how close those fixes must agree (after motion)
    ok_position_sigma: float = 1.0  # m, localization_ok while the position 1-sigma is below this


@dataclass
class LoopClosureParams:
    """The SLAM back end (hexdrake/slam/, not in the thesis): submaps, loop closures registered
    on earlier submaps, a pose graph, and the map re-fused from the submaps that moved. Corrects
    the pose used by mapping, planning and following. On by default for the drifting sources
    (false: the thesis's raw pose); truth never uses it."""

    enabled: bool = True
    registration: str = "ours"  # ours | small_gicp (hexdrake.slam.registration; bench slam)
    pose_graph: str = "gtsam"  # gtsam (iSAM2) | ours (hexdrake.slam.pose_graph; bench slam)
    # Submaps (hexdrake.slam.submap): a new one every submap_distance metres of path or
    # submap_period_s seconds, whichever comes first.
    submap_distance: float = 1.5  # m (an earlier visit, min_age back, is then in closed ones)
    submap_period_s: float = 60.0  # s
    voxel: float = 0.04  # m, voxel of a submap's fused cloud (its points keep their mean)
    merge_overlap: float = 0.9  # a closed submap keeps only its voxels outside the older ones
    # (docs/slam.md); after a closure it is dropped when fewer than (1 - this) of them are new:
    # memory stays flat on revisits
    refuse_points_per_update: int = 60000  # re-fusion after a closure is spread over updates
    closure_steps_per_update: int = 3  # a registration's pieces (k-d tree, ICP stages, basin
    # directions: 8 in all) done per update, so a closure takes about 3 updates, none stalls
    depth_stride: int = 2  # depth pixels: every 2nd row and column make the stored cloud
    icp_voxel: float = 0.04  # m, voxel of the clouds ICP registers
    node_spacing: float = 0.5  # m of path per pose-graph node
    attempt_period_s: float = 1.0  # s between closure attempts
    min_age: float = 3.0  # m of path: scans at least this far back count as an earlier visit
    # Revisits reuse the earlier visit's nodes (a reduced pose graph): once a closure registered
    # the pose on mapped ground, the pose moves onto the earlier node within reuse_radius
    # instead of a new one, and is held there by the matching on the earlier visit's submaps;
    # without a closure or such a matching for reuse_window metres of path, or with no node near,
    # new nodes follow again. The graph then grows with the area covered, not with the time.
    # (Needs `match`: it holds the pose on a reused node.)
    reuse_nodes: bool = True
    reuse_radius: float = 0.35  # m
    reuse_window: float = 2.0  # m of path
    reuse_new_fraction: float = 0.5  # while tracking, a submap is kept only if this share of
    # its voxels is new (the earlier visit's submaps hold the rest)
    # Scan-to-map matching (the local SLAM, as Cartographer's): every match_distance metres of
    # path, at most once a match_period_s, the scan is registered on what the closed submaps of
    # the last match_window metres of path hold around its view (match_radius about the view
    # centre), and the odometry the submaps and the pose graph are built on is corrected by a
    # Kalman update (docs/slam.md). A T265's heading drift would otherwise bend the submaps, and
    # no closure against them could take it out; no revisit is needed.
    match: bool = True
    match_distance: float = 0.2  # m of path
    match_period_s: float = 1.0  # s
    match_window: float = 12.0  # m of path (6 before: replayed on three recorded full
    # corridors with search_radius 2, map RMSE 2.81 / 8.27 / 2.08 cm against 0.79 / 7.71 / 2.06)
    match_radius: float = 2.0  # m
    match_source_points: int = 800
    match_distances: list[float] = field(default_factory=lambda: [0.1, 0.05])  # m, ICP stages
    match_basin_points: int = 300
    # The matching's height (z) on the recent submaps: off. Those were seen from farther back,
    # where the ground behind each bump is hidden, so their voxel means sit higher than a
    # nearer scan's and the fit lifts the pose by a little every time: replayed with the true
    # poses on the corridor, the map rose 2 cm over 25 m with it (1.45 cm RMSE; 0.35 without).
    # On an earlier visit (tracking) the reference is fixed and the height is used.
    match_z: bool = False
    # The height of the closures and of the matchings on an earlier visit (tracking): on.
    # false leaves it out of every registration (the pose's height is then the odometry's
    # alone): their content too was seen from afar, and on the chimney replay their height
    # lifted the pose by up to 25 mm (docs/slam.md)
    register_z: bool = True
    # the matched odometry's drift per sqrt(metre) of path (the Kalman prior of a matching; the
    # registration's covariance, floored by min_sigma_*, is its measurement noise): a T265's
    # heading walks about 3 mrad/sqrt(m) and its position 5 mm/sqrt(m)
    match_drift_yaw: float = 0.004  # rad / sqrt(m)
    match_drift_xy: float = 0.005  # m / sqrt(m)
    match_drift_z: float = 0.003  # m / sqrt(m)
    # The filter also estimates the odometry's heading drift per metre and takes it out between
    # matchings (as a VIO filter its gyro bias): its prior sigma (0: not estimated) and walk.
    # rad/m: twice the spread our T265 model draws its rate from (replayed on two recorded
    # corridors, that spread left more of the rate in: map 5.1 / 6.2 cm against 4.1 / 5.2)
    match_rate_sigma: float = 0.01
    match_rate_walk: float = 0.0003  # rad/m / sqrt(m)
    # ... and the odometry's scale error (the share of its displacement it adds, 1 % in our T265
    # model): its prior sigma (0: not estimated) and walk
    match_scale_sigma: float = 0.02
    match_scale_walk: float = 0.0001  # 1 / sqrt(m)
    # A matching measures the drift since the content it lands on was made (the submaps of the
    # last metres, seen a metre or more back), not since the last update: the rate's and the
    # scale's errors act over that lever, and the content's own random walk since is noise.
    # False: over the path since the last update (how the rate was learnt before; replayed on
    # three recorded full corridors, map RMSE 8.53 / 11.38 / 4.25 cm against 1.84 / 10.61 /
    # 1.74 with the lever and the scale; docs/slam.md)
    match_lever: bool = True
    match_lever_at: float = 1.0  # where in its submap's path a content point counts as made
    view_distance: float = 1.5  # m, a scan's view centre is this far ahead of its camera
    search_radius: float = 2.0  # m, view centres of an earlier visit within this (1 before:
    # closures were tried only on a near-exact revisit, and a maze's middle, seen again from
    # the next corridor, kept its open-loop drift; replayed on three recorded full corridors,
    # map RMSE 5.44 / 8.53 / 9.50 -> 2.81 / 8.27 / 2.08 cm, docs/slam.md)
    max_view_angle: float = 3.2  # rad, and optical axes within this (default: any; the ground
    # seen from the other side still registers, and the checks below catch what does not)
    visit_scans: int = 10  # scans on either side in time of the nearest one form the visit
    max_source_points: int = 2000  # the newest cloud is subsampled to this for ICP
    normal_neighbours: int = 10  # points in the PCA of a target normal
    icp_distances: list[float] = field(default_factory=lambda: [0.3, 0.15, 0.08, 0.04])  # m,
    # the correspondence distance of each ICP stage
    icp_iterations: int = 6  # Gauss-Newton steps per stage at most
    huber: float = 0.02  # m, residuals beyond this get Huber weights
    min_pairs: int = 200  # fewer point-plane pairs: no closure
    min_inlier_fraction: float = 0.1  # of the source points paired at the end (partial views)
    max_rms: float = 0.02  # m, worse final point-to-plane residual: no closure
    noise_floor: float = 0.003  # m, floor of the residual in the covariance
    point_correlation: float = 20.0  # neighbouring points share errors: inflates the covariance
    # A direction counts only if this share of the pairs face it (docs: along a corridor the
    # Gauss-Newton covariance looks tight while the fit slides); each counted one is at least:
    min_support: float = 0.01
    min_lever: float = 0.2  # m: a pair informs yaw when its normal x lever arm exceeds this
    min_sigma_xy: float = 0.01  # m
    min_sigma_yaw: float = 0.003  # rad
    min_sigma_z: float = 0.005  # m
    # Basin check: the fine ICP stages restarted basin_step off along yaw and the two horizontal
    # axes must come back within basin_tol, or that direction does not count.
    basin_check: bool = True
    basin_points: int = 800  # source points used by the restarts
    basin_step_xy: float = 0.05  # m
    basin_step_yaw: float = 0.02  # rad
    basin_tol_xy: float = 0.015  # m
    basin_tol_yaw: float = 0.005  # rad
    # Odometry drift per sqrt(metre) of path between consecutive nodes (the graph's smoothness).
    drift_xy: float = 0.02  # m / sqrt(m)
    drift_yaw: float = 0.01  # rad / sqrt(m)
    drift_z: float = 0.005  # m / sqrt(m)
    drift_tilt: float = 0.001  # rad / sqrt(m), roll and pitch (held by the IMU; gtsam graph)
    robust_kernel: float = 1.345  # Huber threshold of a closure's whitened error (gtsam graph)
    gate_probability: float = 0.99  # chi-square gate of a closure against the drift between visits
    rebuild_tolerance: float = 0.01  # m, a submap moving more than this is re-fused
    rebuild_lever: float = 3.0  # m (the sensor range): a turn moves a submap's far points by this


@dataclass
class LocalizationConfig:
    source: str = "tracking"  # truth | tracking | vo | vo_fused (thesis Table 6 picks tracking)
    vo: VisualOdometryParams = field(default_factory=VisualOdometryParams)
    fusion: FusionParams = field(default_factory=FusionParams)
    # The SLAM back end (hexdrake.slam): submaps, loop closures, pose graph, re-fusion.
    loop_closure: LoopClosureParams = field(default_factory=LoopClosureParams)
