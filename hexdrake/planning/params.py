"""Parameters of goal selection, A* planning and path following (thesis 4.1, 4.3.5, 4.4)."""

from dataclasses import dataclass, field


@dataclass
class PlannerParams:
    max_expansions: int = 20000  # a_max of 4.3.5: more expansions -> unreachable
    n_candidates: int = 5  # waypoints costed by A* after the Euclidean presort (4.1)
    smoothing_window: int = 9  # cells, sliding-average window of 4.3.5 (shrunk until valid)
    replan_period_s: float = 8.0  # s, periodic replanning (4.1)
    map_period_s: float = 0.2  # s, map update / feasibility check rate (5 Hz, 4.1)
    blacklist_expiry_s: float = 60.0  # s, how long a failed waypoint stays out of selection
    progress_timeout_s: float = 30.0  # s, no progress towards the goal for this long -> blacklist
    # The values below are not in the thesis; they make the 4.1 policy robust (docs/planning.md).
    progress_min: float = 0.1  # m, getting this much closer to the goal counts as progress
    blacklist_radius: float = 0.3  # m, a waypoint within this of a failed one is the same one
    max_failures: int = 3  # failures of one waypoint after which it is blacklisted for good
    max_goal_attempts: int = 20  # A* runs at most per goal selection (unreachable ones included)
    goal_reached_radius: float = 0.1  # m, robot this close to the goal -> select the next goal
    goal_gone_radius: float = 0.3  # m, goal with no current waypoint this close -> reselect
    clear_radius: float = 0.3  # m, radius of the cells cleared under the robot (4.3.6)
    escape_min_m: float = 0.1  # m, the safe position walked back to is at least this far
    escape_max_m: float = 1.0  # m, and at most this far (else clearing)
    done_confirm_s: float = 2.0  # s, no reachable waypoint for this long -> exploration done
    # A waypoint beyond the map window is planned to a relay this far inside the window's
    # border at least, and replanned once the robot is within relay_replan_m of the relay
    # (hexdrake.planning.goals).
    relay_margin_m: float = 1.0  # m
    relay_replan_m: float = 1.0  # m
    # A frontier waypoint inside the window that A* cannot reach (in a grown margin, or a pocket
    # behind one) is planned, like one beyond the window, to the known enterable cell nearest to
    # it, if that is within observe_radius of it: the sensor sees the pocket from there, and
    # once the robot is there (goal_reached_radius) a waypoint still unreachable is kept out (a
    # dead end, blacklisted once as a relay's). 0: off (the thesis: it is skipped; the
    # hexapod's default); the tracked robot's 1.5 m.
    observe_radius: float = 0.0  # m
    # Exploration bounds, [[x, y], ...] world metres (three or more vertices; not in the thesis):
    # cells outside are untraversable and never goals. Empty: the terrain's extent.
    bounds: list[list[float]] = field(default_factory=list)

    def validate(self) -> "PlannerParams":
        """Raise ValueError naming the first field out of its range; returns self."""
        _positive(self, "max_expansions", "n_candidates", "smoothing_window", "max_goal_attempts")
        _positive(self, "replan_period_s", "map_period_s", "max_failures")
        _non_negative(self, "blacklist_expiry_s", "progress_timeout_s", "progress_min")
        _non_negative(self, "blacklist_radius", "goal_reached_radius", "goal_gone_radius")
        _non_negative(self, "clear_radius", "done_confirm_s", "escape_max_m")
        _non_negative(self, "relay_margin_m", "relay_replan_m", "observe_radius")
        _finite(self, "observe_radius")
        _positive(self, "escape_min_m")
        if self.bounds:
            from hexdrake.mapping.bounds import as_polygon

            as_polygon(self.bounds, "planning.bounds")
        return self


