"""BMI055-class IMU (thesis 4.2.2, 5.3.1): the true body rate and specific force (MeanImuTruth's
means over each sample period, `sensors.imu.sampling: mean`; Drake's Gyroscope and Accelerometer
at the sample's instant with `instant`; KinematicImuTruth at the kinematic fidelity) sampled by
ImuNoise at 200 Hz with white noise and a bias random walk added (sensor_models.imu_step). Wired
by hexdrake.diagrams.sensors.add_imu and the tracked platform's station.
"""

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from hexdrake.localization.params import ImuParams
from hexdrake.localization.sensor_models import (
    check_rate,
    imu_initial_bias,
    imu_step,
    sample_index,
)


class ImuNoise(LeafSystem):
    """angular_velocity_true, acceleration_true -> angular_velocity [rad/s],
    linear_acceleration [m/s^2] (sample and hold at rate_hz), imu_stamp [s]."""

    def __init__(self, params: ImuParams):
        super().__init__()
        check_rate("imu", params.rate_hz)
        self.params = params
        self._w = self.DeclareVectorInputPort("angular_velocity_true", 3)
        self._a = self.DeclareVectorInputPort("acceleration_true", 3)
        # [stamp, w (3), a (3), bias (6)]
        x0 = np.r_[-1.0, np.zeros(3), 0.0, 0.0, 9.81, imu_initial_bias(params)]
        self._state = self.DeclareDiscreteState(BasicVector(x0))
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / params.rate_hz, 0.0, self._update)
        tick = {self.discrete_state_ticket(self._state)}
        self.DeclareVectorOutputPort(
            "angular_velocity", 3, self._calc(1, 4), prerequisites_of_calc=tick
        )
        self.DeclareVectorOutputPort(
            "linear_acceleration", 3, self._calc(4, 7), prerequisites_of_calc=tick
        )
        self.DeclareVectorOutputPort("imu_stamp", 1, self._calc(0, 1), prerequisites_of_calc=tick)

    def _calc(self, a: int, b: int):
        def calc(context, output):
            output.SetFromVector(context.get_discrete_state(self._state).get_value()[a:b])

        return calc

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._state).get_value()
        k = sample_index(context.get_time(), self.params.rate_hz)
        w, a, bias = imu_step(self.params, x[7:], self._w.Eval(context), self._a.Eval(context), k)
        x_new = np.empty(13)
        x_new[0], x_new[1:4], x_new[4:7], x_new[7:] = context.get_time(), w, a, bias
        discrete_state.get_mutable_vector(self._state).set_value(x_new)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two 3-vectors, the same floating-point operations as np.cross (which costs
    about 90 us a call on small arrays)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _rotvec(R: np.ndarray) -> np.ndarray:
    """The rotation vector of a rotation matrix, accurate for small angles (atan2 form)."""
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = 0.5 * float(np.linalg.norm(v))  # sin(th)
    c = 0.5 * (float(np.trace(R)) - 1.0)  # cos(th)
    th = math.atan2(s, c)
    if th < 1e-12:
        return 0.5 * v  # (first order)
    if math.pi - th < 1e-6:  # near a half turn: the axis from the symmetric part
        _, V = np.linalg.eigh((R + R.T) / 2)
        axis = V[:, -1]
        return (-axis if axis @ v < 0 else axis) * th
    return v * (th / (2.0 * s))


def _exp(r: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(r))
    K = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + (math.sin(th) / th) * K + ((1.0 - math.cos(th)) / th**2) * (K @ K)


