"""Writes hexdrake/models/hexapod.sdf (models/hexapod.sdf links there): the PhantomX Mark II
hexapod with its sensor rig (thesis 5.3).

Dimensions, joint limits and servo data come from hexdrake.locomotion.geometry, the single source
the leg kinematics also use. Each link is a few solid primitives with masses from the robot's
parts; the generator computes every link's centre of mass and rotational inertia from them
(parallel-axis theorem), so no inertia is a placeholder. Run `python models/make_hexapod.py`
after changing the geometry; tests check that the committed SDF matches this script's output.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from hexdrake.locomotion.geometry import LEG_NAMES, PHANTOMX, HexapodGeometry  # noqa: E402
from hexdrake.locomotion.params import GaitParams  # noqa: E402

OUT = Path(__file__).resolve().parent.parent / "hexdrake" / "models" / "hexapod.sdf"

# --- masses of the parts, kg (PhantomX Mark II with the thesis's sensor rig, 2.75 kg total) ---
AX12A_MASS = 0.0546  # kg, one Dynamixel AX-12A
COXA_LINK_MASS = 0.070  # femur servo + coxa bracket
FEMUR_LINK_MASS = 0.080  # tibia servo + femur brackets
TIBIA_LINK_MASS = 0.045  # tibia plate
FOOT_MASS = 0.005  # rubber tip
D435_MASS = 0.072  # Intel RealSense D435 (thesis 5.3.1)
T265_MASS = 0.055  # Intel RealSense T265
MAST_MASS = 0.020  # sensor mast and brackets

# --- sensor rig geometry, m (B frame) ---
D435_SIZE = (0.025, 0.090, 0.025)  # depth x width x height
T265_SIZE = (0.0125, 0.108, 0.0245)
P_B_D435 = (0.095, 0.0, 0.085)  # optical centre of the D435
P_B_T265 = (0.100, 0.0, 0.040)  # optical centre of the T265
D435_VFOV = np.deg2rad(58.0)  # depth vertical field of view
GROUND_SEEN_FROM = 0.30  # m ahead of the body origin: lower edge of the D435 view on flat ground
MAST_SIZE = (0.015, 0.015, 0.070)

# --- contact ---
FOOT_MODULUS = 2.0e6  # Pa, compliant-hydroelastic rubber foot
SHELL_MODULUS = 1.0e6  # Pa, body and leg links (so a fall or belly landing is real contact)
DISSIPATION = 2.0  # s/m, Hunt-Crossley
RELAXATION_TIME = 0.01  # s, SAP's linear dissipation model
MU = 0.9  # rubber on wood / concrete
FOOT_RESOLUTION = 0.015  # m, hydroelastic mesh resolution hint of the foot sphere

# --- actuators (AX-12A) ---
KP = 25.0  # N m/rad: saturates at the 1.5 N m stall torque after ~3.4 deg of error
KD = 0.30  # N m s/rad
GEAR_RATIO = 254.0  # AX-12A reduction
ROTOR_INERTIA = 1.5e-8  # kg m^2, coreless motor estimate; reflected ~1e-3 kg m^2 at the joint

COLOURS = {
    "body": (0.15, 0.15, 0.17, 1.0),
    "servo": (0.08, 0.08, 0.08, 1.0),
    "bracket": (0.75, 0.75, 0.78, 1.0),
    "foot": (0.9, 0.4, 0.1, 1.0),
    "sensor": (0.3, 0.3, 0.35, 1.0),
}


@dataclass
class Part:
    """A solid primitive of a link: kind box (size) / cylinder_x / sphere, placed at p in L."""

    kind: str
    dims: tuple
    mass: float
    p: tuple
    colour: str
    collide: bool = True
    name: str = ""

    def inertia_about_own_com(self) -> np.ndarray:
        m = self.mass
        if self.kind == "box":
            a, b, c = self.dims
            return m / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
        if self.kind == "capsule_x":  # solid cylinder approximation, axis along x
            r, length = self.dims
            ia = 0.5 * m * r * r
            it = m * (3 * r * r + length * length) / 12.0
            return np.diag([ia, it, it])
        if self.kind == "sphere":
            (r,) = self.dims
            return np.eye(3) * 0.4 * m * r * r
        raise ValueError(self.kind)


def composite_inertia(parts: list[Part]) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, centre of mass and rotational inertia about the COM of a set of parts."""
    m = sum(p.mass for p in parts)
    com = sum(p.mass * np.asarray(p.p) for p in parts) / m
    inertia = np.zeros((3, 3))
    for p in parts:
        d = np.asarray(p.p) - com
        inertia += p.inertia_about_own_com() + p.mass * (d @ d * np.eye(3) - np.outer(d, d))
    return m, com, inertia


