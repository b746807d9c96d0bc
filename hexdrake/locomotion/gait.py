"""Tripod motion gait driven by a body velocity command [v_forward, w_yaw] (thesis 5.3).

As in the thesis's motion gait, curves for the leg endpoints are generated first and the servo
angles follow by inverse kinematics. Two tripods (lf, rm, lr) and (rf, lm, rr) alternate. A
stance foot stays fixed on the ground: in the body frame it moves exactly opposite to the
commanded body twist (a straight line for v alone, an arc when turning), so the stride length is
v * duty_factor * cycle_time and the body speed equals the command when the feet do not slip. A
swing foot lifts, moves to the foothold that puts it at its neutral position at mid-stance, and
lands; the command is rate-limited (ramp_time) for smooth starts and stops, and the gait stops
stepping once the command is zero and all feet are back at their neutral footholds.
"""

from dataclasses import dataclass, field

import numpy as np

from hexdrake.locomotion.geometry import LEG_NAMES, PHANTOMX, TRIPOD_A, HexapodGeometry
from hexdrake.locomotion.kinematics import body_ik_clipped
from hexdrake.locomotion.params import GaitParams

_LIFT_FRACTION = 0.25  # default GaitParams.swing_lift_fraction
_EPS_CMD = 1e-4  # m/s or rad/s below which a smoothed command counts as zero


