"""Synthetic rough terrain and depth-camera clouds for the mapping tests and benchmark: a D435-like
pinhole camera (87 x 58 deg) at a given height, ray-cast onto an analytic heightfield (4.3)."""

import numpy as np


def rough_height(x, y) -> np.ndarray:
    """Analytic rough terrain, m: gentle waves plus 12 cm blocks on a 0.6 m checker pattern."""
    x = np.asarray(x)
    y = np.asarray(y)
    waves = 0.03 * np.sin(2.7 * x) * np.cos(1.9 * y) + 0.01 * np.sin(9.0 * x + 4.0 * y)
    blocks = ((np.floor(x / 0.6) + 2 * np.floor(y / 0.6)) % 5 == 0) * 0.12
    return waves + blocks


def camera_rotation(yaw: float, pitch: float) -> np.ndarray:
    """R_WC of a camera at heading `yaw` (rad) pitched down by `pitch` (rad), Drake's camera
    convention (+z optical axis, +x right, +y down)."""
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    forward = np.array([cy * cp, sy * cp, -sp])
    right = np.array([sy, -cy, 0.0])
    down = np.cross(forward, right)
    return np.stack([right, down, forward], axis=1)


def depth_cloud(
    p_WC: np.ndarray,
    R_WC: np.ndarray,
    n_points: int = 280_000,
    height=rough_height,
    max_depth: float = 10.0,
    fov_deg=(87.0, 58.0),
    noise: float = 0.0,
    seed: int = 0,
) -> np.ndarray:
    """(n_points, 3) world points of a pinhole depth image (rays on a regular grid over the
    field of view) intersecting z = height(x, y) by bisection; NaN rows where a ray misses within
    max_depth (as a real depth image has holes). Optional Gaussian noise along the ray (m)."""
    aspect = np.tan(np.radians(fov_deg[0]) / 2) / np.tan(np.radians(fov_deg[1]) / 2)
    rows = int(np.ceil(np.sqrt(n_points / aspect)))
    cols = int(np.ceil(n_points / rows))
    u = np.linspace(-1, 1, cols) * np.tan(np.radians(fov_deg[0]) / 2)
    v = np.linspace(-1, 1, rows) * np.tan(np.radians(fov_deg[1]) / 2)
    uu, vv = np.meshgrid(u, v)
    d_C = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], axis=1)[:n_points]
    d_W = d_C @ np.asarray(R_WC).T  # ray direction per unit of depth along +z_C
    o = np.asarray(p_WC, dtype=float)

    def above(t):
        p = o + t[:, None] * d_W
        return p[:, 2] - height(p[:, 0], p[:, 1])

    lo = np.full(n_points, 0.05)
    hi = np.full(n_points, max_depth)
    hit = (above(hi) < 0) & (above(lo) > 0)
    for _ in range(24):
        mid = 0.5 * (lo + hi)
        a = above(mid) > 0
        lo = np.where(a, mid, lo)
        hi = np.where(a, hi, mid)
    t = 0.5 * (lo + hi)
    if noise > 0:
        t = t + np.random.default_rng(seed).normal(0.0, noise, t.shape)
    pts = o + t[:, None] * d_W
    pts[~hit] = np.nan
    return pts