def rpy_from_R(R: np.ndarray) -> tuple[float, float, float]:
    """SDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation matrix."""
    pitch = np.arcsin(-np.clip(R[2, 0], -1, 1))
    roll = np.arctan2(R[2, 1], R[2, 2])
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return float(roll), float(pitch), float(yaw)


def optical_R_BC(pitch_down: float) -> np.ndarray:
    """Drake camera frame (+z optical axis, +x right, +y down) looking forward, pitched down."""
    R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns: x_C y_C z_C
    c, s = np.cos(pitch_down), np.sin(pitch_down)
    Ry = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # positive pitches x_B down
    return Ry @ R0


def d435_pitch(stance_height: float) -> float:
    """Downward pitch of the D435 so the lower edge of its view meets the ground GROUND_SEEN_FROM
    ahead of the body origin when the robot stands at its nominal height."""
    h = stance_height + P_B_D435[2]
    depression = np.arctan2(h, GROUND_SEEN_FROM - P_B_D435[0])
    return float(depression - D435_VFOV / 2.0)


def _f(x: float) -> str:
    return f"{x:.10g}"


def _pose(p, rpy=(0.0, 0.0, 0.0)) -> str:
    return " ".join(_f(v) for v in (*p, *rpy))


def _geometry(part: Part) -> str:
    if part.kind == "box":
        return f"<box><size>{' '.join(_f(v) for v in part.dims)}</size></box>"
    if part.kind == "capsule_x":
        r, length = part.dims
        return f"<capsule><radius>{_f(r)}</radius><length>{_f(length)}</length></capsule>"
    if part.kind == "sphere":
        return f"<sphere><radius>{_f(part.dims[0])}</radius></sphere>"
    raise ValueError(part.kind)


def _part_rpy(part: Part) -> tuple:
    # SDF capsules run along z; ours run along the link's x axis.
    return (0.0, np.pi / 2, 0.0) if part.kind == "capsule_x" else (0.0, 0.0, 0.0)


def _proximity(part: Part) -> str:
    is_foot = part.kind == "sphere"
    modulus = FOOT_MODULUS if is_foot else SHELL_MODULUS
    hint = f"<drake:mesh_resolution_hint>{_f(FOOT_RESOLUTION)}</drake:mesh_resolution_hint>"
    return (
        "<drake:proximity_properties>"
        "<drake:compliant_hydroelastic/>"
        f"<drake:hydroelastic_modulus>{_f(modulus)}</drake:hydroelastic_modulus>"
        f"{hint if part.kind != 'box' else ''}"
        f"<drake:hunt_crossley_dissipation>{_f(DISSIPATION)}</drake:hunt_crossley_dissipation>"
        f"<drake:relaxation_time>{_f(RELAXATION_TIME)}</drake:relaxation_time>"
        f"<drake:mu_dynamic>{_f(MU)}</drake:mu_dynamic>"
        f"<drake:mu_static>{_f(MU)}</drake:mu_static>"
        "</drake:proximity_properties>"
    )


