"""TeamExplorationSystem: the exploration stage of a team's robot (issue 14): the single robot's
ExplorationSystem whose goal choice, with `multi.coordination: claims`, weighs the teammates'
claims and positions (hexdrake.team.coordination.select_team_goal), whose plans keep clear of
the teammates' footprints, and which holds the robot (an empty `path`, its plan kept) while a
teammate listed before it is near and in its way. Extra inputs `teammates` ((M, 3) positions
heard over the link, in team order of the others), `claims` ((M, 2)) and `higher` ((K, 3) the
positions of the teammates of higher priority)."""

import numpy as np
from pydrake.common.value import AbstractValue

from hexdrake.planning import ExplorationMode, Explorer
from hexdrake.systems.exploration_system import ExplorationSystem
from hexdrake.team.coordination import must_yield, select_team_goal, with_teammates


class TeamExplorer(Explorer):
    """Explorer whose goal selection sees the team (set by the system before each step)."""

    def __init__(self, params, multi):
        super().__init__(params)
        self.multi = multi
        self.claims = np.zeros((0, 2))
        self.teammates = np.zeros((0, 2))
        self.busy = False  # a waypoint was left out because a teammate stands on it

    def step(self, state, snapshot, p_WB, now, tilt_alarm=None, operator=()):
        if snapshot is not None and len(self.teammates):
            r = 2 * self.multi.footprint_radius_m + 0.1
            p = np.asarray(p_WB, dtype=float).reshape(-1)[:2]
            # a teammate too near to plan around is left to the yielding (the robot's own
            # cell must stay free)
            far = np.linalg.norm(self.teammates - p, axis=1) > r + 0.2
            snapshot = with_teammates(snapshot, self.teammates[far], r)
        self.busy = False
        new = super().step(state, snapshot, p_WB, now, tilt_alarm=tilt_alarm, operator=operator)
        if new.mode == ExplorationMode.DONE and state.mode != ExplorationMode.DONE and self.busy:
            # only waypoints under teammates are left: not done, they move on
            new.mode, new.no_goal_since, new.event = ExplorationMode.SELECTING, now, "teammate"
        return new

    def select_goal(self, layers, p, wps, *, exclude=None, failures=None):
        # a waypoint under a teammate's footprint is not tried (it would fail as blocked and be
        # blacklisted, though the teammate moves on)
        wps = np.asarray(wps, dtype=float).reshape(-1, 2)
        if len(self.teammates) and len(wps):
            r = 2 * self.multi.footprint_radius_m + 0.1
            d = np.linalg.norm(wps[:, None] - self.teammates[None], axis=2)
            busy = np.any(d <= r, axis=1)
            self.busy = self.busy or bool(busy.any())
            exclude = busy if exclude is None else (np.asarray(exclude, bool) | busy)
        if self.multi.coordination != "claims":
            return super().select_goal(layers, p, wps, exclude=exclude, failures=failures)
        return select_team_goal(
            layers, p, wps, self.params, self.multi, claims_W=self.claims,
            teammates_W=self.teammates, exclude=exclude, failures=failures,
        )  # fmt: skip


class TeamExplorationSystem(ExplorationSystem):
    def __init__(self, params=None, *, multi=None):
        from hexdrake.team.params import MultiConfig

        super().__init__(params)
        self.multi = multi or MultiConfig()
        self._explorer = TeamExplorer(self._params, self.multi)
        self._mates = self.DeclareAbstractInputPort(
            "teammates", AbstractValue.Make(np.zeros((0, 3)))
        )
        self._claims = self.DeclareAbstractInputPort("claims", AbstractValue.Make(np.zeros((0, 2))))
        self._higher = self.DeclareAbstractInputPort("higher", AbstractValue.Make(np.zeros((0, 3))))
        self._hold = self.DeclareAbstractState(AbstractValue.Make(None))
        self.holds = 0  # updates spent yielding (diagnostics)

    def _arr(self, port, context, cols):
        if not port.HasValue(context):
            return np.zeros((0, cols))
        return np.asarray(port.Eval(context), dtype=float).reshape(-1, cols)

    def _update(self, context, state) -> None:
        mates = self._arr(self._mates, context, 3)
        self._explorer.claims = self._arr(self._claims, context, 2)
        self._explorer.teammates = mates[:, :2]
        super()._update(context, state)
        s = state.get_abstract_state(self._state).get_value()
        hold = False
        higher = self._arr(self._higher, context, 3)[:, :2]
        p = self._pose.Eval(context).translation()[:2] if self._pose.HasValue(context) else None
        if p is not None and len(s.path):
            hold = must_yield(p, s.path, higher, self.multi.yield_radius_m,
                              2 * self.multi.footprint_radius_m + 0.2)  # fmt: skip
        # the path output: the explorer's (None), nothing while holding, or after a hold the
        # explorer's path from its vertex nearest the robot (the follower restarts on it)
        old = context.get_abstract_state(self._hold).get_value()
        if hold:
            self.holds += 1
            new = (np.zeros((0, 2)), s.path.copy())
        elif old is not None and old[1].shape == s.path.shape and np.array_equal(old[1], s.path):
            if len(old[0]) == 0 and p is not None:  # released now
                k = int(np.argmin(np.linalg.norm(s.path - p, axis=1)))
                new = (s.path[k:].copy(), old[1])
            else:
                new = old
        else:
            new = None
        state.get_mutable_abstract_state(self._hold).set_value(new)

    def _calc_path(self, context, output) -> None:
        held = context.get_abstract_state(self._hold).get_value()
        if held is not None:
            output.set_value(held[0].copy())
            return
        super()._calc_path(context, output)
