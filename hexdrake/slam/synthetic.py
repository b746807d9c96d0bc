"""A synthetic world for the SLAM back end's benchmark and tests: a loop corridor around an
island (10 x 6 m, 2 m wide, 30 cm walls, boxes along it) as surface samples, a robot driving
laps of its centreline at the thesis's 0.1 m/s, a drifting odometry (scale error and a heading
random walk, like the tracking camera's ~1 % of distance), and depth clouds seen from the true
poses through the hexapod's camera mount (frustum and range, no occlusion).
"""

from dataclasses import dataclass

import numpy as np

# the RGB-D camera on the body: optical axis along body +x, pitched 30 deg down, 0.35 m up
X_BC = np.array(
    [[0.0, -0.5, 0.866, 0.08], [-1.0, 0.0, 0.0, 0.0], [0.0, -0.866, -0.5, 0.1], [0, 0, 0, 1.0]]
)


def _plane(origin, u, v, lu, lv, step):
    a = np.arange(0.0, lu, step)
    b = np.arange(0.0, lv, step)
    A, B = np.meshgrid(a, b, indexing="ij")
    return np.asarray(origin) + A.reshape(-1, 1) * np.asarray(u) + B.reshape(-1, 1) * np.asarray(v)


def _box(x, y, sx, sy, h, step):
    ex, ey, ez = np.eye(3)
    return np.vstack([
        _plane([x, y, 0], ex, ez, sx, h, step), _plane([x, y + sy, 0], ex, ez, sx, h, step),
        _plane([x, y, 0], ey, ez, sy, h, step), _plane([x + sx, y, 0], ey, ez, sy, h, step),
        _plane([x, y, h], ex, ey, sx, sy, step),
    ])  # fmt: skip


def loop_world(step: float = 0.03, seed: int = 0) -> np.ndarray:
    """(N, 3) surface samples of the loop corridor: floor, outer and island walls, boxes."""
    rng = np.random.default_rng(seed)
    ex, ey, ez = np.eye(3)
    floor = _plane([0, 0, 0], ex, ey, 10.0, 6.0, step)
    island = (floor[:, 0] > 2) & (floor[:, 0] < 8) & (floor[:, 1] > 2) & (floor[:, 1] < 4)
    parts = [floor[~island]]
    h = 0.3
    for o, u, length in (
        ([0, 0, 0], ex, 10.0), ([0, 6, 0], ex, 10.0), ([0, 0, 0], ey, 6.0), ([10, 0, 0], ey, 6.0),
        ([2, 2, 0], ex, 6.0), ([2, 4, 0], ex, 6.0), ([2, 2, 0], ey, 2.0), ([8, 2, 0], ey, 2.0),
    ):  # fmt: skip
        parts.append(_plane(o, u, ez, length, h, step))
    # boxes against the walls, so the corridor's axis is pinned too
    for x, y in ((3.0, 0.0), (6.5, 0.0), (9.6, 2.5), (5.0, 5.6), (0.0, 3.0), (1.5, 5.6)):
        sx, sy = rng.uniform(0.25, 0.45, 2)
        parts.append(_box(x, y, sx, sy, rng.uniform(0.12, 0.25), step))
    return np.vstack(parts)


@dataclass
class Drive:
    t: np.ndarray  # (K,) s
    truth: np.ndarray  # (K, 4, 4) body poses
    odom: np.ndarray  # (K, 4, 4) the drifting odometry's
    path_m: float


def _pose(x, y, yaw, z=0.25):
    c, s = np.cos(yaw), np.sin(yaw)
    X = np.eye(4)
    X[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    X[:3, 3] = [x, y, z]
    return X


def loop_drive(
    duration_s: float,
    rate_hz: float = 5.0,
    speed: float = 0.1,
    turn_rate: float = 0.3,
    scale_error: float = 0.01,
    heading_walk: float = 0.003,
    seed: int = 0,
) -> Drive:
    """Laps of the corridor's centreline (1,1)-(9,1)-(9,5)-(1,5), turning in place at corners,
    sampled at rate_hz, with odometry = the true motion scaled by (1 + scale_error) in the body
    frame plus a heading random walk of heading_walk rad per sqrt(m)."""
    rng = np.random.default_rng(seed)
    corners = np.array([[1.0, 1.0], [9.0, 1.0], [9.0, 5.0], [1.0, 5.0]])
    dt = 1.0 / rate_hz
    n = int(duration_s * rate_hz) + 1
    truth = np.empty((n, 4, 4))
    x, y = corners[0]
    yaw = 0.0
    leg, mode = 0, "drive"
    for k in range(n):
        truth[k] = _pose(x, y, yaw)
        goal = corners[(leg + 1) % 4]
        if mode == "drive":
            d = goal - [x, y]
            dist = float(np.linalg.norm(d))
            step = min(speed * dt, dist)
            x, y = np.array([x, y]) + step * d / max(dist, 1e-9)
            if dist - step < 1e-9:
                mode = "turn"
                leg = (leg + 1) % 4
                target = yaw + np.pi / 2
        else:
            dyaw = min(turn_rate * dt, target - yaw)
            yaw += dyaw
            if target - yaw < 1e-9:
                yaw = target
                mode = "drive"
    odom = np.empty_like(truth)
    odom[0] = truth[0]
    path = 0.0
    for k in range(1, n):
        rel = np.linalg.solve(truth[k - 1], truth[k])
        ds = float(np.linalg.norm(rel[:2, 3]))
        path += ds
        rel[:3, 3] *= 1.0 + scale_error
        dyaw = heading_walk * np.sqrt(ds) * rng.normal() if ds > 0 else 0.0
        odom[k] = odom[k - 1] @ rel @ _pose(0.0, 0.0, dyaw, 0.0)
    return Drive(np.arange(n) * dt, truth, odom, path)


def camera_cloud(world: np.ndarray, X_WB: np.ndarray, max_range: float = 3.0,
                 noise: float = 0.002, rng=None) -> np.ndarray:  # fmt: skip
    """(M, 3) the world points in the camera frame that a 87 x 58 deg camera at X_WB X_BC sees
    within max_range (no occlusion), with Gaussian noise."""
    X_WC = X_WB @ X_BC
    p_C = (world - X_WC[:3, 3]) @ X_WC[:3, :3]
    z = p_C[:, 2]
    vis = (z > 0.2) & (z < max_range) & (np.abs(p_C[:, 0]) < 0.95 * z)
    vis &= np.abs(p_C[:, 1]) < 0.55 * z
    out = p_C[vis]
    if noise > 0:
        rng = rng or np.random.default_rng(0)
        out = out + rng.normal(0.0, noise, out.shape)
    return out
