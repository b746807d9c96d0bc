"""Figures of a walk from a sampled body trajectory: speed, drift, turn, tilt, clearance, falls.

These are the acceptance figures of the walking benchmarks (issue 2; the thesis reports the
teleoperated PhantomX at about 0.1 m/s, 5.3). Pure numpy: the simulator only supplies samples.
"""

from dataclasses import dataclass

import numpy as np

FALL_TILT = np.deg2rad(45.0)  # rad, roll or pitch beyond this counts as a fall


@dataclass
class WalkSamples:
    """Body samples over a walk; all arrays have one row per sample time."""

    t: np.ndarray  # (N,) s
    p_WB: np.ndarray  # (N, 3) m, body origin in the world
    rpy: np.ndarray  # (N, 3) rad, body roll, pitch, yaw in the world
    clearance: np.ndarray  # (N,) m, lowest point of the body's underside above the terrain
    body_contact: np.ndarray  # (N,) bool, the body link touches something

    def __post_init__(self):
        n = len(np.asarray(self.t))
        if n < 2:
            raise ValueError("WalkSamples needs at least two samples")
        shapes = {
            "p_WB": (n, 3),
            "rpy": (n, 3),
            "clearance": (n,),
            "body_contact": (n,),
        }
        for name, shape in shapes.items():
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"WalkSamples.{name} must have shape {shape}")


def walk_metrics(s: WalkSamples) -> dict:
    """JSON-ready figures of the walk (see docs/robot.md for each key)."""
    t = np.asarray(s.t, dtype=float)
    p = np.asarray(s.p_WB, dtype=float)
    duration = float(t[-1] - t[0])
    d_xy = p[-1, :2] - p[0, :2]
    yaw = np.unwrap(np.asarray(s.rpy)[:, 2])
    heading0 = np.array([np.cos(yaw[0]), np.sin(yaw[0])])
    left0 = np.array([-heading0[1], heading0[0]])
    distance = float(np.linalg.norm(d_xy))
    path = float(np.sum(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)))
    tilt = np.max(np.abs(np.asarray(s.rpy)[:, :2]), axis=1)
    fell = bool(np.any(tilt > FALL_TILT) or np.any(s.body_contact))
    return {
        "sim_time_s": duration,
        "distance_m": distance,
        "path_length_m": path,
        "mean_speed_mps": distance / duration if duration > 0 else 0.0,
        "forward_m": float(d_xy @ heading0),
        "lateral_drift_m": float(d_xy @ left0),
        "yaw_change_rad": float(yaw[-1] - yaw[0]),
        "yaw_rate_radps": float((yaw[-1] - yaw[0]) / duration) if duration > 0 else 0.0,
        "max_tilt_deg": float(np.rad2deg(np.max(tilt))),
        "min_body_clearance_m": float(np.min(s.clearance)),
        "fell": fell,
    }
