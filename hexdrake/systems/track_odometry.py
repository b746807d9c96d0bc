"""TrackOdometry: the tracked robot's wheel-encoder odometry (issue 12).

Samples at `rate_hz` the body's no-slip twist [v, w] from the wheel speeds (skid_steer.
track_odometry): at the dynamic fidelity from the plant's wheel joint velocities (input
`plant_state`, the plant's whole state), at the kinematic fidelity from `velocity_command` (the
wheels hold their targets there). The reading gets a per-run scale error and white noise
(TrackOdometryParams, seeded). Outputs `track_twist` [v, w] and `track_stamp` [s].
"""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from hexdrake.locomotion.skid_steer import TrackedParams, body_twist, track_odometry, track_speeds


class TrackOdometry(LeafSystem):
    def __init__(self, params: TrackedParams, plant=None, model=None):
        super().__init__()
        o = params.odometry
        o.validate()
        self.params = params
        self._rng = np.random.default_rng(o.seed)
        self._scale = 1.0 + float(self._rng.normal(0.0, o.scale_error_sigma))
        self._plant = plant
        if plant is None:
            self._in = self.DeclareVectorInputPort("velocity_command", 2)
        else:
            nq = plant.num_positions()
            idx = []
            for side in ("left", "right"):
                for k in range(params.wheels_per_side):
                    j = plant.GetJointByName(f"wheel_{side}_{k}_axle", model)
                    idx.append(nq + j.velocity_start())
            self._wheel_idx = np.array(idx)
            self._in = self.DeclareVectorInputPort(
                "plant_state", plant.num_positions() + plant.num_velocities()
            )
        self._state = self.DeclareDiscreteState(BasicVector(np.array([-1.0, 0.0, 0.0])))
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / o.rate_hz, 0.0, self._update)
        tick = {self.discrete_state_ticket(self._state)}
        self.DeclareVectorOutputPort(
            "track_twist", 2, lambda c, out: out.SetFromVector(self._x(c)[1:3]),
            prerequisites_of_calc=tick,
        )  # fmt: skip
        self.DeclareVectorOutputPort(
            "track_stamp", 1, lambda c, out: out.SetAtIndex(0, self._x(c)[0]),
            prerequisites_of_calc=tick,
        )  # fmt: skip

    def _x(self, context) -> np.ndarray:
        return context.get_discrete_state(self._state).get_value()

    def true_twist(self, context) -> tuple[float, float]:
        """The no-slip twist of the wheels' speeds now, before the sensor's errors."""
        u = self._in.Eval(context)
        if self._plant is None:
            return body_twist(*track_speeds(u, self.params), self.params)
        return track_odometry(np.asarray(u)[self._wheel_idx], self.params)

    def _update(self, context, discrete_state):
        v, w = self.true_twist(context)
        s = self.params.odometry.speed_noise_sigma
        n = self._rng.normal(0.0, s, 2) if s > 0 else np.zeros(2)
        # the turn rate's noise: the speed noise of the two tracks over the gauge
        n[1] *= np.sqrt(2.0) / self.params.gauge
        z = np.array([context.get_time(), self._scale * v + n[0], self._scale * w + n[1]])
        discrete_state.get_mutable_vector(self._state).set_value(z)
