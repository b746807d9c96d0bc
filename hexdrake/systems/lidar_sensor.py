"""LidarSensor: the rotating SICK LMS151 (issue 12), simulated by ray casting against the world's
heightfield (and roof) in hexdrake.terrain.raycast.

Input `X_WB` (the true body pose). At the scan rate (50 Hz) it casts one scan of the mount's
current servo angle and adds it, stamped with its time and angle, to the sweep being taken;
after scans_per_sweep scans the sweep is complete and published on `lidar_sweep` (a
LidarSweep, until the next one completes). Returns are capped at min(max_range, sensor_range),
noisy by range_sigma plus a per-run bias within +-systematic_error (seeded).
"""

import copy
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from hexdrake.localization.lidar import LidarParams, LidarSweep, empty_sweep, simulate_scan
from hexdrake.terrain.raycast import cast_rays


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
        self.DeclareAbstractInputPort("X_WB", AbstractValue.Make(RigidTransform()))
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

    def cast(self, origins, dirs, max_range):
        return cast_rays(self._terrain, origins, dirs, max_range, ceiling=self._ceiling)

    def _scan(self, context, state):
        t = context.get_time()
        X_WB = self.get_input_port(0).Eval(context).GetAsMatrix4()
        phi = self.params.servo_angle(t)
        t0 = time.perf_counter()
        r = simulate_scan(self.params, self.cast, X_WB, self._p_BS, phi, self._max_range,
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
