"""The tracked robot (issue 12, thesis 5.6): its dimensions, the skid-steer drive and the
kinematic fidelity's motion over the terrain (numpy only).

A track of the real robot is modelled as `wheels_per_side` wheels on each side (drake 1.51 has
no contact surface velocities). The drive turns the same `velocity_command` [v, w] of the path
follower into left / right track speeds (`track_speeds`), and each wheel's angular speed is its
track's speed over the wheel radius (`wheel_speeds`). A track at its top speed scales both down
together, so the commanded curvature w / v is kept.

Frame B of the robot: x forward, z up, origin on the axle line of the wheels, halfway between
the tracks and between the first and last wheel.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from hexdrake.localization.lidar import LidarParams
from hexdrake.localization.lidar_odometry import LidarOdometryParams
from hexdrake.localization.tracked_fusion import TrackOdometryParams


@dataclass
class TrackedParams:
    """A small SubT-class tracked robot (issue 12): 0.85 x 0.60 m, 30 kg, five road wheels a
    side. The mount of the rotating LMS151 sits on top, ahead of the centre."""

    length: float = 0.85  # m, overall, front to back of the tracks
    width: float = 0.60  # m, overall, outer edge to outer edge of the tracks
    height: float = 0.45  # m, ground to the top of the LIDAR mount
    mass: float = 30.0  # kg, with batteries and sensors
    track_width: float = 0.12  # m, one track's belt
    wheels_per_side: int = 5  # road wheels modelling one track
    wheel_radius: float = 0.09  # m
    # The first and last road wheels (the idlers) sit this much higher than the others, as a
    # track's ends rise to its sprocket and idler: on flat ground the middle wheels carry the
    # robot, so the track's ground contact is shorter than the robot and a turn in place
    # skids less (with all five wheels down, contact 0.67 m over a 0.48 m gauge, the dynamic
    # robot stalled turning on the mine's floor); on a step or a slope's foot the idler
    # meets it first. The dynamic model only: the kinematic one rests on all wheels.
    idler_lift: float = 0.02  # m
    # The hull's belly above flat ground (its 0.18 m box centred this far above the axles):
    # 5 cm high-centred the dynamic robot on the small mine's 5 cm rails (it stood, wheels
    # spinning, for the last 70 s of the run). The dynamic model only.
    ground_clearance: float = 0.09  # m
    max_track_speed: float = 1.0  # m/s, one track's top speed
    cruise_speed: float = 0.5  # m/s, the path follower's v_max unless the scenario sets it
    cruise_turn_rate: float = 0.8  # rad/s, the path follower's w_max unless set
    backoff_speed: float = 0.15  # m/s, the follower's reversing speed unless set
    turn_stall_s: float = 3.0  # s, the follower's turn_stall_s unless set (a stalled turn)
    follow_lookahead: float = 0.3  # m, the follower's lookahead unless set (two path cells)
    observe_radius: float = 1.5  # m, the planner's observe_radius unless set (view points)
    footprint_margin: float = 0.05  # m, added to the half-width when growing obstacles
    map_resolution: float = 0.15  # m, the tracked robot's map cells (thesis Fig. 37)
    # What the dynamic robot climbs (tests/test_tracked.py): the map's g_max and slope limit
    # unless the scenario sets mapping.max_step / mapping.max_slope_deg.
    max_step: float = 0.10  # m (it climbs 0.20 m onto a flat step from 0.3 m/s, 0.25 stops it:
    # the map's g_max keeps half of it for rough edges, a slow approach, a step taken askew)
    max_slope_deg: float = 30.0  # deg
    # The contact simulation's step (simulation.time_step unless the scenario sets it): the
    # step its dynamic tests climb and drive at. The station alone, 12 s of driving and turning
    # in the small mine: 2 ms 0.72, 4 ms 1.26, 8 ms 2.42 times real time, the same path within
    # 2 cm (docs/tracked.md).
    time_step: float = 0.008  # s
    # The orientation EKF's prior 1-sigma of the gyro bias (localization.fusion.gyro_bias_sigma
    # unless the scenario sets it): this, or sensors.imu.gyro_bias_initial if larger. The IMU
    # model's default has no turn-on bias and a bias walk of 1e-6 rad/s^2/sqrt(Hz) (a few
    # 1e-5 rad/s over a mission); the fusion's general prior (2e-3) let the dynamic mine's
    # filter take 1e-4 rad/s of pitch rate "bias" from the jolts within 20 s, and the tilt and
    # the height drifted with it (docs/tracked.md)
    gyro_bias_sigma: float = 1e-4  # rad/s
    # The tilt one gravity correction sees (localization.fusion.gravity_sigma unless the
    # scenario sets it): its odometry.gravity_average corrects by the mean of the samples since
    # the last correction (about ten at 20 Hz), whose white jolts are about sqrt(10) smaller
    # than one sample's, so it is weighed more than the fusion's general 0.05 rad; 0.025 by
    # measurement (the dynamic full mine: 4.12 cm, 6.66 with one sample at 0.05 and 7.07 with
    # the mean at 0.05; docs/tracked.md)
    gravity_sigma: float = 0.025  # rad
    # Roofs (issue 12): mapping.min_clearance = height + clearance_margin and
    # mapping.max_height_above_robot unless the scenario sets them
    clearance_margin: float = 0.05  # m
    max_height_above_robot: float = 1.5  # m above the base frame origin: higher points ignored
    floor_cut_slope: float = 0.05  # the map's floor cut rises 5 cm per m from the robot
    lidar_mount: list[float] = field(default_factory=lambda: [0.25, 0.0, 0.30])  # m, in B
    lidar: LidarParams = field(default_factory=LidarParams)
    odometry: TrackOdometryParams = field(default_factory=TrackOdometryParams)  # the tracks'
    lidar_odometry: LidarOdometryParams = field(default_factory=LidarOdometryParams)  # KISS-ICP

    @property
    def gauge(self) -> float:
        """m, distance between the two tracks' centre lines."""
        return self.width - self.track_width

    def footprint_radius(self) -> float:
        """m, the radius obstacles are grown by for planning: half-width plus margin."""
        return self.width / 2 + self.footprint_margin

    def turning_radius(self) -> float:
        """m, the circumscribed circle (half-diagonal) a turn in place sweeps."""
        return math.hypot(self.length / 2, self.width / 2)

    def wheel_x(self) -> np.ndarray:
        """(wheels_per_side,) x in B of the road wheels, first and last at the track's ends."""
        reach = self.length / 2 - self.wheel_radius
        return np.linspace(reach, -reach, self.wheels_per_side)

    def contact_points_B(self) -> np.ndarray:
        """(2 wheels_per_side, 2) (x, y) in B of the wheels' ground contacts, left then right."""
        x = self.wheel_x()
        y = np.full_like(x, self.gauge / 2)
        return np.vstack([np.c_[x, y], np.c_[x, -y]])

    def validate(self) -> None:
        positive = ("length", "width", "height", "mass", "track_width", "wheel_radius")
        positive += ("max_track_speed", "map_resolution", "cruise_speed", "cruise_turn_rate")
        positive += ("backoff_speed",)
        positive += ("max_step", "max_slope_deg", "max_height_above_robot", "time_step")
        positive += ("gyro_bias_sigma", "gravity_sigma")
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if not (math.isfinite(self.ground_clearance) and 0.0 < self.ground_clearance):
            raise ValueError(f"ground_clearance must be > 0, got {self.ground_clearance!r}")
        if not (math.isfinite(self.idler_lift) and 0.0 <= self.idler_lift < self.wheel_radius):
            raise ValueError(
                f"idler_lift must be >= 0 and below wheel_radius, got {self.idler_lift!r}"
            )
        if not (isinstance(self.wheels_per_side, int) and self.wheels_per_side >= 2):
            raise ValueError(f"wheels_per_side must be an integer >= 2, got {self.wheels_per_side}")
        if not (0 < self.track_width < self.width / 2):
            raise ValueError(
                f"track_width must lie in (0, width / 2 = {self.width / 2}), got {self.track_width}"
            )
        if not (0 < 2 * self.wheel_radius < self.length):
            raise ValueError(f"wheel_radius {self.wheel_radius} does not fit length {self.length}")
        for name in ("follow_lookahead", "observe_radius"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"robot.tracked.{name} must be a finite number >= 0 m, got {v!r}")
        if not (math.isfinite(self.clearance_margin) and self.clearance_margin >= 0):
            raise ValueError(f"clearance_margin must be >= 0, got {self.clearance_margin}")
        if not (math.isfinite(self.footprint_margin) and self.footprint_margin >= 0):
            raise ValueError(f"footprint_margin must be >= 0, got {self.footprint_margin}")
        m = self.lidar_mount
        if len(m) != 3 or not all(math.isfinite(v) for v in m):
            raise ValueError(f"lidar_mount must be three finite numbers [x, y, z] m, got {m}")
        self.lidar.validate()
        self.odometry.validate()
        self.lidar_odometry.validate()


