"""BMI055-class IMU noise (thesis 4.2.2, 5.3.1): Drake's Gyroscope and Accelerometer give the true
body rate and specific force; this system samples them at 200 Hz and adds white noise and a bias
random walk (sensor_models.imu_step). Wired by hexdrake.diagrams.sensors.add_imu.
"""

import numpy as np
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