def _link(name: str, pose: str, parts: list[Part], indent: str = "    ") -> str:
    m, com, inertia = composite_inertia(parts)
    lines = [f'{indent}<link name="{name}">']
    if pose:
        lines.append(f"{indent}  {pose}")
    lines += [
        f"{indent}  <inertial>",
        f"{indent}    <pose>{_pose(com)}</pose>",
        f"{indent}    <mass>{_f(m)}</mass>",
        f"{indent}    <inertia><ixx>{_f(inertia[0, 0])}</ixx><ixy>{_f(inertia[0, 1])}</ixy>"
        f"<ixz>{_f(inertia[0, 2])}</ixz><iyy>{_f(inertia[1, 1])}</iyy>"
        f"<iyz>{_f(inertia[1, 2])}</iyz><izz>{_f(inertia[2, 2])}</izz></inertia>",
        f"{indent}  </inertial>",
    ]
    for k, part in enumerate(parts):
        tag = part.name or f"{part.kind}{k}"
        rgba = " ".join(_f(v) for v in COLOURS[part.colour])
        lines.append(
            f'{indent}  <visual name="{tag}_visual"><pose>{_pose(part.p, _part_rpy(part))}</pose>'
            f"<geometry>{_geometry(part)}</geometry>"
            f"<material><diffuse>{rgba}</diffuse></material></visual>"
        )
        if part.collide:
            lines.append(
                f'{indent}  <collision name="{tag}_collision">'
                f"<pose>{_pose(part.p, _part_rpy(part))}</pose>"
                f"<geometry>{_geometry(part)}</geometry>{_proximity(part)}</collision>"
            )
    lines.append(f"{indent}</link>")
    return "\n".join(lines)


def _joint(name: str, parent: str, child: str, limits: tuple, geom: HexapodGeometry, axis) -> str:
    return (
        f'    <joint name="{name}" type="revolute">\n'
        f"      <parent>{parent}</parent><child>{child}</child>\n"
        f"      <axis><xyz>{' '.join(_f(v) for v in axis)}</xyz>\n"
        f"        <limit><lower>{_f(limits[0])}</lower><upper>{_f(limits[1])}</upper>"
        f"<effort>{_f(geom.servo_effort)}</effort><velocity>{_f(geom.servo_speed)}</velocity>"
        "</limit>\n"
        "        <dynamics><damping>0.0</damping></dynamics>\n"
        "      </axis>\n"
        f'      <drake:controller_gains p="{_f(KP)}" d="{_f(KD)}"/>\n'
        f"      <drake:rotor_inertia>{_f(ROTOR_INERTIA)}</drake:rotor_inertia>\n"
        f"      <drake:gear_ratio>{_f(GEAR_RATIO)}</drake:gear_ratio>\n"
        "    </joint>"
    )


def body_parts(geom: HexapodGeometry) -> list[Part]:
    n_legs = len(LEG_NAMES)
    leg_mass = COXA_LINK_MASS + FEMUR_LINK_MASS + TIBIA_LINK_MASS + FOOT_MASS
    rig_mass = D435_MASS + T265_MASS + MAST_MASS
    core_mass = geom.total_mass - n_legs * leg_mass - rig_mass  # plates, 6 coxa servos, battery
    if core_mass <= 0:
        raise ValueError("leg and rig masses exceed the total mass")
    sx, sy, sz = geom.body_size
    mast_p = (P_B_D435[0] - 0.02, 0.0, sz / 2 + MAST_SIZE[2] / 2)
    return [
        Part("box", geom.body_size, core_mass, (0.0, 0.0, 0.0), "body", name="plates"),
        Part("box", MAST_SIZE, MAST_MASS, mast_p, "bracket", collide=False, name="mast"),
        Part("box", D435_SIZE, D435_MASS, P_B_D435, "sensor", name="d435"),
        Part("box", T265_SIZE, T265_MASS, P_B_T265, "sensor", name="t265"),
    ]


