"""KinematicHexapod: the kinematic fidelity's robot (no contact dynamics), for fast batch runs.

Input `velocity_command` [v, w]; a periodic discrete update advances the pure KinematicWalker;
outputs `q` (the plant's generalized positions, for MultibodyPositionToGeometryPose) and
`X_WB_true` (the body pose, as the dynamic station's TruePose gives it).
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import BasicVector, LeafSystem

from hexdrake.locomotion.geometry import joint_names
from hexdrake.locomotion.kinematic_walker import KinematicWalker, WalkerState


class KinematicHexapod(LeafSystem):
    def __init__(self, walker: KinematicWalker, plant, model, body, start, period_s: float):
        super().__init__()
        self._walker = walker
        self._plant = plant
        self._body = body
        self._joints = [plant.GetJointByName(n, model) for n in joint_names()]
        self._plant_context = plant.CreateDefaultContext()
        self._period = period_s
        s0 = walker.initial_state(*[float(v) for v in start])
        self._x = self.DeclareDiscreteState(BasicVector(s0.to_vector()))
        self.DeclareVectorInputPort("velocity_command", 2)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        deps = {self.discrete_state_ticket(self._x)}
        self.DeclareVectorOutputPort(
            "q", plant.num_positions(), self._calc_q, prerequisites_of_calc=deps
        )
        self.DeclareAbstractOutputPort(
            "X_WB_true",
            lambda: AbstractValue.Make(RigidTransform()),
            self._calc_pose,
            prerequisites_of_calc=deps,
        )

    def _state(self, context) -> WalkerState:
        return WalkerState.from_vector(context.get_discrete_state(self._x).get_value())

    def _update(self, context, discrete_state):
        cmd = self.get_input_port(0).Eval(context)
        s = self._walker.step(self._state(context), cmd, self._period)
        discrete_state.get_mutable_vector(self._x).set_value(s.to_vector())

    def pose(self, s: WalkerState) -> RigidTransform:
        R, p = self._walker.body_pose(s)
        return RigidTransform(RotationMatrix(R), p)

    def _calc_pose(self, context, output):
        output.set_value(self.pose(self._state(context)))

    def _calc_q(self, context, output):
        s = self._state(context)
        ctx = self._plant_context
        self._plant.SetFreeBodyPose(ctx, self._body, self.pose(s))
        for joint, q in zip(self._joints, self._walker.joint_positions(s), strict=True):
            joint.set_angle(ctx, float(q))
        output.SetFromVector(np.asarray(self._plant.GetPositions(ctx)))
