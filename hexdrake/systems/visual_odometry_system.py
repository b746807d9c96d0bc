"""The RGB-D visual odometry (thesis 4.2.1) as a Drake system: one frame per period (15 Hz).

At each periodic update it evaluates the camera's colour and depth images (so the RgbdSensor
renders only then), runs hexdrake.localization.visual_odometry.VisualOdometry, and holds the
last result. The odometry object lives in the system, not in the context (its keyframe map is too
large to copy with every state): call `reset()` before reusing the system in a new simulation.
"""

import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from hexdrake.localization.params import VisualOdometryParams
from hexdrake.localization.sensor_models import check_rate
from hexdrake.localization.visual_odometry import VisualOdometry
from hexdrake.systems.reference_localization import matrix_to_pose, pose_to_pq, pq_to_pose

STATES = ("init", "tracking", "relocalized", "lost")


class VisualOdometrySystem(LeafSystem):
    """color_image, depth_image -> X_WB_vo (last tracked body pose), vo_tracked (1 if this
    frame was tracked), vo_lost (1 while the track is lost), vo_stamp [s, last frame]."""

    def __init__(self, params: VisualOdometryParams, K, X_BC: RigidTransform,
                 X_WB0: RigidTransform, rate_hz: float = 15.0):  # fmt: skip
        super().__init__()
        check_rate("vo", rate_hz)
        self.params, self.rate_hz = params, float(rate_hz)
        self._K = np.asarray(K, float)
        self._X_BC, self._X_WB0 = X_BC, X_WB0
        self.vo = VisualOdometry(params, self._K, X_BC.GetAsMatrix4(), X_WB0.GetAsMatrix4())
        self.frame_ms: list[float] = []  # processing time of every frame [ms]
        self._color = self.DeclareAbstractInputPort(
            "color_image", AbstractValue.Make(ImageRgba8U())
        )
        self._depth = self.DeclareAbstractInputPort(
            "depth_image", AbstractValue.Make(ImageDepth32F())
        )
        p0, q0 = pose_to_pq(X_WB0)
        # [stamp, tracked, lost, p (3), q (4), inliers]
        self._state = self.DeclareDiscreteState(BasicVector(np.r_[-1.0, 0.0, 0.0, p0, q0, 0.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        tick = {self.discrete_state_ticket(self._state)}
        self.DeclareAbstractOutputPort(
            "X_WB_vo", lambda: AbstractValue.Make(RigidTransform()), self._calc_pose,
            prerequisites_of_calc=tick,
        )  # fmt: skip
        for name, a in (("vo_tracked", 1), ("vo_lost", 2), ("vo_stamp", 0)):
            self.DeclareVectorOutputPort(name, 1, self._calc(a), prerequisites_of_calc=tick)

    def reset(self) -> None:
        self.vo.reset(self._X_WB0.GetAsMatrix4())
        self.frame_ms.clear()

    def _calc(self, a: int):
        def calc(context, output):
            output.SetAtIndex(0, context.get_discrete_state(self._state).GetAtIndex(a))

        return calc

    def _calc_pose(self, context, output):
        x = context.get_discrete_state(self._state).get_value()
        output.set_value(pq_to_pose(x[3:6], x[6:10]))

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._state).get_value().copy()
        rgb = self._color.Eval(context).data
        depth = self._depth.Eval(context).data[..., 0]
        if rgb.size == 0 or depth.shape != rgb.shape[:2]:
            # no frame (a camera that delivers nothing): the last result and its stamp hold
            discrete_state.get_mutable_vector(self._state).set_value(x)
            return
        tic = time.perf_counter()
        r = self.vo.process(context.get_time(), rgb, depth)
        self.frame_ms.append(1e3 * (time.perf_counter() - tic))
        x[0], x[1], x[2], x[10] = (
            context.get_time(),
            float(r.tracked),
            float(r.state == "lost"),
            r.inliers,
        )
        if r.tracked:
            p, q = pose_to_pq(matrix_to_pose(r.X_WB))
            x[3:6], x[6:10] = p, q
        discrete_state.get_mutable_vector(self._state).set_value(x)
