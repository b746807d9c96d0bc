"""Build the exploration diagram of a scenario and run it from a script, watching it in Meshcat.

    python examples/explore.py [--scenario tiny] [--fidelity kinematic] [--time-limit 60]

The diagram exports the ports a user taps (pose_estimate, X_WB_true, map, path, goal, done,
velocity_command); here we read a few of them while the simulation advances.
"""

import argparse

import numpy as np
from pydrake.systems.analysis import Simulator

from hexdrake.diagrams.exploration import build_exploration_diagram
from hexdrake.runs.meshcat import open_meshcat
from hexdrake.scenarios import load_scenario

parser = argparse.ArgumentParser()
parser.add_argument("--scenario", default="tiny")
parser.add_argument("--fidelity", default="kinematic", choices=("dynamic", "kinematic"))
parser.add_argument("--time-limit", type=float, default=60.0)
parser.add_argument("--no-meshcat", action="store_true")
args = parser.parse_args()

meshcat = None if args.no_meshcat else open_meshcat(show=True)  # on localhost
if meshcat is not None:
    print("open", meshcat.web_url())
exp = build_exploration_diagram(
    load_scenario(args.scenario), meshcat=meshcat, fidelity=args.fidelity
)
simulator = Simulator(exp.diagram)
if meshcat is not None:  # for watching: at real time (or the scenario's simulation.realtime_rate)
    simulator.set_target_realtime_rate(exp.scenario.simulation.realtime_rate or 1.0)
context = simulator.get_context()
done = exp.diagram.GetOutputPort("done")
while context.get_time() < args.time_limit and done.Eval(context)[0] < 0.5:
    simulator.AdvanceTo(context.get_time() + 5.0)
    snap = exp.diagram.GetOutputPort("map").Eval(context)
    X_WB = exp.diagram.GetOutputPort("pose_estimate").Eval(context)
    goal = exp.diagram.GetOutputPort("goal").Eval(context)
    known = int(np.count_nonzero(snap.layers.cell_class))
    print(
        f"t={context.get_time():6.1f} s  robot at {X_WB.translation()[:2].round(2)}  "
        f"known cells {known}  waypoints {len(snap.waypoints)}  goal {goal.round(2)}"
    )
print("done" if done.Eval(context)[0] > 0.5 else "time limit")
