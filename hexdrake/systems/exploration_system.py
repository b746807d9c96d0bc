"""ExplorationSystem: the exploration policy of thesis 4.1 (goal selection, A* path, feasibility
check at each 5 Hz map update, replanning every 8 s, done) and the clearing request of 4.3.6.

A thin LeafSystem around hexdrake.planning.Explorer: the mode machine lives in one abstract
state advanced by a periodic unrestricted update (the model is the clutter-clearing planner of
the `manipulation` course).
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, LeafSystem, State

from hexdrake.mapping.layers import empty_snapshot
from hexdrake.planning import ExplorationMode, ExplorationState, Explorer, PlannerParams, warmup


class ExplorationSystem(LeafSystem):
    """Inputs `map` (MapSnapshot), `pose_estimate` (RigidTransform X_WB). Outputs `path`
    ((K, 2) array, (0, 2) when none), `goal` (2-vector, NaN when none), `done` (1-vector) and
    `clear_request` ((3,) [x, y, radius] when the robot centre is on an untraversable cell,
    else an empty array). Optional input `localization_lost` (1-vector: while 1 the explorer
    holds, Explorer.hold). Optional input `operator_command`: the operator's requests (a tuple
    of hexdrake.planning.OperatorRequest; the new ones are acted on, issue 13); output `status`:
    a dict of the mode (lower-case name), goal, event and the operator goal's outcome."""

    def __init__(self, params: PlannerParams | None = None):
        super().__init__()
        self._params = (params or PlannerParams()).validate()
        self._explorer = Explorer(self._params)
        warmup()  # load the compiled A* now, not at the first map update
        self._map = self.DeclareAbstractInputPort("map", AbstractValue.Make(empty_snapshot()))
        self._pose = self.DeclareAbstractInputPort(
            "pose_estimate", AbstractValue.Make(RigidTransform())
        )
        # [x, y, goal x, goal y] from the follower's tilt guard while it refuses a goal (optional)
        self._tilt = self.DeclareAbstractInputPort("tilt_alarm", AbstractValue.Make(np.zeros(0)))
        # 1 while the localization source has stopped delivering (the follower stands): the
        # explorer holds, its clocks stopped (optional)
        self._lost = self.DeclareVectorInputPort("localization_lost", 1)
        # the operator's requests (hexdrake operator through the command receiver; optional)
        self._operator = self.DeclareAbstractInputPort("operator_command", AbstractValue.Make(()))
        self._state = self.DeclareAbstractState(AbstractValue.Make(self._explorer.initial_state()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._params.map_period_s, 0.0, self._update)
        deps = {self.abstract_state_ticket(self._state)}
        self.DeclareAbstractOutputPort(
            "path", lambda: AbstractValue.Make(np.zeros((0, 2))), self._calc_path, deps
        )
        self.DeclareVectorOutputPort("goal", 2, self._calc_goal, deps)
        self.DeclareVectorOutputPort("done", 1, self._calc_done, deps)
        self.DeclareAbstractOutputPort(
            "clear_request", lambda: AbstractValue.Make(np.zeros(0)), self._calc_clear, deps
        )
        self.DeclareAbstractOutputPort(
            "status", lambda: AbstractValue.Make(dict()), self._calc_status, deps
        )

    def exploration_state(self, context: Context) -> ExplorationState:
        """The mode machine's state (mode, goal, blacklist, last event), for logs and tests."""
        return context.get_abstract_state(self._state).get_value()

    def _update(self, context: Context, state: State) -> None:
        operator = self._operator.Eval(context) if self._operator.HasValue(context) else ()
        if self._lost.HasValue(context) and self._lost.Eval(context)[0] > 0.5:
            held = self._explorer.hold(
                self.exploration_state(context), self._params.map_period_s, operator
            )
            state.get_mutable_abstract_state(self._state).set_value(held)
            return
        snapshot = self._map.Eval(context) if self._map.HasValue(context) else None
        if not self._pose.HasValue(context):
            snapshot = None  # without a pose there is nothing to plan from
            p_WB = np.zeros(2)
        else:
            p_WB = self._pose.Eval(context).translation()[:2]
        alarm = self._tilt.Eval(context) if self._tilt.HasValue(context) else None
        new = self._explorer.step(
            self.exploration_state(context),
            snapshot,
            p_WB,
            context.get_time(),
            tilt_alarm=alarm,
            operator=operator,
        )
        state.get_mutable_abstract_state(self._state).set_value(new)

    def _calc_path(self, context: Context, output) -> None:
        output.set_value(np.array(self.exploration_state(context).path, dtype=float))

    def _calc_goal(self, context: Context, output) -> None:
        goal = self.exploration_state(context).goal
        output.SetFromVector(np.full(2, np.nan) if goal is None else goal)

    def _calc_done(self, context: Context, output) -> None:
        done = self.exploration_state(context).mode == ExplorationMode.DONE
        output.SetFromVector([1.0 if done else 0.0])

    def _calc_clear(self, context: Context, output) -> None:
        output.set_value(np.array(self.exploration_state(context).clear_request, dtype=float))

    def _calc_status(self, context: Context, output) -> None:
        s = self.exploration_state(context)
        output.set_value(
            {
                "mode": s.mode.name.lower(),
                "goal": None if s.goal is None else [float(s.goal[0]), float(s.goal[1])],
                "event": s.event,
                "operator_command": int(s.operator_command),
                "operator_result": s.operator_result,
                "paused": s.mode == ExplorationMode.PAUSED,
                "holds": int(s.holds),  # a team robot's updates spent giving way
            }
        )
