"""KinematicImuTruth: the true rate and specific force of the kinematic tracked robot (issue 12),
for ImuNoise, which samples them as it samples MeanImuTruth's (or Drake's Gyroscope and
Accelerometer's) at the dynamic fidelity.

The kinematic body moves in steps of `period_s` (KinematicTracked: by the command, seated on
the ground under its wheels, so it rolls and pitches over rails and rubble). Just after each
step this system takes the body's rotation over it, R_prev^T R_now, and gives its rate
log(R_prev^T R_now) / period_s in B until the next step: integrated, the gyro turns exactly as
the body did (one step late). The specific force is R^T (a + g e_z) in B, with a the body's
horizontal acceleration over the last two steps: the second difference of its ground-track
point (the base origin less wheel_radius along the body's z: KinematicTracked seats the base
that high above the ground along its tilted z, so the origin itself swings sideways with every
tilt over rails and rubble, 1-6 m/s^2 of jitter on the small mine's drift at a steady speed),
i.e. the speed-ups of the commands and the centripetal v w of a curve. Without a, the tracked
fusion's gravity, which takes the tracks' acceleration out of the accelerometer
(TrackOdometryParams.gravity_motion), was off by v w in every curve. Input `X_WB_true`;
outputs `angular_velocity_true`, `acceleration_true` (B, rad/s, m/s^2).
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from hexdrake.localization.lidar import _R_to_rotvec

G = 9.81  # m/s^2
AFTER_STEP_S = 1e-6  # s, the rate is taken this long after the body's step


class KinematicImuTruth(LeafSystem):
    def __init__(self, period_s: float, X_WB0: RigidTransform, wheel_radius: float = 0.0):
        """wheel_radius: m, how far above its ground-track point KinematicTracked seats the base
        origin along the body's z (TrackedParams.wheel_radius)."""
        super().__init__()
        self._period = float(period_s)
        self._lift = float(wheel_radius)
        self.DeclareAbstractInputPort("X_WB_true", AbstractValue.Make(RigidTransform()))
        R0 = X_WB0.rotation().matrix()
        xy0 = (X_WB0.translation() - self._lift * R0[:, 2])[:2]
        # [w_B (3), R_now (9, row-major), xy now (2), horizontal velocity (2), acceleration (2)]
        self._state = self.DeclareDiscreteState(
            BasicVector(np.r_[np.zeros(3), R0.ravel(), xy0, np.zeros(4)])
        )
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, AFTER_STEP_S, self._update)
        tick = {self.discrete_state_ticket(self._state)}
        self.DeclareVectorOutputPort(
            "angular_velocity_true", 3, self._calc_w, prerequisites_of_calc=tick
        )
        self.DeclareVectorOutputPort(
            "acceleration_true", 3, self._calc_a, prerequisites_of_calc=tick
        )

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._state).get_value()
        R_prev = x[3:12].reshape(3, 3)
        X = self.get_input_port(0).Eval(context)
        R_now = X.rotation().matrix()
        dR = R_prev.T @ R_now
        w = _R_to_rotvec(dR) / self._period
        xy = (X.translation() - self._lift * R_now[:, 2])[:2]  # the ground-track point
        v = (xy - x[12:14]) / self._period
        a = (v - x[14:16]) / self._period
        discrete_state.get_mutable_vector(self._state).set_value(np.r_[w, R_now.ravel(), xy, v, a])

    def _calc_w(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._state).get_value()[:3])

    def _calc_a(self, context, output):
        x = context.get_discrete_state(self._state).get_value()
        R = x[3:12].reshape(3, 3)
        output.SetFromVector(R.T @ np.array([x[16], x[17], G]))
