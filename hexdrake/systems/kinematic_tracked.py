"""KinematicTrackedSystem: the tracked robot at the kinematic fidelity (issue 12).

Input `velocity_command` [v, w]; a periodic discrete update moves the pure KinematicTracked by
the command (through the track speeds, so a track's top speed limits it as on the robot); outputs
`q` (the plant's positions, for MultibodyPositionToGeometryPose: the body on the terrain, the
LIDAR servo at its angle) and `X_WB_true`.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import BasicVector, LeafSystem

from hexdrake.locomotion.skid_steer import KinematicTracked, TrackedState


class KinematicTrackedSystem(LeafSystem):
    def __init__(self, robot: KinematicTracked, plant, model, body, start, period_s: float):
        super().__init__()
        self._robot = robot
        self._plant = plant
        self._body = body
        self._servo = plant.GetJointByName("lidar_servo", model)
        self._plant_context = plant.CreateDefaultContext()
        self._period = period_s
        s0 = TrackedState(*[float(v) for v in start])
        self._x = self.DeclareDiscreteState(BasicVector(s0.to_vector()))
        self.DeclareVectorInputPort("velocity_command", 2)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        deps = {self.discrete_state_ticket(self._x), self.time_ticket()}
        self.DeclareVectorOutputPort(
            "q", plant.num_positions(), self._calc_q, prerequisites_of_calc=deps
        )
        self.DeclareAbstractOutputPort(
            "X_WB_true",
            lambda: AbstractValue.Make(RigidTransform()),
            self._calc_pose,
            prerequisites_of_calc={self.discrete_state_ticket(self._x)},
        )

    def _state(self, context) -> TrackedState:
        return TrackedState.from_vector(context.get_discrete_state(self._x).get_value())

    def _update(self, context, discrete_state):
        cmd = self.get_input_port(0).Eval(context)
        s = self._robot.step(self._state(context), cmd, self._period)
        discrete_state.get_mutable_vector(self._x).set_value(s.to_vector())

    def pose(self, s: TrackedState) -> RigidTransform:
        R, p = self._robot.body_pose(s)
        return RigidTransform(RotationMatrix(R), p)

    def _calc_pose(self, context, output):
        output.set_value(self.pose(self._state(context)))

    def _calc_q(self, context, output):
        ctx = self._plant_context
        self._plant.SetFreeBodyPose(ctx, self._body, self.pose(self._state(context)))
        lidar = self._robot.params.lidar
        self._servo.set_angle(ctx, lidar.servo_angle(context.get_time()))
        output.SetFromVector(np.asarray(self._plant.GetPositions(ctx)))
