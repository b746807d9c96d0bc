"""Writes hexdrake/models/tracked.sdf: the tracked robot of issue 12 (a small SubT-class
platform, hexdrake.locomotion.skid_steer.TrackedParams): a hull between two tracks, each track
modelled by wheels_per_side road wheels on revolute joints (drake 1.51 has no contact surface
velocities), and the rotating LMS151 mount on top. Masses: hull 22.6 kg, ten wheels 0.5 kg each,
the LIDAR 1.1 kg and its servo mount 1.3 kg (30 kg in all). Inertias from the solids.

Run `python models/make_tracked.py` after changing TrackedParams; a test checks the committed
SDF matches.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from hexdrake.locomotion.skid_steer import TrackedParams  # noqa: E402

OUT = Path(__file__).resolve().parent.parent / "hexdrake" / "models" / "tracked.sdf"
WHEEL_MASS = 0.5  # kg
LIDAR_MASS = 1.1  # kg, SICK LMS151
MOUNT_MASS = 1.3  # kg, servo and bracket
LIDAR_SIZE = (0.105, 0.102, 0.162)  # m, LMS151 housing
MU = 0.8  # rubber track on rock / concrete
WHEEL_MODULUS = 5.0e6  # Pa, compliant-hydroelastic rubber road wheel (the terrain is rigid)
HULL_MODULUS = 1.0e6  # Pa, the hull's shell (a belly landing is real contact)
WHEEL_RESOLUTION = 0.05  # m, hydroelastic mesh resolution hint of a wheel
DISSIPATION = 2.0  # s/m, Hunt-Crossley
RELAXATION_TIME = 0.01  # s, SAP's linear dissipation model


def proximity(modulus: float, resolution: float | None = None) -> str:
    hint = (
        f"<drake:mesh_resolution_hint>{resolution}</drake:mesh_resolution_hint>"
        if resolution
        else ""
    )
    return (
        "<drake:proximity_properties><drake:compliant_hydroelastic/>"
        f"<drake:hydroelastic_modulus>{modulus:.6g}</drake:hydroelastic_modulus>{hint}"
        f"<drake:hunt_crossley_dissipation>{DISSIPATION}</drake:hunt_crossley_dissipation>"
        f"<drake:relaxation_time>{RELAXATION_TIME}</drake:relaxation_time>"
        f"<drake:mu_dynamic>{MU}</drake:mu_dynamic><drake:mu_static>{MU}</drake:mu_static>"
        "</drake:proximity_properties>"
    )


def box_inertia(m, x, y, z):
    return m * (y * y + z * z) / 12, m * (x * x + z * z) / 12, m * (x * x + y * y) / 12


def inertial(m, ixx, iyy, izz):
    return (
        f"<inertial><mass>{m:.6g}</mass><inertia><ixx>{ixx:.6g}</ixx><iyy>{iyy:.6g}</iyy>"
        f"<izz>{izz:.6g}</izz><ixy>0</ixy><ixz>0</ixz><iyz>0</iyz></inertia></inertial>"
    )


def make(p: TrackedParams) -> str:
    hull_mass = p.mass - 2 * p.wheels_per_side * WHEEL_MASS - LIDAR_MASS - MOUNT_MASS
    hull = (p.length - 2 * p.wheel_radius, p.gauge - p.track_width, 0.18)
    hull_z = p.ground_clearance + hull[2] / 2 - p.wheel_radius  # m, hull centre above axles
    out = ['<?xml version="1.0"?>', '<sdf version="1.9">', '<model name="tracked">']
    out.append('<link name="body">')
    out.append(inertial(hull_mass, *box_inertia(hull_mass, *hull)))
    box = f"<box><size>{hull[0]:.4f} {hull[1]:.4f} {hull[2]:.4f}</size></box>"
    out.append(
        f'<visual name="hull"><pose>0 0 {hull_z} 0 0 0</pose><geometry>{box}</geometry>'
        "<material><diffuse>0.85 0.55 0.1 1</diffuse></material></visual>"
    )
    out.append(
        f'<collision name="hull"><pose>0 0 {hull_z} 0 0 0</pose><geometry>{box}</geometry>'
        f"{proximity(HULL_MODULUS)}</collision>"
    )
    for side, y in (("left", p.gauge / 2), ("right", -p.gauge / 2)):
        belt = (
            f"<box><size>{p.length:.4f} {p.track_width:.4f} {2 * p.wheel_radius:.4f}</size></box>"
        )
        out.append(
            f'<visual name="track_{side}"><pose>0 {y:.4f} 0 0 0 0</pose><geometry>{belt}'
            "</geometry><material><diffuse>0.1 0.1 0.1 1</diffuse></material></visual>"
        )
    mx, my, mz = p.lidar_mount
    lidar = f"<box><size>{LIDAR_SIZE[0]} {LIDAR_SIZE[1]} {LIDAR_SIZE[2]}</size></box>"
    out.append(
        f'<visual name="lms151"><pose>{mx} {my} {mz} 0 0 0</pose><geometry>{lidar}</geometry>'
        "<material><diffuse>0.2 0.3 0.8 1</diffuse></material></visual>"
    )
    out.append("</link>")
    out.append(f'<frame name="lidar" attached_to="body"><pose>{mx} {my} {mz} 0 0 0</pose></frame>')
    mount_m = LIDAR_MASS + MOUNT_MASS
    out.append(f'<link name="lidar_mount"><pose>{mx} {my} {mz} 0 0 0</pose>')
    out.append(inertial(mount_m, *box_inertia(mount_m, *LIDAR_SIZE)) + "</link>")
    out.append(
        '<joint name="lidar_servo" type="revolute"><parent>body</parent><child>lidar_mount'
        "</child><axis><xyz>1 0 0</xyz><limit><effort>0</effort></limit></axis></joint>"
    )
    r = p.wheel_radius
    iw = WHEEL_MASS * r * r / 2  # solid disc about its axle
    ir = WHEEL_MASS * (3 * r * r + p.track_width**2) / 12
    for side, y in (("left", p.gauge / 2), ("right", -p.gauge / 2)):
        for k, x in enumerate(p.wheel_x()):
            name = f"wheel_{side}_{k}"
            z = p.idler_lift if k in (0, p.wheels_per_side - 1) else 0.0
            out.append(f'<link name="{name}"><pose>{x:.4f} {y:.4f} {z:.4f} -1.5707963 0 0</pose>')
            out.append(inertial(WHEEL_MASS, ir, ir, iw))
            cyl = f"<cylinder><radius>{r}</radius><length>{p.track_width}</length></cylinder>"
            out.append(
                f'<collision name="{name}"><geometry>{cyl}</geometry>'
                f"{proximity(WHEEL_MODULUS, WHEEL_RESOLUTION)}</collision></link>"
            )
            out.append(
                f'<joint name="{name}_axle" type="revolute"><parent>body</parent><child>{name}'
                '</child><axis><xyz expressed_in="body">0 1 0</xyz>'
                "<limit><effort>0</effort></limit></axis></joint>"
            )
    out += ["</model>", "</sdf>", ""]
    return "\n".join(out)


if __name__ == "__main__":
    OUT.write_text(make(TrackedParams()))
    print(f"wrote {OUT}")