def track_speeds(cmd, p: TrackedParams) -> tuple[float, float]:
    """[v, w] -> (left, right) track speeds in m/s, both scaled down together so neither exceeds
    max_track_speed (the curvature w / v is kept). A non-finite command stops the robot."""
    v, w = (float(c) for c in np.asarray(cmd, dtype=float).reshape(2))
    if not (math.isfinite(v) and math.isfinite(w)):
        return 0.0, 0.0
    half = p.gauge / 2
    left, right = v - w * half, v + w * half
    top = max(abs(left), abs(right))
    if top > p.max_track_speed:
        s = p.max_track_speed / top
        left, right = left * s, right * s
    return left, right


def body_twist(left: float, right: float, p: TrackedParams) -> tuple[float, float]:
    """(left, right) track speeds -> the body's [v, w] without slip (the track odometry)."""
    return 0.5 * (left + right), (right - left) / p.gauge


def wheel_speeds(cmd, p: TrackedParams) -> np.ndarray:
    """(2 wheels_per_side,) wheel angular speeds in rad/s, left wheels then right (the wheel-speed
    controller's targets; a positive speed drives the robot forward)."""
    left, right = track_speeds(cmd, p)
    n = p.wheels_per_side
    return np.repeat((left, right), n) / p.wheel_radius


