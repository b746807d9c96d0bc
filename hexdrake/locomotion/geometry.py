"""Geometry of the PhantomX Mark II hexapod (thesis 5.3): body, leg mounts, link lengths, limits.

One source of truth shared by the SDF generator (models/make_hexapod.py) and the closed-form leg
kinematics, so the model and the gait can never disagree about where a leg is.
"""

from dataclasses import dataclass, field

import numpy as np

LEG_NAMES: tuple[str, ...] = ("lf", "lm", "lr", "rf", "rm", "rr")
JOINT_KINDS: tuple[str, ...] = ("coxa", "femur", "tibia")
# Tripod groups: each group is a stable triangle (front and rear of one side, middle of the other).
TRIPOD_A: tuple[str, ...] = ("lf", "rm", "lr")
TRIPOD_B: tuple[str, ...] = ("rf", "lm", "rr")


def joint_names() -> list[str]:
    """The 18 joint names in the canonical order used by every hexdrake joint vector."""
    return [f"{leg}_{kind}" for leg in LEG_NAMES for kind in JOINT_KINDS]


@dataclass(frozen=True)
class LegMount:
    """Where a leg's coxa joint sits on the body: position in B [m] and yaw of the leg frame L."""

    name: str
    p_BL: tuple[float, float, float]  # m, coxa joint position in the body frame B
    yaw: float  # rad, rotation of L about z_B; x_L points outward along the neutral leg


def _default_mounts() -> tuple[LegMount, ...]:
    # PhantomX Mark II plate, 18 x 10 cm: corner legs at 45 deg, middle legs straight out.
    c = np.pi / 4
    return (
        LegMount("lf", (0.080, 0.045, 0.0), c),
        LegMount("lm", (0.000, 0.055, 0.0), 2 * c),
        LegMount("lr", (-0.080, 0.045, 0.0), 3 * c),
        LegMount("rf", (0.080, -0.045, 0.0), -c),
        LegMount("rm", (0.000, -0.055, 0.0), -2 * c),
        LegMount("rr", (-0.080, -0.045, 0.0), -3 * c),
    )


@dataclass(frozen=True)
class HexapodGeometry:
    """Dimensions, joint limits and actuator data of the PhantomX Mark II with the sensor rig.

    Joint conventions, in the leg frame L (origin at the coxa joint, x_L outward, z_L up):
    coxa q1 turns the leg about z_L (positive counter-clockwise seen from above); femur q2 and
    tibia q3 are elevation angles, positive lifting the link; q = 0 is the leg stretched
    horizontally. The knee of a standing leg is therefore up with q2 > 0 and q3 < 0.
    """

    body_size: tuple[float, float, float] = (0.18, 0.10, 0.03)  # m, x (length), y, z (plates)
    coxa_length: float = 0.052  # m, thesis 5.3
    femur_length: float = 0.066  # m
    tibia_length: float = 0.133  # m, femur joint axis to the centre of the foot sphere
    foot_radius: float = 0.010  # m, rubber tip
    mounts: tuple[LegMount, ...] = field(default_factory=_default_mounts)
    # AX-12A travel is 300 deg about the servo's neutral; the frame's stops narrow it to these.
    coxa_limits: tuple[float, float] = (-1.30, 1.30)  # rad
    femur_limits: tuple[float, float] = (-2.00, 2.00)  # rad
    tibia_limits: tuple[float, float] = (-2.75, 0.30)  # rad
    servo_effort: float = 1.5  # N m, AX-12A stall torque at 12 V
    servo_speed: float = 59.0 * 2.0 * np.pi / 60.0  # rad/s, AX-12A no-load speed (59 rpm)
    total_mass: float = 2.75  # kg, robot with the sensor rig (thesis 5.3)

    def mount(self, leg: str) -> LegMount:
        for m in self.mounts:
            if m.name == leg:
                return m
        raise ValueError(f"unknown leg '{leg}'; legs are {', '.join(LEG_NAMES)}")

    @property
    def lower_limits(self) -> np.ndarray:
        """(18,) lower joint limits in joint_names() order."""
        one = [self.coxa_limits[0], self.femur_limits[0], self.tibia_limits[0]]
        return np.array(one * len(LEG_NAMES))

    @property
    def upper_limits(self) -> np.ndarray:
        one = [self.coxa_limits[1], self.femur_limits[1], self.tibia_limits[1]]
        return np.array(one * len(LEG_NAMES))


PHANTOMX = HexapodGeometry()
