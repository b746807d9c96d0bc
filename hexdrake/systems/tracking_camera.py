"""T265-like tracking camera (thesis 4.2.3, 5.4): the embedded visual-inertial pose at 200 Hz.

Modelled as the true body pose corrupted by drift that grows with the distance travelled (scale
error, random walk, heading drift) and small noise; it never loses track, as the thesis found.
The estimate starts at the true pose (its frame is the world frame at start).
"""

from hexdrake.localization.params import TrackingCameraParams
from hexdrake.localization.sensor_models import (
    TRACKING_STATE,
    tracking_initial_state,
    tracking_step,
)
from hexdrake.systems.reference_localization import PoseSampler


class TrackingCamera(PoseSampler):
    """X_WB_true -> X_WB_tracking and tracking_stamp [s]."""

    def __init__(self, params: TrackingCameraParams):
        self.params = params
        super().__init__(
            "tracking", params.rate_hz, [0.0] * TRACKING_STATE, "X_WB_tracking", "tracking_stamp"
        )

    def _sample(self, k, p, q, extra, first):
        if first:
            extra = tracking_initial_state(p)
        return tracking_step(self.params, extra, p, q, k)