@dataclass
class TrackedState:
    x: float
    y: float
    yaw: float

    def to_vector(self) -> np.ndarray:
        return np.array([self.x, self.y, self.yaw])

    @classmethod
    def from_vector(cls, v) -> "TrackedState":
        return cls(float(v[0]), float(v[1]), float(v[2]))


class KinematicTracked:
    """The kinematic fidelity: the body moves by the commanded (speed-limited) twist, and sits
    on the terrain under its wheels: a plane through the wheels' ground heights, lifted so no
    wheel sinks into the ground (a track rides on the highest points under it)."""

    def __init__(self, params: TrackedParams, height_at):
        self.params = params
        self.height_at = height_at
        self._contacts = params.contact_points_B()

    def step(self, s: TrackedState, cmd, dt: float) -> TrackedState:
        v, w = body_twist(*track_speeds(cmd, self.params), self.params)
        yaw_mid = s.yaw + 0.5 * w * dt  # midpoint rule: exact for a straight or in-place move
        return TrackedState(
            s.x + v * dt * math.cos(yaw_mid),
            s.y + v * dt * math.sin(yaw_mid),
            math.atan2(math.sin(s.yaw + w * dt), math.cos(s.yaw + w * dt)),
        )

    def body_pose(self, s: TrackedState) -> tuple[np.ndarray, np.ndarray]:
        """(R_WB 3x3, p_WB) of the body on the terrain under state s."""
        c, sn = math.cos(s.yaw), math.sin(s.yaw)
        R_yaw = np.array([[c, -sn], [sn, c]])
        xy = self._contacts @ R_yaw.T + [s.x, s.y]
        z = np.asarray(self.height_at(xy[:, 0], xy[:, 1]), dtype=float)
        z = np.where(np.isfinite(z), z, np.nanmin(z) if np.any(np.isfinite(z)) else 0.0)
        # ground plane z = a + b dx + c dy through the contacts, lifted above all of them
        A = np.c_[np.ones(len(xy)), xy[:, 0] - s.x, xy[:, 1] - s.y]
        coef, *_ = np.linalg.lstsq(A, z, rcond=None)
        coef[0] += float(np.max(z - A @ coef))
        n = np.array([-coef[1], -coef[2], 1.0])
        z_B = n / np.linalg.norm(n)
        x_h = np.array([c, sn, 0.0])
        x_B = x_h - z_B * (x_h @ z_B)
        x_B /= np.linalg.norm(x_B)
        R = np.column_stack([x_B, np.cross(z_B, x_B), z_B])
        p = np.array([s.x, s.y, coef[0]]) + z_B * self.params.wheel_radius
        return R, p


def track_odometry(wheel_omega, p: TrackedParams) -> tuple[float, float]:
    """(2 wheels_per_side,) measured wheel speeds, left then right, rad/s -> the body's [v, w]
    by the no-slip rule (what the tracks' odometry reports; a skidding turn makes it drift)."""
    w = np.asarray(wheel_omega, dtype=float).reshape(2, p.wheels_per_side)
    left, right = (float(x) for x in w.mean(axis=1) * p.wheel_radius)
    return body_twist(left, right, p)
