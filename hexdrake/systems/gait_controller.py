"""GaitController: the hexapod's driver, velocity command in, servo targets out (thesis 5.3).

Like the thesis's ROS robot interface it takes a forward and an angular velocity. A periodic
discrete update advances the pure TripodGait and solves the leg inverse kinematics; the output
`desired_state` = [q_d (18), v_d (18)] in joint_names() order feeds the plant's desired-state
input, where the AX-12A position servos (PdControllerGains) track it.
"""

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RollPitchYaw
from pydrake.systems.framework import BasicVector, LeafSystem

from hexdrake.locomotion.gait import GaitState, TripodGait
from hexdrake.locomotion.geometry import LEG_NAMES, PHANTOMX, HexapodGeometry
from hexdrake.locomotion.kinematics import body_fk
from hexdrake.locomotion.params import GaitParams

_NQ = 3 * len(LEG_NAMES)


class GaitController(LeafSystem):
    """Input `velocity_command` [v_forward m/s, w_yaw rad/s] and optional `body_quaternion`
    [w, x, y, z] of R_WB (the IMU attitude; connected: levelling and heading hold, open: open
    loop) and optional `joint_positions` (18, the servos' measured angles: stub reflex); outputs `desired_state` (36,),
    `foot_targets_B` (18,) foot-sphere centres in the body frame, `stance` (6,) 1 for legs on
    the ground by the gait's schedule, and `gait_phase` (1,)."""

    def __init__(self, params: GaitParams | None = None, geom: HexapodGeometry = PHANTOMX):
        super().__init__()
        self.gait = TripodGait(params, geom)
        self.period = self.gait.params.control_period
        if not self.period > 0:
            raise ValueError(f"GaitParams.control_period must be positive (s), got {self.period}")
        s0 = self.gait.initial_state()
        q0 = self.gait.joint_targets(s0)
        self._n_gait = GaitState.SIZE
        x0 = np.concatenate([s0.to_vector(), q0, np.zeros(_NQ)])
        self._xd = self.DeclareDiscreteState(BasicVector(x0))
        self._cmd = self.DeclareVectorInputPort("velocity_command", 2)
        self._quat = self.DeclareVectorInputPort("body_quaternion", 4)
        self._q_meas = self.DeclareVectorInputPort("joint_positions", _NQ)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        deps = {self.xd_ticket()}
        self.DeclareVectorOutputPort(
            "desired_state", 2 * _NQ, self._calc_desired, prerequisites_of_calc=deps
        )
        self.DeclareVectorOutputPort(
            "foot_targets_B", _NQ, self._calc_feet, prerequisites_of_calc=deps
        )
        self.DeclareVectorOutputPort(
            "stance", len(LEG_NAMES), self._calc_stance, prerequisites_of_calc=deps
        )
        self.DeclareVectorOutputPort("gait_phase", 1, self._calc_phase, prerequisites_of_calc=deps)

    def initial_joint_positions(self) -> np.ndarray:
        """Joint angles of the standing pose (all feet at their neutral footholds)."""
        return self.gait.joint_targets(self.gait.initial_state())

    def _state(self, context) -> GaitState:
        x = context.get_discrete_state(self._xd).get_value()
        return GaitState.from_vector(x[: self._n_gait])

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._xd).get_value()
        state = GaitState.from_vector(x[: self._n_gait])
        q_prev = x[self._n_gait : self._n_gait + _NQ]
        command = self._cmd.Eval(context)
        attitude = None
        if self._quat.HasValue(context):
            w, x, y, z = self._quat.Eval(context)
            rpy = RollPitchYaw(Quaternion(np.array([w, x, y, z]) / np.linalg.norm([w, x, y, z])))
            attitude = rpy.vector()
        feet_measured = None
        if self._q_meas.HasValue(context):
            feet_measured = body_fk(self._q_meas.Eval(context), self.gait.geom)
        new = self.gait.step(state, command, self.period, attitude, feet_measured)
        q = self.gait.joint_targets(new)
        v = (q - q_prev) / self.period  # velocity feed-forward of the servo targets
        discrete_state.get_mutable_vector(self._xd).set_value(
            np.concatenate([new.to_vector(), q, v])
        )

    def _calc_desired(self, context, output):
        x = context.get_discrete_state(self._xd).get_value()
        output.SetFromVector(x[self._n_gait :])

    def _calc_feet(self, context, output):
        output.SetFromVector(self._state(context).feet_B.reshape(-1))

    def _calc_stance(self, context, output):
        output.SetFromVector(self.gait.in_stance(self._state(context).phase).astype(float))

    def _calc_phase(self, context, output):
        output.SetFromVector([self._state(context).phase])
