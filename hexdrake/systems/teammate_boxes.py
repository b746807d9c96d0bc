"""TeammateBoxes: the other robots of a team as the boxes a robot's LIDAR sees (issue 14): inputs
`X_WB_<name>` (each teammate's true pose: the world's geometry, not what the link says), output
`other_robots` (a hexdrake.systems.lidar_sensor.OtherRobots for LidarSensor's input)."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from hexdrake.systems.lidar_sensor import OtherRobots


class TeammateBoxes(LeafSystem):
    def __init__(self, boxes: dict):
        """boxes: teammate name -> (centre p_BO (3,), half-sides (3,)) in its body frame, m."""
        super().__init__()
        self._names = list(boxes)
        self._p = np.array([boxes[n][0] for n in self._names], dtype=float).reshape(-1, 3)
        self._half = np.array([boxes[n][1] for n in self._names], dtype=float).reshape(-1, 3)
        if np.any(~np.isfinite(self._half)) or np.any(self._half <= 0):
            raise ValueError(f"TeammateBoxes: half-sides must be positive, got {self._half}")
        for n in self._names:
            self.DeclareAbstractInputPort(f"X_WB_{n}", AbstractValue.Make(RigidTransform()))
        self.DeclareAbstractOutputPort(
            "other_robots", lambda: AbstractValue.Make(OtherRobots()), self._calc
        )

    def _calc(self, context, output):
        X = np.array([self.get_input_port(k).Eval(context).GetAsMatrix4()
                      for k in range(len(self._names))]).reshape(-1, 4, 4)  # fmt: skip
        output.set_value(OtherRobots(X, self._p.copy(), self._half.copy()))
