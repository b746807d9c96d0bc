"""SweepDeskewer: motion-compensates the LIDAR's sweeps (issue 12).

Inputs `lidar_sweep` (LidarSweep) and `pose_estimate`. At the LIDAR's scan rate it records the
pose (the same instants the scans are taken at); `point_cloud` is the last complete sweep with
each scan's returns mapped to the world by the pose at that scan's time (interpolated in the
history), as a StampedCloud (stamp = the sweep's last scan time, points (N, 3) in W). A sweep with
no valid beam gives an empty cloud (counted in `empty_sweeps`).
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from hexdrake.localization.lidar import (
    LidarParams,
    empty_sweep,
    interpolate_poses,
    sweep_points_W,
)


@dataclass
class StampedCloud:
    stamp: float = -np.inf  # s
    points_W: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


class SweepDeskewer(LeafSystem):
    def __init__(self, params: LidarParams, p_BS):
        super().__init__()
        self._keep = 2 * params.scans_per_sweep() + 4  # poses kept: two sweeps
        self.empty_sweeps = 0
        self.DeclareAbstractInputPort(
            "lidar_sweep", AbstractValue.Make(empty_sweep(params, np.asarray(p_BS, float)))
        )
        self.DeclareAbstractInputPort("pose_estimate", AbstractValue.Make(RigidTransform()))
        self._history = self.DeclareAbstractState(
            AbstractValue.Make((np.zeros(0), np.zeros((0, 4, 4))))
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / params.scan_rate_hz, 0.0, self._record)
        self.DeclareAbstractOutputPort(
            "point_cloud",
            lambda: AbstractValue.Make(StampedCloud()),
            self._calc_cloud,
            prerequisites_of_calc={
                self.abstract_state_ticket(self._history),
                self.input_port_ticket(self.get_input_port(0).get_index()),
            },
        )

    def _record(self, context, state):
        X = self.GetInputPort("pose_estimate").Eval(context).GetAsMatrix4()
        t, poses = context.get_abstract_state(self._history).get_value()
        t = np.r_[t, context.get_time()][-self._keep :]
        poses = np.concatenate([poses, X[None]])[-self._keep :]
        state.get_mutable_abstract_state(self._history).set_value((t, poses))

    def _calc_cloud(self, context, output):
        sweep = self.GetInputPort("lidar_sweep").Eval(context)
        t, poses = context.get_abstract_state(self._history).get_value()
        if len(sweep.times) == 0 or len(t) == 0:
            output.set_value(StampedCloud())
            return
        pts = sweep_points_W(sweep, interpolate_poses(sweep.times, t, poses))
        if len(pts) == 0:
            self.empty_sweeps += 1
        output.set_value(StampedCloud(sweep.stamp, pts))
