"""Tilt guard of the path follower (not in the thesis): a dangerous tilt stops the robot, backs it
off along the way it came and refuses its goal until the explorer picks another one.

The map's slope filter keeps the planner off ground steeper than the gait holds; this is the
reflex for what the map has not judged yet (a slope seen late, a slip). When the body's roll or
pitch is past tilt_stop_deg and still rising, the guard takes over the velocity command: it
walks backwards through the trail of positions it recorded on the way (the ground it has just
walked on) for backoff_distance, then holds still and raises `alarm` = [x, y, goal x, goal y]
until the path's goal moves away from the refused one (the explorer blacklists it on the alarm,
or after its no-progress timeout).
"""

from dataclasses import dataclass, field

import numpy as np

from hexdrake.planning.follower import limit_rates, wrap_angle
from hexdrake.planning.params import FollowerParams

WATCHING, BACKING, HOLDING = 0, 1, 2


@dataclass
class TiltGuard:
    """update() at each control step; `override` is the command while it is not WATCHING."""

    params: FollowerParams = field(default_factory=FollowerParams)
    mode: int = WATCHING
    trail: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # recent positions, m
    tilt: float = 0.0  # rad, the last max(|roll|, |pitch|)
    backed: float = 0.0  # m, distance from where the alarm was raised
    alarm: np.ndarray = field(default_factory=lambda: np.zeros(0))  # [] or [x, y, gx, gy]
    events: int = 0  # alarms raised

    def copy(self) -> "TiltGuard":
        out = TiltGuard(**vars(self))
        out.trail = self.trail.copy()
        out.alarm = self.alarm.copy()
        return out

    def update(self, p_W, yaw: float, roll: float, pitch: float, path: np.ndarray, v, w, dt):
        """One control step from the pose (p_W (2,), yaw, roll, pitch), the current path and the
        previous command (v, w). Returns the command (v, w) to send, or None to follow."""
        prm = self.params
        p = np.asarray(p_W, dtype=float).reshape(-1)[:2]
        tilt = max(abs(float(roll)), abs(float(pitch)))
        rising = tilt > self.tilt
        self.tilt = tilt
        goal = np.asarray(path, dtype=float).reshape(-1, 2)[-1] if len(path) else None
        if self.mode == WATCHING:
            self._record(p)
            if prm.tilt_stop_deg > 0 and rising and tilt > np.deg2rad(prm.tilt_stop_deg):
                self.mode, self.backed = BACKING, 0.0
                g = goal if goal is not None else p
                self.alarm = np.array([p[0], p[1], g[0], g[1]])
                self.events += 1
            else:
                return None
        if self.mode == HOLDING and goal is not None and len(self.alarm):
            if np.linalg.norm(goal - self.alarm[2:]) > prm.tilt_refuse_radius:
                self.mode, self.alarm = WATCHING, np.zeros(0)  # a new goal: walk on
                self.trail = p[None, :].copy()
                return None
        if self.mode == BACKING:
            self.backed = float(np.linalg.norm(p - self.alarm[:2]))  # from where it tilted
            while len(self.trail) and np.linalg.norm(self.trail[-1] - p) < prm.beta_reach * 2:
                self.trail = self.trail[:-1]
            if self.backed >= prm.backoff_distance or len(self.trail) == 0:
                self.mode = HOLDING
            else:
                d = self.trail[-1] - p
                rear = yaw + np.pi  # walk backwards: the body's rear faces the trail
                err = float(wrap_angle(np.arctan2(d[1], d[0]) - rear))
                w_cmd = float(np.clip(prm.k_w * err, -prm.w_max, prm.w_max))
                v_cmd = -prm.backoff_speed if abs(err) < np.deg2rad(prm.alpha_t_deg) else 0.0
                return limit_rates(v_cmd, w_cmd, v, w, dt, prm)
        return limit_rates(0.0, 0.0, v, w, dt, prm)  # HOLDING: stand still

    def _record(self, p: np.ndarray) -> None:
        prm = self.params
        if len(self.trail) == 0 or np.linalg.norm(p - self.trail[-1]) >= prm.trail_spacing:
            self.trail = np.vstack([self.trail, p[None, :]])
            keep = int(np.ceil(2 * prm.backoff_distance / prm.trail_spacing)) + 2
            self.trail = self.trail[-keep:]