class MeanImuTruth(LeafSystem):
    """The true rate and specific force of a sensor frame S on a body of a MultibodyPlant as
    the mean over each sample period (`sensors.imu.sampling: mean`), for ImuNoise: the rate is
    log(R_prev^T R_now) / dt (a strapdown IMU's delta-angle; integrated, the gyro turns exactly
    as the body did) and the specific force R_mid^T ((v_now - v_prev) / dt - g) (its
    delta-velocity; R_mid: halfway through the turn), from the plant's body poses and velocities
    sampled just before each of ImuNoise's samples. A discrete plant holds its state between
    its steps, so each sample holds the plant steps that fell within its period (on the tracked
    robot's 8 ms plant none or one of them in 5 ms: a steady spin reads 0 or 1.6 times itself),
    and the samples add up to the plant's own turn and change of velocity exactly.

    Drake's Gyroscope and Accelerometer give the instantaneous values, which ImuNoise sampled
    at 200 Hz: the tracked robot's contact plant steps at 8 ms and its hull vibrates at tens of
    Hz (0.06-0.11 rad/s), so five plant steps were read eight times, some twice and some once,
    and the integrated gyro missed the body's turn by 0.9 mrad/s of yaw and 0.08 mrad/s of
    tilt in the basement, which the fusion's gravity held against as a standing 2-4 mrad tilt
    error (docs/tracked.md "The IMU's samples"). A real MEMS IMU filters and decimates inside.
    Inputs `body_poses`, `body_spatial_velocities` (the plant's); outputs
    `angular_velocity_true`, `acceleration_true` (S, rad/s, m/s^2)."""

    BEFORE_S = 1e-6  # s, the pose is read this long before each of ImuNoise's samples

    def __init__(self, body_index: int, X_BS, rate_hz: float, gravity_W, X_WB0):
        super().__init__()
        check_rate("imu", rate_hz)
        self._index = int(body_index)
        X_BS = np.asarray(X_BS.GetAsMatrix4() if hasattr(X_BS, "GetAsMatrix4") else X_BS, float)
        self._R_BS, self._p_BS = X_BS[:3, :3].copy(), X_BS[:3, 3].copy()
        self._g = np.asarray(gravity_W, float).reshape(3)
        self._dt = 1.0 / float(rate_hz)
        from pydrake.math import RigidTransform
        from pydrake.multibody.math import SpatialVelocity

        self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareAbstractInputPort(
            "body_spatial_velocities", AbstractValue.Make([SpatialVelocity()])
        )
        X0 = np.asarray(X_WB0.GetAsMatrix4() if hasattr(X_WB0, "GetAsMatrix4") else X_WB0)
        R0 = X0[:3, :3] @ self._R_BS
        # [w_S (3), f_S (3), R_WS now (9, row-major), v_WS now (3), time of the sample]
        x0 = np.r_[np.zeros(3), R0.T @ -self._g, R0.ravel(), np.zeros(3), 0.0]
        self._state = self.DeclareDiscreteState(BasicVector(x0))
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, self._dt - self.BEFORE_S, self._update)
        tick = {self.discrete_state_ticket(self._state)}
        self.DeclareVectorOutputPort(
            "angular_velocity_true", 3, self._calc(0, 3), prerequisites_of_calc=tick
        )
        self.DeclareVectorOutputPort(
            "acceleration_true", 3, self._calc(3, 6), prerequisites_of_calc=tick
        )

    def _calc(self, a: int, b: int):
        def calc(context, output):
            output.SetFromVector(context.get_discrete_state(self._state).get_value()[a:b])

        return calc

    def sample(self, x: np.ndarray, t: float, X_WB: np.ndarray, w_WB, v_WBo) -> np.ndarray:
        """The next state from the last one x and the body's pose X_WB (4x4), angular velocity
        w_WB and origin velocity v_WBo (world frame) at time t."""
        R_WB = X_WB[:3, :3]
        R = R_WB @ self._R_BS
        v = np.asarray(v_WBo, float) + _cross(np.asarray(w_WB, float), R_WB @ self._p_BS)
        R_prev, v_prev, t_prev = x[6:15].reshape(3, 3), x[15:18], float(x[18])
        dt = t - t_prev
        if not dt > 0:
            return x.copy()
        r = _rotvec(R_prev.T @ R)
        R_mid = R_prev @ _exp(0.5 * r)
        f = R_mid.T @ ((v - v_prev) / dt - self._g)
        out = np.empty(19)  # at the IMU's rate: np.r_ and np.cross cost 25 and 90 us a call
        out[0:3], out[3:6], out[6:15], out[15:18], out[18] = r / dt, f, R.ravel(), v, t
        return out

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._state).get_value()
        X = self.get_input_port(0).Eval(context)[self._index].GetAsMatrix4()
        V = self.get_input_port(1).Eval(context)[self._index]
        x_new = self.sample(x, context.get_time(), X, V.rotational(), V.translational())
        discrete_state.get_mutable_vector(self._state).set_value(x_new)
