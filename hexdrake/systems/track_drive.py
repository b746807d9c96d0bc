"""TrackDrive: the tracked robot's wheel-speed controller (issue 12).

Input `velocity_command` [v, w] (the path follower's, as for the hexapod's gait). Output
`desired_state` for the plant's PD actuators, in actuator order (the road wheels left then
right, then the LIDAR servo): each wheel's target speed from hexdrake.locomotion.skid_steer
(its actuator has no position gain, so the plant's implicit PD is a speed controller with a
torque limit), the servo's angle 2 pi t / servo_period_s and its rate.
"""

import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from hexdrake.locomotion.skid_steer import TrackedParams, wheel_speeds


class TrackDrive(LeafSystem):
    def __init__(self, params: TrackedParams):
        super().__init__()
        self.params = params
        n = 2 * params.wheels_per_side + 1
        self.DeclareVectorInputPort("velocity_command", 2)
        self.DeclareVectorOutputPort(
            "desired_state", 2 * n, self._calc,
            prerequisites_of_calc={self.time_ticket(), self.all_input_ports_ticket()},
        )  # fmt: skip
        self.DeclareVectorOutputPort(
            "wheel_speed_targets", n - 1, self._calc_wheels,
            prerequisites_of_calc={self.all_input_ports_ticket()},
        )  # fmt: skip

    def _calc(self, context, output):
        ws = wheel_speeds(self.get_input_port(0).Eval(context), self.params)
        rate = 2 * math.pi / self.params.lidar.servo_period_s
        n = ws.size  # [wheel angles (unused: no position gain), servo angle, speeds, rate]
        x = np.zeros(2 * n + 2)
        x[n], x[n + 1 : 2 * n + 1], x[-1] = rate * context.get_time(), ws, rate
        output.SetFromVector(x)

    def _calc_wheels(self, context, output):
        output.SetFromVector(wheel_speeds(self.get_input_port(0).Eval(context), self.params))
