"""PoseCorrectionSystem: the odometry pose corrected by the mapper's loop closure.

pose_estimate = pose_correction * pose_odometry (both RigidTransforms; the correction is a
world-frame rigid motion, identity until the first closure). Direct feedthrough from the
odometry; the correction is the mapper's state, so the loop mapper -> planner has no algebraic
loop.
"""

from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem


class PoseCorrectionSystem(LeafSystem):
    def __init__(self):
        super().__init__()
        pose = AbstractValue.Make(RigidTransform())
        self.DeclareAbstractInputPort("pose_odometry", pose)
        self.DeclareAbstractInputPort("pose_correction", pose)
        self.DeclareAbstractOutputPort(
            "pose_estimate", lambda: AbstractValue.Make(RigidTransform()), self._calc
        )

    def _calc(self, context, output) -> None:
        X = self.get_input_port(0).Eval(context)
        C = self.get_input_port(1).Eval(context)
        output.set_value(C @ X)
