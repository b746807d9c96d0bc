"""Path following by two proportional laws (thesis 4.4).

Waypoints are popped in order: one is done when the robot is within beta_reach of it, or when
the robot has passed it along the path (it is behind the robot). The angular velocity is
proportional to the heading error (towards that waypoint, or with a lookahead the first one
that far from the robot); the forward velocity is zero while that error exceeds
alpha_t, else proportional to the distance still to go along the path. Velocity and
acceleration limits apply, and the speed drops near obstacles (distance cost under the robot).
"""

from dataclasses import dataclass, field

import numpy as np

from hexdrake.planning.params import FollowerParams


def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def advance_index(path: np.ndarray, index: int, p_W: np.ndarray, beta_reach: float) -> int:
    """First waypoint index at or after `index` that is neither reached nor behind the robot.

    Waypoint k is behind the robot when the robot lies past the line through it perpendicular
    to the next path segment (it skipped it, e.g. after a late pose update, 4.4). The last
    waypoint is done only when it is reached.
    """
    k = int(index)
    n = len(path)
    while k < n:
        d = path[k] - p_W
        if d @ d < beta_reach * beta_reach:
            k += 1
            continue
        if k < n - 1 and (p_W - path[k]) @ (path[k + 1] - path[k]) > 0.0:
            k += 1
            continue
        break
    return k


def carrot(path: np.ndarray, k: int, p_W: np.ndarray, lookahead: float) -> int:
    """Index of the waypoint steered towards: the first from k on at least `lookahead` from
    the robot (the last one if none is); k itself with lookahead 0 (thesis 4.4)."""
    j = int(k)
    if lookahead > 0.0:
        d2 = np.sum((path[j:] - p_W) ** 2, axis=1)
        far = np.flatnonzero(d2 >= lookahead * lookahead)
        j = j + int(far[0]) if far.size else len(path) - 1
    return j


def p_law(
    target_W: np.ndarray, p_W: np.ndarray, yaw: float, dist_to_go: float, params: FollowerParams
) -> tuple[float, float]:
    """The two proportional laws of 4.4 without limits on acceleration: (v, w)."""
    d = target_W - p_W
    err = float(wrap_angle(np.arctan2(d[1], d[0]) - yaw))
    w = float(np.clip(params.k_w * err, -params.w_max, params.w_max))
    if abs(err) > np.deg2rad(params.alpha_t_deg):
        return 0.0, w
    return float(min(params.v_max, params.k_v * dist_to_go)), w


def limit_rates(
    v: float, w: float, v_prev: float, w_prev: float, dt: float, params: FollowerParams
) -> tuple[float, float]:
    """Clip a command to the acceleration limits around the previous command."""
    dv = params.a_max * dt
    dw = params.dw_max * dt
    return (
        float(np.clip(v, v_prev - dv, v_prev + dv)),
        float(np.clip(w, w_prev - dw, w_prev + dw)),
    )


def speed_factor(cost: float, params: FollowerParams) -> float:
    """Speed scale from the distance cost of the cell under the robot (1 far from obstacles)."""
    if not np.isfinite(cost) or params.slow_cost_ref <= 0:
        return params.slow_min if params.slow_gain > 0 else 1.0
    return float(max(params.slow_min, 1.0 - params.slow_gain * cost / params.slow_cost_ref))


