"""TeamExplorationSystem: the exploration stage of a team's robot (issue 14): the single robot's
ExplorationSystem whose goal choice, with `multi.coordination: claims` and a teammate heard
(else the single robot's rule), weighs the teammates' claims and positions
(hexdrake.team.coordination.select_team_goal), whose plans keep clear of the teammates'
footprints, and which keeps the robot from driving into a teammate:

- a robot yields to a teammate listed before it that is going somewhere and is near and in its
  way (coordination.must_yield): it steps aside (give_way_spot: a free cell beside the line to
  the teammate, so in a corridor it makes room) and holds there, its plan kept;
- any robot holds while a teammate stands within guard distance in front of it;
- a waypoint that only a teammate's footprint makes unreachable (a narrow passage) is no
  reason to be done: while the teammate is going somewhere, and for multi.standing_wait_s
  while it stands with no goal (it may be boxed in by this robot); one that only standing
  teammates block is kept out of the choice for a while (blacklisted, never for good).

Extra inputs `teammates` ((M, 3) positions heard over the link), `claims` ((M, 2)) and `higher`
((K, 3) the positions of the teammates listed before it that are going somewhere)."""

import copy

import numpy as np
from pydrake.common.value import AbstractValue

from hexdrake.mapping.layers import MapSnapshot
from hexdrake.planning import ExplorationMode, Explorer
from hexdrake.planning.astar import GridPlanner
from hexdrake.planning.goals import STANDING_IN_THE_WAY  # a temporary blacklist reason
from hexdrake.systems.exploration_system import ExplorationSystem
from hexdrake.team.coordination import (
    give_way_spot,
    goal_conflicts,
    in_front,
    must_yield,
    select_team_goal,
    with_teammates,
)

_WAITING = "operator goal: a teammate in the way"


def _pursued_goal(before, after, operator):
    """The operator goal the step pursued (the one it had, or the newest goal request it took;
    None when neither)."""
    if before.operator_goal is not None and after.operator_command == before.operator_command:
        return np.asarray(before.operator_goal, dtype=float)
    for req in operator or ():
        if req.id == after.operator_command and req.id > before.operator_id:
            if req.kind == "goal" and req.goal is not None:
                return np.asarray(req.goal, dtype=float).reshape(2)
            if req.kind == "return_to_start" and after.start is not None:
                return np.asarray(after.start, dtype=float).reshape(2)
    return None


