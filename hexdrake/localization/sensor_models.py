"""Noise models of the simulated localization sensors (thesis 2.2, 4.2.3, 5.3.1, 5.4).

Pure functions over explicit state vectors, so that the Drake systems keep the state in their
context and draw their random numbers from (seed, sample index): a rerun is bit-identical.
- IMU: white noise plus a bias random walk (densities per sqrt(Hz)).
- GNSS: white noise, a first-order Gauss-Markov bias, dropouts of random length, outliers.
- Tracking camera (T265-like): odometry drift proportional to the distance travelled (a scale
  error, a random walk, a heading drift), small white noise, never lost.
- Reference (overhead AprilTag): the true pose plus white noise.
"""

import functools

import numpy as np

from hexdrake.localization import quaternion as qt
from hexdrake.localization.params import (
    GnssParams,
    ImuParams,
    ReferenceParams,
    TrackingCameraParams,
)


def sample_rng(seed: int, k: int) -> np.random.Generator:
    """The generator of sample k of a sensor seeded `seed` (independent of call order)."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, int(k) & 0xFFFFFFFFFFFF])


def sample_index(t: float, rate_hz: float) -> int:
    return int(round(t * rate_hz))


def check_rate(name: str, rate_hz: float) -> None:
    if not (rate_hz > 0 and np.isfinite(rate_hz)):
        raise ValueError(f"sensors.{name}.rate_hz must be a positive rate in Hz, got {rate_hz}")


# -- IMU -------------------------------------------------------------------------------------------
def imu_initial_bias(p: ImuParams) -> np.ndarray:
    """[gyro bias (3), accel bias (3)] at turn-on."""
    rng = sample_rng(p.seed, -1)
    return np.r_[rng.normal(0, p.gyro_bias_initial, 3), rng.normal(0, p.accel_bias_initial, 3)]


def imu_step(p: ImuParams, bias: np.ndarray, w_true, a_true, k: int):
    """One IMU sample k: (gyro [rad/s], accel [m/s^2], new bias) from the true rate and force."""
    rng = sample_rng(p.seed, k)
    dt = 1.0 / p.rate_hz
    n = rng.standard_normal(12)
    gw, aw = float(p.gyro_bias_walk), float(p.accel_bias_walk)
    walk = np.array([gw, gw, gw, aw, aw, aw])  # (np.array of six: cheaper than np.repeat)
    bias = bias + walk * np.sqrt(dt) * n[:6]
    w = np.asarray(w_true, float) + bias[:3] + p.gyro_noise_density * np.sqrt(p.rate_hz) * n[6:9]
    a = np.asarray(a_true, float) + bias[3:] + p.accel_noise_density * np.sqrt(p.rate_hz) * n[9:]
    return w, a, bias


# -- GNSS ------------------------------------------------------------------------------------------
def gnss_initial_state(p: GnssParams) -> np.ndarray:
    return np.r_[sample_rng(p.seed, -1).normal(0, p.bias_sigma, 3), 0.0]


def gnss_step(p: GnssParams, state: np.ndarray, p_true, k: int):
    """One fix k: (valid, measured position [m], new state)."""
    rng = sample_rng(p.seed, k)
    dt = 1.0 / p.rate_hz
    phi = np.exp(-dt / p.bias_time_constant) if p.bias_time_constant > 0 else 0.0
    bias = phi * state[:3] + p.bias_sigma * np.sqrt(1 - phi * phi) * rng.standard_normal(3)
    remaining = max(float(state[3]) - dt, 0.0)
    if remaining <= 0 and rng.random() < 1.0 - np.exp(-p.dropout_rate * dt):
        remaining = rng.exponential(p.dropout_mean_s)
    new = np.r_[bias, remaining]
    if remaining > 0:
        return False, np.full(3, np.nan), new
    sig = np.array([p.noise_sigma, p.noise_sigma, p.vertical_noise_sigma])
    z = np.asarray(p_true, float) + bias + sig * rng.standard_normal(3)
    if rng.random() < p.outlier_probability:
        z = z + p.outlier_sigma * rng.standard_normal(3)
    return True, z, new


# -- tracking camera -------------------------------------------------------------------------------
# state: estimated position (3), heading drift [rad], last true position (3)
TRACKING_STATE = 7


def tracking_initial_state(p_true) -> np.ndarray:
    return np.r_[np.asarray(p_true, float), 0.0, np.asarray(p_true, float)]


def tracking_constants(p: TrackingCameraParams) -> tuple[float, float]:
    """(scale error, heading drift per metre) of this run, drawn once from the seed."""
    return _tracking_constants(int(p.seed), float(p.scale_error_sigma), float(p.yaw_drift_sigma))


@functools.lru_cache(maxsize=64)
def _tracking_constants(seed: int, scale_sigma: float, yaw_sigma: float) -> tuple[float, float]:
    rng = sample_rng(seed, -1)  # the same draws as before the cache, once per run, not per sample
    return float(rng.normal(0, scale_sigma)), float(rng.normal(0, yaw_sigma))


def tracking_step(p: TrackingCameraParams, state: np.ndarray, p_true, q_true, k: int):
    """One pose k: (p_est, q_est [xyzw], new state). Drift grows with the distance travelled."""
    rng = sample_rng(p.seed, k)
    scale, yaw_rate = tracking_constants(p)
    p_true = np.asarray(p_true, float)
    dp = p_true - state[4:7]
    ds = float(np.linalg.norm(dp))
    n = rng.standard_normal(10)
    yaw = state[3] + yaw_rate * ds + p.yaw_walk * np.sqrt(ds) * n[0]
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    p_est = state[:3] + (1.0 + scale) * (Rz @ dp) + p.position_walk * np.sqrt(ds) * n[1:4]
    q_drift = qt.rotvec_to_quat(np.array([0.0, 0.0, yaw]))
    q_noise = qt.rotvec_to_quat(p.angle_noise_sigma * n[4:7])
    q_est = qt.normalize(qt.multiply(qt.multiply(q_drift, q_true), q_noise))
    new = np.r_[p_est, yaw, p_true]
    return p_est + p.position_noise_sigma * n[7:10], q_est, new


# -- reference -------------------------------------------------------------------------------------
def reference_initial_error(p: ReferenceParams) -> np.ndarray:
    return sample_rng(p.seed, -1).normal(0, p.position_error_sigma, 3)


def reference_step(p: ReferenceParams, error: np.ndarray, p_true, q_true, k: int):
    """One reference pose k: (p, q, new slowly varying error)."""
    rng = sample_rng(p.seed, k)
    n = rng.standard_normal(9)
    phi = np.exp(-1.0 / (p.rate_hz * p.error_time_constant)) if p.error_time_constant > 0 else 0.0
    error = phi * np.asarray(error, float) + p.position_error_sigma * np.sqrt(1 - phi * phi) * n[6:]
    q = qt.normalize(qt.multiply(q_true, qt.rotvec_to_quat(p.angle_noise_sigma * n[3:6])))
    return np.asarray(p_true, float) + error + p.position_noise_sigma * n[:3], q, error