@dataclass
class FollowerParams:
    period_s: float = 0.05  # s, 20 Hz control
    alpha_t_deg: float = 15.0  # heading error above which forward speed is zero (4.4)
    beta_reach: float = 0.02  # m, waypoint reached radius (4.4)
    # m, steer towards the first waypoint at least this far from the robot (not in the thesis:
    # a carrot on the path). 0: the next waypoint, as in 4.4 (the hexapod). A robot that slides
    # a few cm when it turns (the tracked one, dynamic) otherwise stops to turn in place
    # towards a waypoint 3 cm off its side, slides again and turns back (docs/tracked.md).
    lookahead: float = 0.0
    k_w: float = 1.0  # 1/s, angular P gain
    k_v: float = 1.0  # 1/s, forward P gain
    v_max: float = 0.1  # m/s (teleoperated speed of the PhantomX, 5.3)
    w_max: float = 0.4  # rad/s
    a_max: float = 0.2  # m/s^2, forward acceleration limit
    dw_max: float = 1.0  # rad/s^2, angular acceleration limit
    # Slowing down near obstacles: v is scaled by 1 - slow_gain * cost / slow_cost_ref
    # (never below slow_min) with the distance cost of the cell under the robot.
    slow_gain: float = 0.5  # 0 disables the slow-down
    slow_cost_ref: float = 0.7  # d_obs of Fig. 15, the largest distance cost
    slow_min: float = 0.3  # smallest speed factor
    # Tilt guard (not in the thesis; hexdrake/planning/tilt_guard.py): roll or pitch past
    # tilt_stop_deg and rising stops the robot, backs it off along its trail and refuses the
    # goal. Blocks tilt the walking robot by up to 22 deg; it falls past 45 (docs/robot.md).
    tilt_stop_deg: float = 25.0  # deg, 0 turns the guard off
    backoff_distance: float = 0.3  # m, backed off along the trail
    backoff_speed: float = 0.05  # m/s
    trail_spacing: float = 0.05  # m, between the recorded trail points
    tilt_refuse_radius: float = 0.3  # m, a goal this close to the refused one stays refused
    # Turning in place (issue 12): a robot whose turn sweeps a circle wider than its footprint
    # (the tracked robot: its half-diagonal, 0.52 m) turns in place only where no untraversable
    # cell lies within turn_radius; elsewhere it backs straight off (backoff_speed, at most
    # turn_backoff m per turn) until the circle is free, then turns (past that: it turns
    # anyway, counted). 0: turns anywhere (the hexapod).
    turn_radius: float = 0.0  # m
    turn_backoff: float = 0.4  # m
    # A stalled command (not in the thesis): asked to move (a turn, an arc, a drive) while
    # the yaw moves less than turn_stall_rad and the centre less than turn_stall_m for
    # turn_stall_s, the robot backs straight off turn_stall_backoff m (backoff_speed, where the
    # ground behind is free) and tries again: a track wedged on a rail or a rock edge (a slow
    # arc wedges like a turn in place: one track runs backwards). 0: off (the hexapod's
    # default; the tracked robot's 3 s).
    turn_stall_s: float = 0.0  # s
    turn_stall_rad: float = 0.05  # rad
    turn_stall_m: float = 0.05  # m
    turn_stall_backoff: float = 0.25  # m

    def validate(self) -> "FollowerParams":
        """Raise ValueError naming the first field out of its range; returns self."""
        _positive(self, "period_s", "beta_reach", "v_max", "w_max", "a_max", "dw_max")
        _non_negative(self, "alpha_t_deg", "k_w", "k_v", "slow_gain", "slow_cost_ref", "slow_min")
        _non_negative(self, "tilt_stop_deg", "backoff_distance", "tilt_refuse_radius")
        _non_negative(
            self, "turn_radius", "turn_backoff", "turn_stall_s", "turn_stall_rad", "turn_stall_m"
        )
        _non_negative(self, "turn_stall_backoff", "lookahead")
        _finite(self, "lookahead")
        _positive(self, "backoff_speed", "trail_spacing")
        return self


def _positive(params, *names: str) -> None:
    for name in names:
        value = getattr(params, name)
        if not value > 0:
            raise ValueError(f"{type(params).__name__}.{name} must be > 0, got {value!r}")


def _non_negative(params, *names: str) -> None:
    for name in names:
        value = getattr(params, name)
        if not value >= 0:
            raise ValueError(f"{type(params).__name__}.{name} must be >= 0, got {value!r}")


def _finite(params, *names: str) -> None:
    for name in names:
        value = getattr(params, name)
        if not (isinstance(value, int | float) and value == value and abs(value) != float("inf")):
            raise ValueError(f"{type(params).__name__}.{name} must be finite, got {value!r}")