class TeamExplorer(Explorer):
    """Explorer whose goal selection sees the team (set by the system before each step)."""

    def __init__(self, params, multi):
        super().__init__(params)
        self.multi = multi
        self.claims = np.zeros((0, 2))
        self.teammates = np.zeros((0, 2))
        self.going = np.zeros(0, dtype=bool)  # per teammate: it is going somewhere
        self.higher_goals = np.zeros((0, 2))  # the goals claimed by the teammates listed before
        self.busy = False  # a waypoint was left out because a moving teammate is on or before it
        self.blocked = False  # ... because a standing teammate (no goal) is on or before it
        self._raw = None  # the layers without the teammates' footprints

    def keep_out_radius(self) -> float:
        return 2 * self.multi.footprint_radius_m + self.multi.keep_apart_m

    def step(self, state, snapshot, p_WB, now, tilt_alarm=None, operator=()):
        self._raw = None
        if snapshot is not None and snapshot.layers is not None and len(self.teammates):
            self._raw = snapshot.layers
            r = self.keep_out_radius()
            p = np.asarray(p_WB, dtype=float).reshape(-1)[:2]
            # plans go around every teammate; the robot's own cell stays free (a teammate
            # nearer than r: the plan leaves it, yielding and the guard do the rest)
            snapshot = with_teammates(snapshot, self.teammates, r, p, 0.15)
        self.busy = self.blocked = False
        if (
            self.multi.coordination == "claims"
            and state.mode == ExplorationMode.FOLLOWING
            and state.goal is not None
            and len(self.higher_goals)
        ):
            hit = goal_conflicts(state.goal, self.higher_goals, self.multi.gain_radius_m)
            claims = self.higher_goals[hit]
            given_up = state.given_up  # in the state: a second context starts afresh
            new_claim = len(claims) and (
                len(given_up) == 0
                or np.min(np.linalg.norm(claims[:, None] - given_up[None], axis=2)) > 0.3
            )
            if new_claim:
                # a teammate listed before claimed (nearly) this goal: choose again now, its
                # claim discounted (once per claim: if the choice stays, it stays)
                state = copy.copy(state)
                state.plan_time = -np.inf
                state.given_up = claims.copy()
                state.conflicts += 1
        new = super().step(state, snapshot, p_WB, now, tilt_alarm=tilt_alarm, operator=operator)
        pursued = _pursued_goal(state, new, operator)
        waiting = state.event.startswith(_WAITING)
        if (
            pursued is not None
            and new.operator_goal is None
            and new.event.startswith("operator goal unreachable")
            and "no progress" not in new.event  # a planning failure, not a stall
            and not (waiting and now - state.progress_time >= self.params.progress_timeout_s)
            and self._blocked_by_going_teammate(p_WB, pursued)
        ):
            # the operator's goal is out of reach only through a moving teammate's footprint
            # (a narrow passage it is coming through): not unreachable, wait for the way, at
            # most progress_timeout_s (then it is unreachable after all)
            new.operator_goal = pursued.copy()
            new.operator_result, new.mode = "following", ExplorationMode.OPERATOR_GOAL
            new.goal, new.path, new.relay = None, np.zeros((0, 2)), None
            new.progress_time = state.progress_time if waiting else now
            new.event = _WAITING + ", waiting"
        if new.mode == ExplorationMode.DONE and state.mode != ExplorationMode.DONE:
            if self.busy:
                # what is left lies under or beyond teammates: not done, they move on
                new.mode, new.no_goal_since, new.event = ExplorationMode.SELECTING, now, "teammate"
            elif (
                self.blocked
                and new.no_goal_since is not None
                and now - new.no_goal_since < self.multi.standing_wait_s
            ):
                # only a teammate with no goal is in the way: it may be choosing, boxed in by
                # this robot (two in one passage); done only if it stays (standing_wait_s)
                new.mode, new.event = ExplorationMode.SELECTING, "teammate standing in the way"
        return new

    def _blocked_by_going_teammate(self, p_WB, goal) -> bool:
        """Whether the goal is reachable on the map with only the standing teammates'
        footprints (through a relay when beyond the window), and that way passes within a
        footprint's keep-out of a teammate that is going somewhere (it will clear the way)."""
        if self._raw is None or not len(self.teammates):
            return False
        going = self.going if len(self.going) == len(self.teammates) else np.ones(
            len(self.teammates), dtype=bool)  # fmt: skip
        if not going.any():
            return False  # standing (done) teammates do not clear the way
        from hexdrake.planning.goals import plan_to_waypoint

        p = np.asarray(p_WB, dtype=float).reshape(-1)[:2]
        r_keep = self.keep_out_radius()
        layers = self._raw
        if (~going).any():  # the standing ones stay in the way
            layers = with_teammates(MapSnapshot(layers), self.teammates[~going], r_keep, p,
                                    0.15).layers  # fmt: skip
        r, _ = plan_to_waypoint(GridPlanner(layers, self.params), p, goal,
                                self.relay_margin_cells(layers), observe=False)  # fmt: skip
        if not r.ok or len(r.path) == 0:
            return False
        path = np.asarray(r.path, dtype=float).reshape(-1, 2)
        d = np.linalg.norm(path[:, None, :] - self.teammates[going][None, :, :2], axis=2)
        return bool(np.any(d <= r_keep + 0.1))

    def select_goal(self, layers, p, wps, *, exclude=None, failures=None):
        wps = np.asarray(wps, dtype=float).reshape(-1, 2)
        if len(self.teammates) and len(wps):
            # a waypoint under a teammate's footprint is not tried (it would fail as blocked
            # and be blacklisted, though the teammate moves on)
            d = np.linalg.norm(wps[:, None] - self.teammates[None], axis=2)
            busy = np.any(d <= self.keep_out_radius(), axis=1)
            going = self.going if len(self.going) == len(self.teammates) else np.ones(
                len(self.teammates), dtype=bool)  # fmt: skip
            under_going = np.any(d[:, going] <= self.keep_out_radius(), axis=1)
            self.busy = self.busy or bool(under_going.any())
            # (a blacklisted waypoint under a standing teammate is no reason to wait)
            left = busy if exclude is None else busy & ~np.asarray(exclude, bool).reshape(-1)
            self.blocked = self.blocked or bool(left.any())
            exclude = busy if exclude is None else (np.asarray(exclude, bool) | busy)
        failed: list = []
        heard = len(self.teammates) or len(self.claims) or np.isfinite(self.higher_goals).any()
        if self.multi.coordination == "claims" and heard:
            # with no teammate heard (alone, or all out of range) the robot is one robot: the
            # single robot's rule (with the utility alone, one robot took 871.6 s to 95 % of the
            # full corridor, seed 1, against 643.4 s)
            choice = select_team_goal(
                layers, p, wps, self.params, self.multi, claims_W=self.claims,
                teammates_W=self.teammates, taken_W=self.higher_goals, exclude=exclude,
                failures=failed, margin_cells=self.relay_margin_cells(layers),
            )  # fmt: skip
        else:
            choice = super().select_goal(layers, p, wps, exclude=exclude, failures=failed)
        if failed and self._raw is not None:
            # unreachable only because of a teammate's footprint (a narrow passage): not a
            # failure of the waypoint
            planner = GridPlanner(self._raw, self.params)
            going = self.going if len(self.going) == len(self.teammates) else np.ones(
                len(self.teammates), dtype=bool)  # fmt: skip
            standing = None  # the map with only the standing teammates' footprints
            if len(self.teammates) and (~going).any():
                standing = GridPlanner(with_teammates(MapSnapshot(self._raw),
                                                      self.teammates[~going],
                                                      self.keep_out_radius(), p, 0.15).layers,
                                       self.params)  # fmt: skip
            kept = []
            for w, why in failed:
                if planner.plan(p, w, smooth=False).ok:
                    self.blocked = True
                    if standing is None or standing.plan(p, w, smooth=False).ok:
                        # a moving teammate is in the way: it will clear it
                        self.busy = True
                    else:
                        # a standing (done) one is, and will not: the waypoint is let go (not
                        # done for it) and kept out for a while (never for good:
                        # TEMPORARY_REASONS), or the robot turns back to it as soon as a gap
                        # beside the teammate opens on its map and away when it closes again
                        # (mine-small-mixed, seed 3: 700 s at one passage)
                        kept.append((w, STANDING_IN_THE_WAY))
                else:
                    kept.append((w, why))
            failed = kept
        if failures is not None:
            failures.extend(failed)
        return choice


