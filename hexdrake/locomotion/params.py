"""Parameters of the tripod motion gait (thesis 5.3) and the leg geometry of the PhantomX Mark II."""

from dataclasses import dataclass


@dataclass
class GaitParams:
    cycle_time: float = 1.4  # s, one full tripod cycle (two steps)
    duty_factor: float = 0.5  # fraction of the cycle a leg is in stance (tripod: 0.5)
    step_height: float = 0.07  # m, swing apex above the stance line
    stance_width: float = 0.19  # m, lateral distance of the foot from the body centre line
    stance_height: float = 0.11  # m, body height above the feet
    ramp_time: float = 0.5  # s, smooth start and stop of the commanded velocity
    # --- added by the locomotion module ---
    swing_lift_fraction: float = 0.25  # of the swing spent lifting (and landing) before (after)
    # the foot moves horizontally, so it leaves and meets the ground nearly vertically
    swing_rise_fraction: float = 0.42  # of the swing to reach the apex (0.5: sine bell); lower
    # holds the apex longer, so the foot clears block edges
    stance_length: float = 0.16  # m, longitudinal distance of the front/rear feet from the centre
    max_forward_speed: float = 0.12  # m/s, commands are clipped to +-this
    max_yaw_rate: float = 0.5  # rad/s, commands are clipped to +-this
    control_period: float = 0.01  # s, gait and servo target update period (100 Hz)
    stop_tolerance: float = 0.002  # m, feet this close to neutral let the gait stop stepping
    # Feedback of the driver from the measured body attitude (IMU); 0 turns a loop off.
    level_gain: float = 2.0  # 1/s, integral gain from body roll/pitch to the foot-height slopes
    max_level_slope: float = 0.35  # dz/dx and dz/dy limit of the levelling (about 19 deg)
    heading_gain: float = 1.0  # 1/s, yaw-rate correction per rad of heading error
    # Stub reflex from the servos' measured angles (0 stub_lift turns it off).
    stub_threshold: float = 0.012  # m, a swing foot this far behind its target has stubbed
    stub_lift: float = 0.02  # m, extra swing height after a stub
