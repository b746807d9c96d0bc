"""GNSS receiver (thesis 2.2, 4.2.2): position fixes at 1-5 Hz with a slowly varying bias,
white noise, dropouts and occasional outliers (sensor_models.gnss_step).
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from hexdrake.localization.params import GnssParams
from hexdrake.localization.sensor_models import (
    check_rate,
    gnss_initial_state,
    gnss_step,
    sample_index,
)


class GnssSensor(LeafSystem):
    """X_WB_true -> gnss_position [m], gnss_valid (1 for a fix, 0 in a dropout), gnss_stamp [s]."""

    def __init__(self, params: GnssParams):
        super().__init__()
        check_rate("gnss", params.rate_hz)
        self.params = params
        self._true = self.DeclareAbstractInputPort(
            "X_WB_true", AbstractValue.Make(RigidTransform())
        )
        # [stamp, valid, z (3), model state]
        x0 = np.r_[-1.0, 0.0, np.zeros(3), gnss_initial_state(params)]
        self._state = self.DeclareDiscreteState(BasicVector(x0))
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / params.rate_hz, 0.0, self._update)
        tick = {self.discrete_state_ticket(self._state)}
        self.DeclareVectorOutputPort(
            "gnss_position", 3, self._calc(2, 5), prerequisites_of_calc=tick
        )
        self.DeclareVectorOutputPort("gnss_valid", 1, self._calc(1, 2), prerequisites_of_calc=tick)
        self.DeclareVectorOutputPort("gnss_stamp", 1, self._calc(0, 1), prerequisites_of_calc=tick)

    def _calc(self, a: int, b: int):
        def calc(context, output):
            output.SetFromVector(context.get_discrete_state(self._state).get_value()[a:b])

        return calc

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._state).get_value()
        p_true = self._true.Eval(context).translation()
        k = sample_index(context.get_time(), self.params.rate_hz)
        valid, z, model = gnss_step(self.params, x[5:], p_true, k)
        z = np.where(np.isfinite(z), z, 0.0)
        discrete_state.get_mutable_vector(self._state).set_value(
            np.r_[context.get_time(), float(valid), z, model]
        )