def leg_parts(geom: HexapodGeometry) -> tuple[list[Part], list[Part], list[Part]]:
    l1, l2, l3, r = geom.coxa_length, geom.femur_length, geom.tibia_length, geom.foot_radius
    coxa = [Part("box", (l1, 0.032, 0.038), COXA_LINK_MASS, (l1 / 2, 0.0, 0.0), "servo")]
    femur = [Part("box", (l2, 0.024, 0.034), FEMUR_LINK_MASS, (l2 / 2, 0.0, 0.0), "bracket")]
    # The tibia shell stops short of the foot so only the foot sphere touches the ground when
    # standing; the shell still collides in a fall.
    tib_len = l3 - 0.035
    tibia = [
        Part("capsule_x", (0.008, tib_len), TIBIA_LINK_MASS, (tib_len / 2 + 0.005, 0, 0), "servo"),
        Part("sphere", (r,), FOOT_MASS, (l3, 0.0, 0.0), "foot", name="foot"),
    ]
    return coxa, femur, tibia


def make_sdf(geom: HexapodGeometry = PHANTOMX, gait: GaitParams | None = None) -> str:
    gait = gait or GaitParams()
    pitch = d435_pitch(gait.stance_height)
    rgbd_rpy = rpy_from_R(optical_R_BC(pitch))
    track_rpy = rpy_from_R(optical_R_BC(0.0))
    out = [
        '<?xml version="1.0"?>',
        "<!-- Generated by models/make_hexapod.py; edit that script, not this file. -->",
        '<sdf version="1.9" xmlns:drake="http://drake.mit.edu">',
        '  <model name="hexapod">',
        _link("body", "", body_parts(geom)),
        f'    <frame name="rgbd_optical" attached_to="body">'
        f"<pose>{_pose(P_B_D435, rgbd_rpy)}</pose></frame>",
        f'    <frame name="tracking_optical" attached_to="body">'
        f"<pose>{_pose(P_B_T265, track_rpy)}</pose></frame>",
        '    <frame name="imu" attached_to="body"><pose>0 0 0 0 0 0</pose></frame>',
    ]
    coxa, femur, tibia = leg_parts(geom)
    z_axis, lift_axis = (0.0, 0.0, 1.0), (0.0, -1.0, 0.0)  # -y: positive angles lift the link
    for leg in LEG_NAMES:
        m = geom.mount(leg)
        out.append(_link(f"{leg}_coxa_link", f"<pose>{_pose(m.p_BL, (0, 0, m.yaw))}</pose>", coxa))
        out.append(
            _link(
                f"{leg}_femur_link",
                f'<pose relative_to="{leg}_coxa_link">{_pose((geom.coxa_length, 0, 0))}</pose>',
                femur,
            )
        )
        out.append(
            _link(
                f"{leg}_tibia_link",
                f'<pose relative_to="{leg}_femur_link">{_pose((geom.femur_length, 0, 0))}</pose>',
                tibia,
            )
        )
        out.append(
            f'    <frame name="{leg}_foot" attached_to="{leg}_tibia_link">'
            f"<pose>{_pose((geom.tibia_length, 0, 0))}</pose></frame>"
        )
    for leg in LEG_NAMES:
        out.append(
            _joint(f"{leg}_coxa", "body", f"{leg}_coxa_link", geom.coxa_limits, geom, z_axis)
        )
        out.append(
            _joint(
                f"{leg}_femur",
                f"{leg}_coxa_link",
                f"{leg}_femur_link",
                geom.femur_limits,
                geom,
                lift_axis,
            )
        )
        out.append(
            _joint(
                f"{leg}_tibia",
                f"{leg}_femur_link",
                f"{leg}_tibia_link",
                geom.tibia_limits,
                geom,
                lift_axis,
            )
        )
    out += ["  </model>", "</sdf>", ""]
    return "\n".join(out)


def main() -> None:
    OUT.write_text(make_sdf())
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
