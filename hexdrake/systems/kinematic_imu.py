"""KinematicImuTruth: the true rate and specific force of the kinematic tracked robot (issue 12),
for ImuNoise, which samples them like Drake's Gyroscope and Accelerometer at the dynamic
fidelity.

The kinematic body moves by the commanded twist over the floor (KinematicTracked), so its
angular velocity is the no-slip yaw rate about the world's vertical, seen in B, and its specific
force is gravity's reaction (its accelerations are not modelled). Inputs `X_WB_true`,
`velocity_command`; outputs `angular_velocity_true`, `acceleration_true` (B, rad/s, m/s^2).
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from hexdrake.locomotion.skid_steer import TrackedParams, body_twist, track_speeds

G = 9.81  # m/s^2


class KinematicImuTruth(LeafSystem):
    def __init__(self, params: TrackedParams):
        super().__init__()
        self.params = params
        self.DeclareAbstractInputPort("X_WB_true", AbstractValue.Make(RigidTransform()))
        self.DeclareVectorInputPort("velocity_command", 2)
        self.DeclareVectorOutputPort("angular_velocity_true", 3, self._calc_w)
        self.DeclareVectorOutputPort("acceleration_true", 3, self._calc_a)

    def _R_WB(self, context) -> np.ndarray:
        return self.get_input_port(0).Eval(context).rotation().matrix()

    def _calc_w(self, context, output):
        _, w = body_twist(*track_speeds(self.get_input_port(1).Eval(context), self.params),
                          self.params)  # fmt: skip
        output.SetFromVector(self._R_WB(context).T @ np.array([0.0, 0.0, w]))

    def _calc_a(self, context, output):
        output.SetFromVector(self._R_WB(context).T @ np.array([0.0, 0.0, G]))
