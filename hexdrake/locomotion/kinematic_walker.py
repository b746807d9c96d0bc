"""Kinematic walking over a terrain surface: the fast fidelity of the exploration diagram.

The body follows the gait's rate-limited [v_forward, w_yaw] command as a unicycle; its height,
roll and pitch come from a least-squares plane through the terrain under the six footholds
(body `stance_height` above it); the legs are animated by the same tripod gait and leg IK as the
dynamic robot. No contact dynamics: it cannot fall or slip, which is what batch runs want.
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hexdrake.locomotion.gait import GaitState, TripodGait


@dataclass
class WalkerState:
    x: float  # m, world
    y: float  # m, world
    yaw: float  # rad
    gait: GaitState

    SIZE = 3 + GaitState.SIZE

    def to_vector(self) -> np.ndarray:
        return np.concatenate([[self.x, self.y, self.yaw], self.gait.to_vector()])

    @staticmethod
    def from_vector(v: np.ndarray) -> "WalkerState":
        v = np.asarray(v, dtype=float)
        return WalkerState(float(v[0]), float(v[1]), float(v[2]), GaitState.from_vector(v[3:]))


def body_pose_on_terrain(
    x: float,
    y: float,
    yaw: float,
    feet_B_xy: np.ndarray,
    height_at: Callable,
    stance_height: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(R_WB (3, 3), p_WB (3,)) of a body at planar pose (x, y, yaw) standing on the terrain.

    The support plane z = a + b dx + c dy is fitted through the terrain heights under the
    footholds (dx, dy relative to the body centre); the body z axis is the plane normal, its x
    axis the heading projected onto the plane, and the origin is stance_height above the plane.
    """
    c, s = np.cos(yaw), np.sin(yaw)
    R_yaw = np.array([[c, -s], [s, c]])
    d = np.asarray(feet_B_xy, dtype=float) @ R_yaw.T  # footholds relative to the centre, world
    h = np.asarray(height_at(x + d[:, 0], y + d[:, 1]), dtype=float)
    h = np.where(np.isfinite(h), h, np.nanmin(h) if np.isfinite(h).any() else 0.0)
    A = np.column_stack([np.ones(len(d)), d])
    (a, b, cc), *_ = np.linalg.lstsq(A, h, rcond=None)
    z_W = np.array([-b, -cc, 1.0])
    z_W /= np.linalg.norm(z_W)
    heading = np.array([c, s, 0.0])
    x_W = heading - z_W * (heading @ z_W)
    x_W /= np.linalg.norm(x_W)
    y_W = np.cross(z_W, x_W)
    R_WB = np.column_stack([x_W, y_W, z_W])
    return R_WB, np.array([x, y, a + stance_height])


class KinematicWalker:
    """Advances a WalkerState: the gait step, then unicycle integration of its command."""

    def __init__(self, gait: TripodGait, height_at: Callable):
        self.gait = gait
        self.height_at = height_at

    def initial_state(self, x: float, y: float, yaw: float) -> WalkerState:
        return WalkerState(x, y, yaw, self.gait.initial_state())

    def step(self, s: WalkerState, command, dt: float) -> WalkerState:
        g = self.gait.step(s.gait, command, dt)
        v, w = g.command
        # Exact unicycle step under constant (v, w) over dt.
        if abs(w) > 1e-9:
            dx = v / w * (np.sin(s.yaw + w * dt) - np.sin(s.yaw))
            dy = -v / w * (np.cos(s.yaw + w * dt) - np.cos(s.yaw))
        else:
            dx, dy = v * dt * np.cos(s.yaw), v * dt * np.sin(s.yaw)
        yaw = float(np.arctan2(np.sin(s.yaw + w * dt), np.cos(s.yaw + w * dt)))
        return WalkerState(s.x + dx, s.y + dy, yaw, g)

    def body_pose(self, s: WalkerState) -> tuple[np.ndarray, np.ndarray]:
        return body_pose_on_terrain(
            s.x,
            s.y,
            s.yaw,
            self.gait.neutral_B[:, :2],
            self.height_at,
            self.gait.params.stance_height,
        )

    def joint_positions(self, s: WalkerState) -> np.ndarray:
        return self.gait.joint_targets(s.gait)
