"""Parameters of the tripod motion gait (thesis 5.3) and the leg geometry of the PhantomX Mark II."""

from dataclasses import dataclass


@dataclass
class GaitParams:
    cycle_time: float = 1.2  # s, one full tripod cycle (two steps)
    duty_factor: float = 0.5  # fraction of the cycle a leg is in stance (tripod: 0.5)
    step_height: float = 0.04  # m, swing apex above the stance line
    stance_width: float = 0.16  # m, lateral distance of the foot from the body centre line
    stance_height: float = 0.10  # m, body height above the feet
    ramp_time: float = 0.5  # s, smooth start and stop of the commanded velocity
