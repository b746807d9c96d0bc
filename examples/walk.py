"""Walk the hexapod with a constant velocity command and print where it got to.

python examples/walk.py [--terrain blocks] [--vx 0.1] [--wz 0.0] [--duration 10] [--meshcat]
"""

import argparse

from pydrake.systems.analysis import Simulator

from hexdrake.diagrams.hexapod import build_walk
from hexdrake.runs.meshcat import open_meshcat
from hexdrake.scenarios import load_scenario

parser = argparse.ArgumentParser()
parser.add_argument("--terrain", default="flat", help="a built-in scenario: flat, blocks, ...")
parser.add_argument("--vx", type=float, default=0.1, help="forward velocity command, m/s")
parser.add_argument("--wz", type=float, default=0.0, help="yaw rate command, rad/s")
parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds")
parser.add_argument("--meshcat", action="store_true")
args = parser.parse_args()

scenario = load_scenario(args.terrain)
meshcat = open_meshcat(show=True) if args.meshcat else None  # on localhost
diagram, station = build_walk(scenario, [args.vx, args.wz], meshcat)
simulator = Simulator(diagram)
if meshcat is not None:
    simulator.set_target_realtime_rate(1.0)
    print("open", meshcat.web_url())
simulator.AdvanceTo(args.duration)

plant_context = station.plant.GetMyContextFromRoot(simulator.get_context())
X_WB = station.plant.EvalBodyPoseInWorld(plant_context, station.body)
rpy = X_WB.rotation().ToRollPitchYaw()
print(
    f"after {args.duration:.1f} s: body at {X_WB.translation().round(3)} m, yaw {rpy.yaw_angle():.3f} rad"
)
