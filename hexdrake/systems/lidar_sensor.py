"""LidarSensor: the rotating SICK LMS151 (issue 12), simulated by ray casting against the world's
heightfield (and roof) in hexdrake.terrain.raycast.

Input `X_WB` (the true body pose); optional input `other_robots`: the boxes of the other robots
in the world (an OtherRobots: their true poses and box half-sides; unconnected: none), which the
beams hit like the floor and the roof. At the scan rate (50 Hz) it casts one scan of the mount's
current servo angle and adds it, stamped with its time and angle, to the sweep being taken;
after scans_per_sweep scans the sweep is complete and published on `lidar_sweep` (a
LidarSweep, until the next one completes). Returns are capped at min(max_range, sensor_range),
noisy by range_sigma plus a per-run bias within +-systematic_error (seeded).
"""

import copy
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from hexdrake.localization.lidar import LidarParams, LidarSweep, empty_sweep, simulate_scan
from hexdrake.terrain.raycast import cast_rays


@dataclass(frozen=True)
class OtherRobots:
    """The value of LidarSensor's `other_robots` input: K robots as oriented boxes, each its
    body pose X_WB (K, 4, 4) and its box (centre p_BO (K, 3) in the body frame, half-sides
    (K, 3), m)."""

    X_WB: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    p_BO: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    half: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def boxes(self):
        """(X_WO (K, 4, 4), half-sides (K, 3)) for cast_rays."""
        X = np.array(self.X_WB, dtype=float).reshape(-1, 4, 4)
        p = np.asarray(self.p_BO, dtype=float).reshape(-1, 3)
        if len(p) != len(X):
            raise ValueError(f"OtherRobots: {len(X)} poses but {len(p)} box centres")
        X[:, :3, 3] += np.einsum("kij,kj->ki", X[:, :3, :3], p)
        return X, self.half


class _Taking:
    """The sweep in progress (lists) and the last complete one."""

    def __init__(self, last: LidarSweep):
        self.times: list = []
        self.servo: list = []
        self.ranges: list = []
        self.last = last

    def __deepcopy__(self, memo):
        """The lists copied, their arrays and the last sweep shared (never written in place):
        the Context copies this state twice around every scan."""
        new = copy.copy(self)
        new.times, new.servo, new.ranges = list(self.times), list(self.servo), list(self.ranges)
        memo[id(self)] = new
        return new


class LidarSensor(LeafSystem):
    def __init__(self, params: LidarParams, terrain, p_BS, sensor_range: float, ceiling=None):
        super().__init__()
        params.validate()
        self.params = params
        self._terrain = terrain
        self._ceiling = ceiling
        self._p_BS = np.asarray(p_BS, dtype=float)
        self._max_range = float(min(params.max_range, sensor_range))
        self._rng = np.random.default_rng(params.seed)
        noisy = params.range_sigma > 0 or params.systematic_error > 0
        self._noisy = noisy
        self._bias = float(self._rng.uniform(-1, 1) * params.systematic_error) if noisy else 0.0
        self.scan_ms: list[float] = []  # wall time of each scan's ray casting (figures)
        self._X_WB = self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
        self._others = self.DeclareAbstractInputPort(
            "other_robots", AbstractValue.Make(OtherRobots())
        )
        self._state = self.DeclareAbstractState(
            AbstractValue.Make(_Taking(empty_sweep(params, self._p_BS)))
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / params.scan_rate_hz, 0.0, self._scan)
        self.DeclareAbstractOutputPort(
            "lidar_sweep",
            lambda: AbstractValue.Make(empty_sweep(params, self._p_BS)),
            self._calc_sweep,
            prerequisites_of_calc={self.abstract_state_ticket(self._state)},
        )

    def cast(self, origins, dirs, max_range, boxes=None):
        return cast_rays(self._terrain, origins, dirs, max_range, ceiling=self._ceiling,
                         boxes=boxes)  # fmt: skip

    def _scan(self, context, state):
        t = context.get_time()
        X_WB = self._X_WB.Eval(context).GetAsMatrix4()
        boxes = None
        if self._others.HasValue(context):
            others = self._others.Eval(context)
            if len(others.half):
                boxes = others.boxes()
        phi = self.params.servo_angle(t)
        t0 = time.perf_counter()

        def cast(o, d, m):
            return self.cast(o, d, m, boxes)

        r = simulate_scan(self.params, cast, X_WB, self._p_BS, phi, self._max_range,
                          self._rng if self._noisy else None, self._bias)  # fmt: skip
        self.scan_ms.append((time.perf_counter() - t0) * 1e3)
        old = context.get_abstract_state(self._state).get_value()
        new = copy.copy(old)
        new.times, new.servo, new.ranges = old.times + [t], old.servo + [phi], old.ranges + [r]
        if len(new.times) >= self.params.scans_per_sweep():
            new.last = LidarSweep(np.array(new.times), np.array(new.servo),
                                  np.array(new.ranges), self.params.beam_angles(), self._p_BS)  # fmt: skip
            new.times, new.servo, new.ranges = [], [], []
        state.get_mutable_abstract_state(self._state).set_value(new)

    def _calc_sweep(self, context, output):
        output.set_value(context.get_abstract_state(self._state).get_value().last)
