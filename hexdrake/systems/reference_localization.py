"""The true body pose and the reference localization (thesis 5.4: an overhead AprilTag camera).

`TruePose` picks X_WB_true of one body out of the plant's body poses. `ReferenceLocalization`
samples it at 20 Hz with about 1 cm of error (sensor_models.reference_step). Also home of
the RigidTransform <-> (p, q [qx qy qz qw]) conversion used by the localization systems (ERRATA 2).
"""

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from hexdrake.localization import quaternion as qt
from hexdrake.localization.params import ReferenceParams
from hexdrake.localization.sensor_models import (
    check_rate,
    reference_initial_error,
    reference_step,
    sample_index,
)


def pose_to_pq(X: RigidTransform) -> tuple[np.ndarray, np.ndarray]:
    """(p (3,), q (4,) scalar last) of a RigidTransform."""
    return np.array(X.translation()), qt.wxyz_to_xyzw(X.rotation().ToQuaternion().wxyz())


def pq_to_pose(p, q_xyzw) -> RigidTransform:
    q = qt.normalize(q_xyzw)
    return RigidTransform(Quaternion(qt.xyzw_to_wxyz(q)), np.asarray(p, float))


def matrix_to_pose(X: np.ndarray) -> RigidTransform:
    return RigidTransform(np.asarray(X, float))


class TruePose(LeafSystem):
    """body_poses (the plant's) -> X_WB_true of body `body_index`."""

    def __init__(self, body_index):
        super().__init__()
        self._index = int(body_index)
        self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareAbstractOutputPort(
            "X_WB_true", lambda: AbstractValue.Make(RigidTransform()), self._calc
        )

    def _calc(self, context, output):
        output.set_value(self.get_input_port(0).Eval(context)[self._index])


class PoseSampler(LeafSystem):
    """Base of the pose sensors: periodic samples of X_WB_true into [stamp, p, q, extra...]."""

    def __init__(self, name: str, rate_hz: float, extra_state, port: str, stamp_port: str):
        super().__init__()
        check_rate(name, rate_hz)
        self.rate_hz = float(rate_hz)
        self._true = self.DeclareAbstractInputPort(
            "X_WB_true", AbstractValue.Make(RigidTransform())
        )
        x0 = np.r_[-1.0, np.zeros(3), 0.0, 0.0, 0.0, 1.0, np.asarray(extra_state, float)]
        self._state = self.DeclareDiscreteState(BasicVector(x0))
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            port, lambda: AbstractValue.Make(RigidTransform()), self._calc_pose,
            prerequisites_of_calc={self.discrete_state_ticket(self._state)},
        )  # fmt: skip
        self.DeclareVectorOutputPort(
            stamp_port, 1, self._calc_stamp,
            prerequisites_of_calc={self.discrete_state_ticket(self._state)},
        )  # fmt: skip

    def _sample(self, k: int, p, q, extra: np.ndarray):  # pragma: no cover - abstract
        raise NotImplementedError

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._state).get_value()
        p, q = pose_to_pq(self._true.Eval(context))
        k = sample_index(context.get_time(), self.rate_hz)
        p_m, q_m, extra = self._sample(k, p, q, x[8:].copy(), first=x[0] < 0)
        discrete_state.get_mutable_vector(self._state).set_value(
            np.r_[context.get_time(), p_m, q_m, extra]
        )

    def _calc_pose(self, context, output):
        x = context.get_discrete_state(self._state).get_value()
        if x[0] < 0:  # before the first sample: the initial input
            output.set_value(self._true.Eval(context))
        else:
            output.set_value(pq_to_pose(x[1:4], x[4:8]))

    def _calc_stamp(self, context, output):
        output.SetAtIndex(0, context.get_discrete_state(self._state).GetAtIndex(0))


class ReferenceLocalization(PoseSampler):
    """X_WB_true -> X_WB_reference (20 Hz, about 1 cm error) and reference_stamp [s]."""

    def __init__(self, params: ReferenceParams):
        self.params = params
        super().__init__(
            "reference", params.rate_hz, reference_initial_error(params), "X_WB_reference",
            "reference_stamp",
        )  # fmt: skip

    def _sample(self, k, p, q, extra, first):
        return reference_step(self.params, extra, p, q, k)
