"""Replace one stage of the exploration diagram by your own LeafSystem.

Here the goal selector of thesis 4.1 (nearest waypoint by A* path cost) is swapped for a greedy
one that takes the waypoint nearest in straight-line distance and plans to it with hexdrake's A*.
It only has to keep the stage's constructor and ports: inputs `map` and `pose_estimate`,
outputs `path`, `goal`, `done` and `clear_request`.

    python examples/custom_stage.py [--scenario tiny] [--time-limit 120]
"""

import argparse

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from hexdrake.diagrams.exploration import build_exploration_diagram
from hexdrake.mapping.layers import empty_snapshot
from hexdrake.planning import PlannerParams, plan_path
from hexdrake.runs.exploration import ExplorationRun, RunOptions
from hexdrake.scenarios import load_scenario


class GreedyExplorer(LeafSystem):
    """Straight-line-nearest waypoint, replanned at every map update."""

    def __init__(self, params: PlannerParams):
        super().__init__()
        self._params = params
        self.DeclareAbstractInputPort("map", AbstractValue.Make(empty_snapshot()))
        self.DeclareAbstractInputPort("pose_estimate", AbstractValue.Make(RigidTransform()))
        # State: the current path (K, 2) and whether exploration is over.
        self._path = self.DeclareAbstractState(AbstractValue.Make(np.zeros((0, 2))))
        self._done = self.DeclareDiscreteState(1)
        self.DeclarePeriodicUnrestrictedUpdateEvent(params.map_period_s, 0.0, self._update)
        self.DeclareStateOutputPort("path", self._path)
        self.DeclareVectorOutputPort("goal", 2, self._calc_goal)
        self.DeclareStateOutputPort("done", self._done)
        self.DeclareAbstractOutputPort(
            "clear_request", lambda: AbstractValue.Make(np.zeros(0)), lambda c, o: None
        )

    def _update(self, context, state):
        snap = self.GetInputPort("map").Eval(context)
        p_WB = self.GetInputPort("pose_estimate").Eval(context).translation()[:2]
        if 0 in snap.layers.shape:
            return  # no map yet
        path = np.zeros((0, 2))
        order = np.argsort(np.linalg.norm(snap.waypoints - p_WB, axis=1))
        for k in order:  # nearest first; the first reachable one wins
            r = plan_path(snap.layers, p_WB, snap.waypoints[k], self._params)
            if r.ok:
                path = r.smoothed
                break
        state.get_mutable_abstract_state(self._path).set_value(path)
        state.get_mutable_discrete_state(self._done).set_value([float(len(order) == 0)])

    def _calc_goal(self, context, output):
        path = context.get_abstract_state(self._path).get_value()
        output.SetFromVector(path[-1] if len(path) else np.full(2, np.nan))


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenario", default="tiny")
    parser.add_argument("--time-limit", type=float, default=120.0)
    args = parser.parse_args()
    exp = build_exploration_diagram(
        load_scenario(args.scenario), fidelity="kinematic", explorer_system=GreedyExplorer
    )
    metrics = ExplorationRun(exp, RunOptions(time_limit_s=args.time_limit)).run().metrics
    print({k: metrics[k] for k in ("status", "exploration_time_s", "coverage")})
