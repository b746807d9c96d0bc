"""A kinematic unicycle test plant for the planning systems' closed-loop tests."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem


class Unicycle(LeafSystem):
    """x' = v cos(th), y' = v sin(th), th' = w; outputs X_WB as an abstract RigidTransform."""

    def __init__(self, x0, z: float = 0.2):
        super().__init__()
        self._z = z
        self.DeclareVectorInputPort("velocity_command", 2)
        self.DeclareContinuousState(3)
        self._x0 = np.asarray(x0, dtype=float)
        self.DeclareAbstractOutputPort(
            "X_WB", lambda: AbstractValue.Make(RigidTransform()), self._calc_pose
        )

    def SetDefaultState(self, context, state):
        state.get_mutable_continuous_state().SetFromVector(self._x0)

    def DoCalcTimeDerivatives(self, context, derivatives):
        x, y, th = context.get_continuous_state_vector().CopyToVector()
        v, w = self.get_input_port(0).Eval(context)
        derivatives.get_mutable_vector().SetFromVector([v * np.cos(th), v * np.sin(th), w])

    def _calc_pose(self, context, output):
        x, y, th = context.get_continuous_state_vector().CopyToVector()
        output.set_value(RigidTransform(RotationMatrix.MakeZRotation(th), [x, y, self._z]))