class TeamExplorationSystem(ExplorationSystem):
    def __init__(self, params=None, *, multi=None):
        from hexdrake.team.params import MultiConfig

        super().__init__(params)
        self.multi = multi or MultiConfig()
        self._explorer = TeamExplorer(self._params, self.multi)
        self._mates = self.DeclareAbstractInputPort(
            "teammates", AbstractValue.Make(np.zeros((0, 4)))
        )
        self._claims = self.DeclareAbstractInputPort("claims", AbstractValue.Make(np.zeros((0, 2))))
        self._higher = self.DeclareAbstractInputPort("higher", AbstractValue.Make(np.zeros((0, 7))))
        # unknown start poses: teammates listed before it heard but not registered (optional)
        self._pending = self.DeclareVectorInputPort("frames_pending", 1)
        # None: the explorer's path goes out; else (path out, the explorer's path it stands for)
        self._hold = self.DeclareAbstractState(AbstractValue.Make(None))

    def _arr(self, port, context, cols):
        if not port.HasValue(context):
            return np.zeros((0, cols))
        return np.asarray(port.Eval(context), dtype=float).reshape(-1, cols)

    def _higher_rows(self, context) -> np.ndarray:
        """(K, 7) [x, y, z, hx, hy, gx, gy] of the higher teammates (hexdrake.team.comms
        TeamComms.higher_now); a (K, 3) input (positions only) gets no heading and no goal."""
        if not self._higher.HasValue(context):
            return np.zeros((0, 7))
        a = np.asarray(self._higher.Eval(context), dtype=float)
        a = a.reshape(len(a), -1) if a.size else np.zeros((0, 7))
        out = np.zeros((len(a), 7))
        out[:, 5:7] = np.nan
        out[:, : min(a.shape[1], 7)] = a[:, :7]
        return out

    def _update(self, context, state) -> None:
        heard = self._arr(self._mates, context, 4)
        mates = heard[:, :2]
        self._explorer.claims = self._arr(self._claims, context, 2)
        self._explorer.teammates = mates
        self._explorer.going = heard[:, 3] > 0.5
        hi = self._higher_rows(context)
        self._explorer.higher_goals = hi[:, 5:7]
        super()._update(context, state)
        s = state.get_mutable_abstract_state(self._state).get_mutable_value()
        higher, headings = hi[:, :2], hi[:, 3:5]
        p = self._pose.Eval(context).translation()[:2] if self._pose.HasValue(context) else None
        m = self.multi
        guard_r = 2 * m.footprint_radius_m + m.keep_apart_m  # hold rather than come nearer
        old = context.get_abstract_state(self._hold).get_value()
        new = None
        pending = self._pending.Eval(context)[0] if self._pending.HasValue(context) else 0.0
        if pending > 0 and context.get_time() < m.register_wait_s:
            # a teammate listed before it is heard, its frame not found: neither knows where
            # the other is; holding still, the robot is an obstacle the other one maps
            s.holds += 1
            new = (np.zeros((0, 2)), s.path.copy(), "hold")
        elif p is not None and len(s.path):
            yields = must_yield(p, s.path, higher, m.yield_radius_m, guard_r, headings)
            guard = in_front(p, s.path, mates, guard_r)
            if yields:
                s.holds += 1
                if old is not None and len(old[0]) and old[2] == "aside":
                    new = old  # keep stepping aside to the same spot
                else:
                    snap = self._map.Eval(context) if self._map.HasValue(context) else None
                    k = int(np.argmin(np.linalg.norm(higher - p, axis=1)))
                    spot = None
                    if snap is not None and snap.layers is not None:
                        spot = give_way_spot(snap.layers, p, higher[k], mates,
                                             m.footprint_radius_m, headings[k])  # fmt: skip
                    out = np.zeros((0, 2)) if spot is None else np.array([p, spot])
                    new = (out, s.path.copy(), "aside" if spot is not None else "hold")
                if len(new[0]) and in_front(p, new[0], mates, guard_r):
                    new = (np.zeros((0, 2)), s.path.copy(), "hold")  # the way aside is taken
            elif guard:
                s.holds += 1
                new = (np.zeros((0, 2)), s.path.copy(), "hold")
            elif old is not None and old[1].shape == s.path.shape and np.array_equal(old[1],
                                                                                   s.path):  # fmt: skip
                if old[2] != "resumed":  # released now: from the path's vertex nearest the robot
                    k = int(np.argmin(np.linalg.norm(s.path - p, axis=1)))
                    new = (s.path[k:].copy(), old[1], "resumed")
                else:
                    new = old
        if new is not None and new[2] in ("hold", "aside"):
            # holding for a teammate is not being stuck: the progress clock waits too
            s.progress_time = context.get_time()
        state.get_mutable_abstract_state(self._hold).set_value(new)

    def _calc_path(self, context, output) -> None:
        held = context.get_abstract_state(self._hold).get_value()
        if held is not None:
            output.set_value(held[0].copy())
            return
        super()._calc_path(context, output)
