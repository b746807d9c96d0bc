"""PoseLogger: samples an abstract RigidTransform input at a fixed rate into a trajectory
(times, positions, scalar-last quaternions) for TUM files and metrics."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem


class PoseLogger(LeafSystem):
    def __init__(self, rate_hz: float, port_name: str = "pose"):
        super().__init__()
        if not rate_hz > 0:
            raise ValueError(f"PoseLogger rate_hz must be positive, got {rate_hz}")
        self.DeclareAbstractInputPort(port_name, AbstractValue.Make(RigidTransform()))
        self.DeclarePeriodicPublishEvent(1.0 / rate_hz, 0.0, self._publish)
        self.clear()

    def clear(self) -> None:
        self.t: list[float] = []
        self.p: list[np.ndarray] = []
        self.q: list[np.ndarray] = []

    def _publish(self, context) -> None:
        port = self.get_input_port(0)
        if not port.HasValue(context):
            return
        t = context.get_time()
        if self.t and t <= self.t[-1]:
            return
        X = port.Eval(context)
        w, x, y, z = X.rotation().ToQuaternion().wxyz()
        self.t.append(t)
        self.p.append(X.translation().copy())
        self.q.append(np.array([x, y, z, w]))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self.t:
            return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4))
        return np.array(self.t), np.array(self.p), np.array(self.q)