def _smoothstep5(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk 0->1 profile with zero velocity and acceleration at both ends."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def swing_height(sigma: np.ndarray, step_height: float, rise: float = 0.5) -> np.ndarray:
    """Foot height above the stance line over the swing progress sigma in [0, 1].

    The foot rises during the first `rise` of the swing and comes down during the last `rise`
    (a sine bell for rise = 0.5; smaller values hold the apex, to clear block edges).
    """
    sigma = np.clip(sigma, 0.0, 1.0)
    if rise >= 0.5:
        return step_height * np.sin(np.pi * sigma)
    up = np.sin(0.5 * np.pi * np.clip(sigma / rise, 0.0, 1.0))
    down = np.sin(0.5 * np.pi * np.clip((1.0 - sigma) / rise, 0.0, 1.0))
    return step_height * np.minimum(up, down)


def swing_progress_xy(sigma: np.ndarray, lift: float = _LIFT_FRACTION) -> np.ndarray:
    """Horizontal progress 0->1 of a swing foot from lift-off to touchdown."""
    return _smoothstep5((np.asarray(sigma) - lift) / (1.0 - 2.0 * lift))


def unicycle_displacement(v: float, w: float, tau: np.ndarray | float) -> np.ndarray:
    """Displacement (..., 2) of a body moving at (v, w) for time tau, in its initial frame."""
    tau = np.asarray(tau, dtype=float)
    wt = w * tau
    if abs(w) < 1e-9:
        return np.stack([v * tau, 0.5 * v * w * tau * tau], axis=-1)
    return np.stack([v / w * np.sin(wt), v / w * (1.0 - np.cos(wt))], axis=-1)


def ground_point_in_body(p_xy: np.ndarray, v: float, w: float, tau: float) -> np.ndarray:
    """Where a ground-fixed point at p_xy (..., 2) in the body frame appears after time tau."""
    d = unicycle_displacement(v, w, tau)
    c, s = np.cos(-w * tau), np.sin(-w * tau)
    q = np.asarray(p_xy, dtype=float) - d
    return np.stack([c * q[..., 0] - s * q[..., 1], s * q[..., 0] + c * q[..., 1]], axis=-1)


@dataclass
class GaitState:
    """Everything the gait remembers between updates (packable into a Drake discrete state)."""

    phase: float  # cycle phase in [0, 1)
    walking: bool  # False while standing still with all feet at neutral
    command: np.ndarray  # (2,) rate-limited [v_forward m/s, w_yaw rad/s]
    feet_B: np.ndarray  # (6, 3) foot-sphere centre targets in the body frame, m
    liftoff_B: np.ndarray  # (6, 3) where each swing started, m
    tilt: np.ndarray = field(default_factory=lambda: np.zeros(2))  # foot-height slopes dz/dx, dz/dy
    yaw_ref: float = 0.0  # rad, heading the yaw-rate command has integrated to
    yaw_ref_valid: bool = False  # yaw_ref has been set from a measured heading
    stub: np.ndarray = field(default_factory=lambda: np.zeros(6))  # 1 = swing foot stubbed

    SIZE = 4 + 18 + 18 + 4 + 6

    def to_vector(self) -> np.ndarray:
        return np.concatenate(
            [
                [self.phase, float(self.walking)],
                self.command,
                self.feet_B.reshape(-1),
                self.liftoff_B.reshape(-1),
                self.tilt,
                [self.yaw_ref, float(self.yaw_ref_valid)],
                self.stub,
            ]
        )

    @staticmethod
    def from_vector(x: np.ndarray) -> "GaitState":
        x = np.asarray(x, dtype=float)
        if x.shape != (GaitState.SIZE,):
            raise ValueError(f"GaitState.from_vector: expected shape ({GaitState.SIZE},)")
        return GaitState(
            phase=float(x[0]),
            walking=bool(x[1] > 0.5),
            command=x[2:4].copy(),
            feet_B=x[4:22].reshape(6, 3).copy(),
            liftoff_B=x[22:40].reshape(6, 3).copy(),
            tilt=x[40:42].copy(),
            yaw_ref=float(x[42]),
            yaw_ref_valid=bool(x[43] > 0.5),
            stub=x[44:50].copy(),
        )


class TripodGait:
    """Leg-endpoint curves of the tripod gait and their joint angles."""

    def __init__(self, params: GaitParams | None = None, geom: HexapodGeometry = PHANTOMX):
        p = params or GaitParams()
        if p.cycle_time <= 0:
            raise ValueError(f"GaitParams.cycle_time must be positive (s), got {p.cycle_time}")
        if not 0.5 <= p.duty_factor < 1.0:
            raise ValueError(
                f"GaitParams.duty_factor must be in [0.5, 1) for a tripod gait, got {p.duty_factor}"
            )
        if p.step_height < 0 or p.stance_height <= 0 or p.ramp_time < 0:
            raise ValueError(
                "GaitParams: step_height >= 0, stance_height > 0 and ramp_time >= 0 expected"
            )
        self.params = p
        self.geom = geom
        self.offsets = np.array([0.0 if leg in TRIPOD_A else 0.5 for leg in LEG_NAMES])
        z = self.stance_z
        sx = {"f": p.stance_length, "m": 0.0, "r": -p.stance_length}
        sy = {"l": p.stance_width, "r": -p.stance_width}
        self.neutral_B = np.array([[sx[leg[1]], sy[leg[0]], z] for leg in LEG_NAMES])
        _, ok = body_ik_clipped(self.neutral_B, geom)
        if not np.all(ok):
            bad = [leg for leg, k in zip(LEG_NAMES, ok, strict=True) if not k]
            raise ValueError(
                f"GaitParams: neutral footholds of legs {bad} are out of reach; check "
                "stance_width, stance_length and stance_height"
            )

    @property
    def stance_z(self) -> float:
        """Height of a stance foot-sphere centre in the body frame (the body is above the feet)."""
        return -self.params.stance_height + self.geom.foot_radius

    @property
    def stance_duration(self) -> float:
        return self.params.duty_factor * self.params.cycle_time

    def initial_state(self) -> GaitState:
        return GaitState(
            phase=0.0,
            walking=False,
            command=np.zeros(2),
            feet_B=self.neutral_B.copy(),
            liftoff_B=self.neutral_B.copy(),
        )

    def leg_phase(self, phase: float) -> np.ndarray:
        """Per-leg phase psi in [0, 1): stance while psi < duty_factor, then swing."""
        return np.mod(phase + self.offsets, 1.0)

    def in_stance(self, phase: float) -> np.ndarray:
        return self.leg_phase(phase) < self.params.duty_factor

    def swing_sigma(self, phase: float) -> np.ndarray:
        """Swing progress in [0, 1] per leg (0 for stance legs)."""
        beta = self.params.duty_factor
        psi = self.leg_phase(phase)
        return np.where(psi < beta, 0.0, (psi - beta) / (1.0 - beta))

    def clip_command(self, command) -> np.ndarray:
        c = np.asarray(command, dtype=float).reshape(-1)
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise ValueError(f"velocity command must be finite [v_forward, w_yaw], got {command}")
        p = self.params
        return np.array(
            [
                np.clip(c[0], -p.max_forward_speed, p.max_forward_speed),
                np.clip(c[1], -p.max_yaw_rate, p.max_yaw_rate),
            ]
        )

    def touchdown_xy(self, command: np.ndarray) -> np.ndarray:
        """Footholds (6, 2) in the body frame that reach neutral at mid-stance under command."""
        v, w = command
        return ground_point_in_body(self.neutral_B[:, :2], v, w, -0.5 * self.stance_duration)

    def step(
        self,
        state: GaitState,
        command,
        dt: float,
        attitude: np.ndarray | None = None,
        feet_measured_B: np.ndarray | None = None,
    ) -> GaitState:
        """Advances the gait by dt under the (raw) velocity command.

        attitude = measured body [roll, pitch, yaw] (rad, e.g. from the IMU) turns on the two
        feedback loops of the driver (each off when its gain is 0): levelling, which tilts the
        plane of the foot heights against the body's roll and pitch, and heading hold, which
        closes the yaw-rate command on the measured heading. Without it the gait is open loop.

        feet_measured_B (6, 3), the feet from the servos' measured angles (forward kinematics),
        turns on the stub reflex: a swing foot held back more than stub_threshold from its
        target (by a block's side) is lifted by stub_lift more for the rest of its swing, the
        servo-error feedback of thesis 5.3 [63].
        """
        p = self.params
        target = self.clip_command(command)
        cmd = state.command.copy()
        if p.ramp_time > 0:
            rate = np.array([p.max_forward_speed, p.max_yaw_rate]) / p.ramp_time * dt
            cmd += np.clip(target - cmd, -rate, rate)
        else:
            cmd = target
        moving = bool(np.any(np.abs(cmd) > _EPS_CMD))
        phase = state.phase
        walking = state.walking or moving
        at_boundary = False
        if walking:
            new_phase = phase + dt / p.cycle_time
            # Tripod switch points (all feet on the ground) are where the gait may stop.
            boundary = np.floor(phase * 2.0 + 1e-9) / 2.0 + 0.5
            if not moving and new_phase >= boundary - 1e-12:
                new_phase, at_boundary = boundary, True
            phase_next = float(np.mod(new_phase, 1.0))
        else:
            phase_next = phase
        was_stance = self.in_stance(phase)
        now_stance = self.in_stance(phase_next)
        sigma = self.swing_sigma(phase_next)
        feet = state.feet_B.copy()
        liftoff = state.liftoff_B.copy()
        tilt = state.tilt.copy()
        yaw_ref, yaw_ref_valid = state.yaw_ref, state.yaw_ref_valid
        v, w = cmd
        if attitude is not None:
            roll, pitch, yaw = (float(a) for a in np.asarray(attitude).reshape(3))
            # Levelling: nose down (pitch > 0) extends the front legs, left side up (roll > 0)
            # shortens the left legs.
            tilt += p.level_gain * dt * np.array([-pitch, roll])
            tilt = np.clip(tilt, -p.max_level_slope, p.max_level_slope)
            if p.heading_gain > 0:
                if not (walking and yaw_ref_valid):
                    yaw_ref, yaw_ref_valid = yaw, True
                error = np.angle(np.exp(1j * (yaw_ref - yaw)))
                w = float(np.clip(w + p.heading_gain * error, -p.max_yaw_rate, p.max_yaw_rate))
                yaw_ref += cmd[1] * dt
        td = self.touchdown_xy(np.array([v, w]))
        z0 = self.stance_z + tilt[0] * self.neutral_B[:, 0] + tilt[1] * self.neutral_B[:, 1]
        # Stance feet stay on the ground: they move opposite to the body's twist.
        keep = was_stance & now_stance
        feet[keep, :2] = ground_point_in_body(feet[keep, :2], v, w, dt)
        down = ~was_stance & now_stance  # touchdown during this step
        feet[down, :2] = td[down]
        feet[now_stance, 2] = z0[now_stance]
        # Swing feet: lift, move to the foothold that is neutral at mid-stance, land.
        up = was_stance & ~now_stance
        liftoff[up] = feet[up]
        stub = state.stub.copy()
        stub[up | now_stance] = 0.0
        if feet_measured_B is not None:
            lag = np.linalg.norm(np.asarray(feet_measured_B)[:, :2] - state.feet_B[:, :2], axis=1)
            stub[~now_stance & (lag > p.stub_threshold)] = 1.0
        swing = ~now_stance
        s_xy = swing_progress_xy(sigma[swing], p.swing_lift_fraction)[:, None]
        feet[swing, :2] = liftoff[swing, :2] + (td[swing] - liftoff[swing, :2]) * s_xy
        rise = p.swing_rise_fraction
        apex = p.step_height + p.stub_lift * stub[swing]
        feet[swing, 2] = z0[swing] + swing_height(sigma[swing], 1.0, rise) * apex
        if at_boundary:
            err = np.max(np.linalg.norm(feet[:, :2] - self.neutral_B[:, :2], axis=1))
            walking = bool(err > p.stop_tolerance)
        return GaitState(
            phase_next, walking, cmd, feet, liftoff, tilt, yaw_ref, yaw_ref_valid, stub
        )

    def joint_targets(self, state: GaitState) -> np.ndarray:
        """The 18 servo targets (joint_names order) for the state's foot targets.

        A foot target out of the workspace (a command beyond the gait's range) is clipped into
        the joint limits rather than raising, so the robot keeps standing.
        """
        q, _ = body_ik_clipped(state.feet_B, self.geom)
        return q
