"""Parameters of the tripod motion gait (thesis 5.3) and the leg geometry of the PhantomX Mark II."""

from dataclasses import dataclass


@dataclass
class GaitParams:
    cycle_time: float = 1.2  # s, one full tripod cycle (two steps)
    duty_factor: float = 0.5  # fraction of the cycle a leg is in stance (tripod: 0.5)
    step_height: float = 0.06  # m, swing apex above the stance line
    stance_width: float = 0.19  # m, lateral distance of the foot from the body centre line
    stance_height: float = 0.10  # m, body height above the feet
    ramp_time: float = 0.5  # s, smooth start and stop of the commanded velocity
    # --- added by the locomotion module ---
    stance_length: float = 0.16  # m, longitudinal distance of the front/rear feet from the centre
    max_forward_speed: float = 0.15  # m/s, commands are clipped to +-this
    max_yaw_rate: float = 0.6  # rad/s, commands are clipped to +-this
    control_period: float = 0.01  # s, gait and servo target update period (100 Hz)
    stop_tolerance: float = 0.002  # m, feet this close to neutral let the gait stop stepping
