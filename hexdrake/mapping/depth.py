"""Depth image to point cloud (pinhole back-projection), the pre-processing step of thesis 4.3:
pixels without a valid return (0, NaN, inf, beyond range) are dropped before insertion."""

import numpy as np


def depth_to_points_C(
    depth: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    *,
    min_depth: float = 0.0,
    max_depth: float = np.inf,
    stride: int = 1,
    return_rows: bool = False,
):
    """Back-projects a (H, W) depth image (metres along the optical axis) into (N, 3) points in
    the camera frame C (Drake/OpenCV convention: +z optical axis, +x right, +y down).

    Only finite depths in (min_depth, max_depth] are kept; `stride` subsamples rows and columns.
    With return_rows, also the image row (pixels) of each point.
    """
    depth = np.asarray(depth)
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[:, :, 0]
    if depth.ndim != 2:
        raise ValueError(f"depth image must have shape (H, W) or (H, W, 1), got {depth.shape}")
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    z = depth[::stride, ::stride].astype(np.float32, copy=False)
    v, u = np.nonzero(np.isfinite(z) & (z > min_depth) & (z <= max_depth))
    zz = z[v, u]
    u = u.astype(np.float32) * stride
    v = v.astype(np.float32) * stride
    p_C = np.stack(((u - cx) * zz / fx, (v - cy) * zz / fy, zz), axis=1)
    return (p_C, v) if return_rows else p_C


def transform_points(R_AB: np.ndarray, p_AB: np.ndarray, p_B: np.ndarray) -> np.ndarray:
    """p_A = R_AB p_B + p_AB for (N, 3) points."""
    return p_B @ np.asarray(R_AB, dtype=p_B.dtype).T + np.asarray(p_AB, dtype=p_B.dtype)