@dataclass
class PathFollower:
    """Stateful follower: set_path, then update at each control period."""

    params: FollowerParams = field(default_factory=FollowerParams)
    path: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    index: int = 0
    v: float = 0.0
    w: float = 0.0
    backed: float = 0.0  # m backed off for the turn now wanted (turn_radius)
    cramped_turns: int = 0  # turns in place made with the circle not free (after turn_backoff)
    stall_s: float = 0.0  # s asked to move with the pose within turn_stall_rad / _m of stall_*
    stall_yaw: float = float("nan")
    stall_xy: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    unstick: float = 0.0  # m still to back off for a stalled turn
    stalled_turns: int = 0  # stalled turns backed off from (turn_stall_s)

    def set_path(self, path_W) -> bool:
        """Take a path; a different path restarts waypoint popping. Returns True if new."""
        path = np.asarray(path_W, dtype=float).reshape(-1, 2)
        if path.shape == self.path.shape and np.array_equal(path, self.path):
            return False
        if not np.all(np.isfinite(path)):
            raise ValueError("path must be a (K, 2) array of finite world points")
        if (
            len(path) == 0
            or len(self.path) == 0
            or np.linalg.norm(path[-1] - self.path[-1]) > (1e-6)
        ):
            self.reset_stall()  # a new goal; a replan to the same one (an escape's step, a
            # path made infeasible) keeps the clock, and a back-off under way goes on
        self.path = path.copy()
        self.index = 0
        self.backed = 0.0
        return True

    @property
    def done(self) -> bool:
        return self.index >= len(self.path)

    def update(self, p_W, yaw: float, dt: float | None = None, cost: float = 0.0,
               turn_free: bool = True, back_free: bool = True):  # fmt: skip
        """One control step from the robot pose (x, y, yaw): returns the command (v, w).
        turn_free: the circle of turn_radius around the robot holds no obstacle (a turn in
        place is allowed); else a wanted turn in place first backs the robot off, while
        back_free (the ground just behind it is known and traversable)."""
        dt = self.params.period_s if dt is None else dt
        v0, w0 = self.v, self.w
        prm = self.params
        if self.unstick > 0.0:  # backing off a stalled turn
            if back_free and self.index < len(self.path):
                self.v, self.w = limit_rates(-prm.backoff_speed, 0.0, v0, w0, dt, prm)
                self.unstick -= abs(self.v) * dt
                return self.v, self.w
            self.unstick = 0.0
        self.v, self.w, self.index = follow_step(
            self.path, self.index, p_W, yaw, self.v, self.w, dt, self.params, cost
        )
        turning = self.index < len(self.path) and self.v <= 0.0 and abs(self.w) > 0.0
        moving = self.index < len(self.path) and (self.v > 0.0 or abs(self.w) > 0.0)
        if prm.turn_radius > 0 and turning and not turn_free:
            if self.backed < prm.turn_backoff and back_free:
                self.v, self.w = limit_rates(-prm.backoff_speed, 0.0, v0, w0, dt, prm)
                self.backed += abs(self.v) * dt
                self.reset_stall()  # backing off for room: not a stalled turn
                return self.v, self.w
            if self.backed < prm.turn_backoff + 1.0:
                self.cramped_turns += 1
                self.backed = prm.turn_backoff + 1.0  # counted once per turn
        elif not turning:
            self.backed = 0.0
        self._watch_stall(moving, p_W, yaw, dt, back_free)
        return self.v, self.w

    def reset_stall(self, unstick: bool = False) -> None:
        """Forget the stalled-turn clock (and, with unstick, a back-off under way): the robot
        did not turn in place by its own command (backing for room, the tilt guard's hold)."""
        self.stall_s, self.stall_yaw = 0.0, float("nan")
        if unstick:
            self.unstick = 0.0

    def _watch_stall(self, moving: bool, p_W, yaw: float, dt: float, back_free: bool) -> None:
        """Counts the time a command to move (turn or drive) leaves the robot where it is (yaw
        within turn_stall_rad, centre within turn_stall_m); past turn_stall_s the next updates
        back off turn_stall_backoff (where the ground behind is free)."""
        prm = self.params
        if prm.turn_stall_s <= 0.0 or not moving:
            self.stall_s, self.stall_yaw = 0.0, float("nan")
            return
        p = np.asarray(p_W, dtype=float).reshape(-1)[:2]
        if (
            not np.isfinite(self.stall_yaw)
            or abs(wrap_angle(yaw - self.stall_yaw)) > prm.turn_stall_rad
            or not np.linalg.norm(p - self.stall_xy) <= prm.turn_stall_m
        ):
            self.stall_s, self.stall_yaw, self.stall_xy = 0.0, float(yaw), p.copy()
            return
        self.stall_s += dt
        if self.stall_s >= prm.turn_stall_s and back_free:
            self.stalled_turns += 1
            self.unstick = prm.turn_stall_backoff
            self.stall_s, self.stall_yaw = 0.0, float("nan")


def follow_step(
    path: np.ndarray,
    index: int,
    p_W,
    yaw: float,
    v_prev: float,
    w_prev: float,
    dt: float,
    params: FollowerParams,
    cost: float = 0.0,
) -> tuple[float, float, int]:
    """Pure step of the follower: (v, w, new index) from the path and the pose."""
    p = np.asarray(p_W, dtype=float).reshape(-1)[:2]
    k = advance_index(path, index, p, params.beta_reach)
    if k >= len(path):
        v, w = 0.0, 0.0  # no waypoints left: stop (4.4)
    else:
        rest = (
            np.sum(np.linalg.norm(np.diff(path[k:], axis=0), axis=1)) if k < len(path) - 1 else 0.0
        )
        dist_to_go = float(np.linalg.norm(path[k] - p) + rest)
        v, w = p_law(path[carrot(path, k, p, params.lookahead)], p, yaw, dist_to_go, params)
        v = min(v, params.v_max * speed_factor(cost, params))
    v, w = limit_rates(v, w, v_prev, w_prev, dt, params)
    return max(0.0, v), w, k
