"""The exploration policy of thesis 4.1 as a pure mode machine (the ExplorationSystem runs it).

At each map update (5 Hz) the current path is checked for feasibility and the goal replanned at
once when it is not; otherwise it is replanned every replan_period_s. A robot centre in the grown
margin of an obstacle plans out of it: the GROWN cells within clear_radius of it that are no nearer
to an obstacle than its own cell are enterable for that plan (the map is not touched, so the path
cannot cross the obstacle itself, nor head for it: issue 12's robot on a rubble mound planned
over the mound's top). A robot whose plans all fail while it cannot leave the margin (its map
changed around it: the cells it can enter hold no waypoint and lie within escape_max_m of it) is
boxed in, which is a failure of its start, not of the waypoints: none is blacklisted, the
exploration is not done, and it ESCAPES over the margin (never an UNTRAVERSABLE cell), nearest
to its obstacles last, to the nearest traversable ground that leads on; with no such way it asks
the map to clear the cells under it (4.3.6) and the run's stuck rule judges it. A robot
centre on an untraversable cell walks straight back to where it last stood on traversable ground
(within escape_max_m; the cells beyond it would be crossed otherwise), else asks the map to clear
the cells under it (4.3.6). A tilt alarm of the path
follower (hexdrake.planning.tilt_guard: the robot tilted dangerously and backed off) blacklists
the goal it refused and selects another one. Exploration is done when no waypoint has been
reachable for done_confirm_s. While the localization is lost (the follower stands) the explorer
holds: its clocks stop (Explorer.hold).

An operator (hexdrake operator, issue 13) can send the robot to a goal of its own: OPERATOR_GOAL
plans to it with A* on the map and follows (replanned like a frontier goal) until it is reached
or found unreachable (the reason is kept), then exploration resumes or the robot WAITS, as the
command said; PAUSED holds the robot (no path) until a resume.
"""

import copy
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from hexdrake.mapping.layers import CellClass, DenseLayers, MapSnapshot
from hexdrake.mapping.traversability import squared_distance
from hexdrake.planning.astar import GridPlanner
from hexdrake.planning.enterable import enterable_codes
from hexdrake.planning.goals import (
    NO_RELAY,
    NO_VIEW,
    Blacklist,
    plan_to_waypoint,
    select_goal,
    view_reached,
)
from hexdrake.planning.params import PlannerParams
from hexdrake.planning.smoothing import path_is_valid, smooth_path


class ExplorationMode(IntEnum):
    WAITING_FOR_MAP = 0  # no map (or an empty one) has arrived yet
    SELECTING = 1  # no goal: select one at each map update
    FOLLOWING = 2  # a goal and a feasible path
    CLEARING = 3  # the robot centre is on an untraversable cell: clearing requested
    DONE = 4  # no reachable waypoint left (absorbing)
    ESCAPING = 5  # back to safe ground: the last safe cell, or out of a margin it is boxed in
    OPERATOR_GOAL = 6  # following a path to the operator's goal
    PAUSED = 7  # held by the operator (no path) until a resume
    WAITING = 8  # an operator goal is over and the command said: wait there


@dataclass(frozen=True)
class OperatorRequest:
    """An operator's command for the explorer; `id` increases with each command received."""

    id: int
    kind: str  # "goal", "return_to_start", "pause", "resume"
    goal: tuple[float, float] | None = None  # (x, y) world m, for "goal"
    wait_at_goal: bool = False  # after the goal: wait (True) or explore again (False)


OPERATOR_KINDS = ("goal", "return_to_start", "pause", "resume")


def _empty_path() -> np.ndarray:
    return np.zeros((0, 2))


@dataclass
class ExplorationState:
    mode: ExplorationMode = ExplorationMode.WAITING_FOR_MAP
    goal: np.ndarray | None = None  # (2,) world m
    path: np.ndarray = field(default_factory=_empty_path)  # (K, 2) smoothed path, world m
    plan_time: float = -np.inf  # s, when the path was last planned
    best_to_go: float = np.inf  # m, least remaining path length to the goal seen so far
    progress_time: float = 0.0  # s, when best_to_go last improved by progress_min
    no_goal_since: float | None = None  # s, start of the current run of failed selections
    clear_request: np.ndarray = field(default_factory=lambda: np.zeros(0))  # [] or [x, y, r]
    blacklist: Blacklist = field(default_factory=Blacklist)
    event: str = ""  # what the last update did ('periodic replan', 'path infeasible', ...)
    n_plans: int = 0  # successful goal selections
    # (K, 2) recent positions on TRAVERSABLE ground, oldest first (ESCAPING walks back to one)
    safe_trail: np.ndarray = field(default_factory=_empty_path)
    escape_since: float = np.inf  # s, since the robot centre left safe ground (inf: on it)
    escape_to: int = -1  # the safe_trail index walked back to (kept until reached; -1: none)
    start: np.ndarray | None = None  # (2,) the first position seen ("return to start")
    operator_id: int = -1  # the last OperatorRequest handled
    operator_command: int = -1  # the request whose goal is (or was last) pursued
    operator_goal: np.ndarray | None = None  # (2,) while an operator goal is pursued
    operator_wait: bool = False  # wait at the operator goal instead of exploring again
    operator_result: str = ""  # "following", "reached", "unreachable: <reason>"
    resume_mode: ExplorationMode | None = None  # the mode a PAUSED robot resumes
    # a team's explorer (hexdrake.systems.team_exploration_system): the teammates' claims this
    # robot last gave its goal up for, and how many times it gave a goal up
    given_up: np.ndarray = field(default_factory=_empty_path)
    conflicts: int = 0
    boxed: int = 0  # selections that failed because the robot was boxed in (start failures)
    escapes: int = 0  # escapes out of a margin planned for them
    holds: int = 0  # updates a team robot spent yielding or holding for a teammate
    # (2,) where the path ends when the goal lies beyond the map window (goals.plan_to_waypoint)
    relay: np.ndarray | None = None
    relays: int = 0  # goal selections planned through a relay (or a view point)
    view: bool = False  # the relay is a view point of an unreachable waypoint in the window


def remaining_length(path: np.ndarray, p_W: np.ndarray) -> tuple[float, int]:
    """Length still to go along a path from its vertex nearest to p_W, and that vertex."""
    if len(path) == 0:
        return 0.0, 0
    k = int(np.argmin(np.linalg.norm(path - p_W, axis=1)))
    rest = np.sum(np.linalg.norm(np.diff(path[k:], axis=0), axis=1))
    return float(np.linalg.norm(path[k] - p_W) + rest), k


class Explorer:
    """step(state, snapshot, p_WB, now) -> new state; the input state is not modified."""

    def __init__(self, params: PlannerParams | None = None):
        self.params = (params or PlannerParams()).validate()

    def initial_state(self) -> ExplorationState:
        return ExplorationState(blacklist=Blacklist.from_params(self.params))

    def step(
        self,
        state: ExplorationState,
        snapshot: MapSnapshot | None,
        p_WB,
        now: float,
        tilt_alarm=None,
        operator=(),
    ) -> ExplorationState:
        """tilt_alarm: the follower's [x, y, goal x, goal y] (empty or None: none); operator:
        OperatorRequests, those newer than the state's operator_id are acted on in order."""
        s = copy.deepcopy(state)
        alarm = np.zeros(0) if tilt_alarm is None else np.asarray(tilt_alarm, float).reshape(-1)
        s.clear_request = np.zeros(0)
        s.event = ""
        p_now = np.asarray(p_WB, dtype=float).reshape(-1)[:2]
        if s.start is None and snapshot is not None:
            s.start = p_now.copy()
        for req in sorted(operator or (), key=lambda r: r.id):
            if req.id > s.operator_id:
                self._operator(s, req)
        if s.mode in (ExplorationMode.PAUSED, ExplorationMode.WAITING):
            s.path, s.goal = _empty_path(), None
            return s
        if s.mode == ExplorationMode.DONE and s.operator_goal is None:
            return s
        if snapshot is None or snapshot.layers is None or 0 in snapshot.layers.shape:
            s.mode, s.event = ExplorationMode.WAITING_FOR_MAP, "no map"
            return s
        prm = self.params
        layers = snapshot.layers
        p = np.asarray(p_WB, dtype=float).reshape(-1)[:2]
        ij = layers.world_to_index(p)
        if not layers.contains_index(ij):
            s.mode, s.event = ExplorationMode.SELECTING, "robot outside map"
            s.path, s.goal = _empty_path(), None
            return s
        here = layers.cell_class[ij[0], ij[1]]
        if here in (CellClass.TRAVERSABLE, CellClass.FRONTIER):
            _remember_safe(s, p, prm.escape_min_m)
        elif here == CellClass.UNTRAVERSABLE:
            if not np.isfinite(s.escape_since):
                s.escape_since = now
            back = _escape_target(s, p, prm.escape_min_m, prm.escape_max_m)
            if back is not None and now - s.escape_since < prm.progress_timeout_s:
                s.mode, s.event = ExplorationMode.ESCAPING, "robot on untraversable cell: back"
                s.path = np.array([p, back])
                return s
            s.mode, s.event = ExplorationMode.CLEARING, "robot on untraversable cell"
            s.clear_request = np.array([p[0], p[1], prm.clear_radius])
            return s  # keep the path: the robot walks on while the map is cleared (4.3.6)
        raw = snapshot  # the map as the mapper made it (the escape's ground)
        if here == CellClass.GROWN:
            snapshot = _margin_freed(snapshot, p, prm.clear_radius)
            layers = snapshot.layers

        if s.operator_goal is not None:
            self._operator_step(s, layers, p, ij, now)
            return s
        wps = np.asarray(snapshot.waypoints, dtype=float).reshape(-1, 2)
        reason = ""
        if s.mode != ExplorationMode.FOLLOWING or s.goal is None:
            reason = "select"
        else:
            path_to_go, k = remaining_length(s.path, p)
            to_go = path_to_go + _beyond(s)
            codes = enterable_codes(layers.cell_class, ij)
            if alarm.size == 4 and np.linalg.norm(alarm[2:] - s.goal) <= prm.blacklist_radius:
                s.blacklist.add(s.goal, "tilt", now)  # the robot refused it: ground too steep
                reason = "tilt"
            elif np.linalg.norm(p - s.goal) <= prm.goal_reached_radius:
                # kept out for a while in case the map still lists it as a waypoint
                s.blacklist.add(s.goal, "reached", now)
                reason = "goal reached"
            elif len(wps) == 0 or np.min(np.linalg.norm(wps - s.goal, axis=1)) > (
                prm.goal_gone_radius
            ):
                reason = "goal gone"
            elif not path_is_valid(layers, np.vstack([p, s.path[k:]]), codes):
                reason = "path infeasible"
            elif (
                s.relay is not None
                and path_to_go
                <= (view_reached(prm, layers.resolution) if s.view else prm.relay_replan_m)
                and now - s.plan_time >= _RELAY_MIN_S
            ):
                reason = "relay reached"  # the window has moved on: plan the next stretch
            elif to_go < s.best_to_go - prm.progress_min:
                s.best_to_go, s.progress_time = to_go, now
            elif now - s.progress_time >= prm.progress_timeout_s:
                s.blacklist.add(s.goal, "no progress", now)
                reason = "no progress"
            if not reason and now - s.plan_time >= prm.replan_period_s:
                reason = "periodic replan"
        if reason:
            if reason in ("goal reached", "no progress", "tilt"):
                s.goal = None  # a retry of the same waypoint is a new attempt
            pursued = s.goal.copy() if reason == "relay reached" else None
            boxed = s.boxed
            self._plan(s, snapshot, p, wps, now, raw)
            if (
                pursued is not None
                and s.boxed == boxed
                and (s.goal is None or np.linalg.norm(s.goal - pursued) > prm.blacklist_radius)
                and self._dead_end(snapshot.layers, p, pursued)
            ):
                # at its relay, the waypoint has no relay apart from where the robot stands (a
                # dead end on this side): kept out like a failed one, else the robot turns back
                # to it as soon as it has left (its cost there is the straight line on)
                s.blacklist.add(pursued, "relay dead end", now)
            s.event = reason if not s.event else f"{reason}: {s.event}"
        return s

    def hold(self, state: ExplorationState, dt: float, operator=()) -> ExplorationState:
        """One update of dt seconds while the robot is held (its localization is lost: the
        follower stands). The mode, goal and path stay; the clocks that measure the robot's
        progress (no progress, escape, no goal, replan) stop, so standing still for a loss
        never blacklists the goal or ends the exploration. New operator requests are taken (a
        pause or a goal changes the mode now; the planning waits for the pose). The input state
        is not modified."""
        s = copy.deepcopy(state)
        s.event = ""
        for req in sorted(operator or (), key=lambda r: r.id):
            if req.id > s.operator_id:
                self._operator(s, req)
        s.progress_time += dt
        s.plan_time += dt
        s.escape_since += dt  # inf stays inf
        if s.no_goal_since is not None:
            s.no_goal_since += dt
        s.clear_request = np.zeros(0)
        s.event = f"held: localization lost{': ' + s.event if s.event else ''}"
        return s

    def _operator(self, s: ExplorationState, req: OperatorRequest) -> None:
        """Acts on one operator request (the mode changes; planning happens in the step)."""
        s.operator_id = req.id
        if req.kind in ("goal", "return_to_start"):
            goal = s.start if req.kind == "return_to_start" else req.goal
            if goal is None:
                s.operator_command, s.operator_result = req.id, "unreachable: no start yet"
                return
            s.operator_goal = np.asarray(goal, dtype=float).reshape(2).copy()
            s.operator_command, s.operator_wait = req.id, bool(req.wait_at_goal)
            s.operator_result = "following"
            s.view = False
            s.mode, s.goal, s.path, s.plan_time, s.relay = (
                ExplorationMode.OPERATOR_GOAL,
                None,
                _empty_path(),
                -np.inf,
                None,
            )
            s.event = f"operator {req.kind.replace('_', ' ')}"
        elif req.kind == "pause":
            if s.mode != ExplorationMode.PAUSED:
                s.resume_mode, s.mode = s.mode, ExplorationMode.PAUSED
            s.event = "operator pause"
        elif req.kind == "resume":
            if s.mode == ExplorationMode.PAUSED:
                back = s.resume_mode if s.resume_mode is not None else ExplorationMode.SELECTING
                s.mode = ExplorationMode.SELECTING if back == ExplorationMode.WAITING and (
                    s.operator_goal is None) else back  # fmt: skip
                s.resume_mode = None
            elif s.mode == ExplorationMode.WAITING:
                s.mode = ExplorationMode.SELECTING
            s.plan_time = -np.inf  # replan at once
            s.event = "operator resume"
        else:
            raise ValueError(f"unknown operator request kind {req.kind!r}; known: {OPERATOR_KINDS}")

    def _operator_step(self, s: ExplorationState, layers: DenseLayers, p, ij, now: float) -> None:
        """OPERATOR_GOAL: plan to the operator's goal with A* on the map, follow, replan when
        the path turns infeasible or every replan_period_s, end reached or unreachable."""
        prm = self.params
        was_following = s.mode == ExplorationMode.OPERATOR_GOAL  # not escaping, not paused
        s.mode = ExplorationMode.OPERATOR_GOAL
        goal = s.operator_goal
        if np.linalg.norm(p - goal) <= prm.goal_reached_radius:
            return self._operator_end(s, "reached", now)
        replan = not was_following or len(s.path) == 0 or now - s.plan_time >= prm.replan_period_s
        if not replan:
            to_go, k = remaining_length(s.path, p)
            to_go += _beyond(s)
            if not path_is_valid(
                layers, np.vstack([p, s.path[k:]]), enterable_codes(layers.cell_class, ij)
            ):
                replan, s.event = True, "operator goal: path infeasible"
            elif (
                s.relay is not None
                and to_go - _beyond(s) <= prm.relay_replan_m
                and now - s.plan_time >= _RELAY_MIN_S
            ):
                replan, s.event = True, "operator goal: relay reached"  # the window moved on
            elif to_go < s.best_to_go - prm.progress_min:
                s.best_to_go, s.progress_time = to_go, now
            elif now - s.progress_time >= prm.progress_timeout_s:
                return self._operator_end(s, "unreachable: no progress", now)
        if replan:
            # a goal beyond the map window is planned to its relay (the known cell nearest it,
            # goals.plan_to_waypoint) and on from there as the window follows the robot; the
            # A* then smoothed as for a waypoint
            planner = GridPlanner(layers, prm)
            r, relay = plan_to_waypoint(
                planner, p, goal, self.relay_margin_cells(layers), observe=False
            )  # the operator's goal, not a view of it
            if not r.ok:
                return self._operator_end(s, f"unreachable: {r.reason}", now)
            r.smoothed, r.window = smooth_path(
                layers, r.path, prm.smoothing_window, codes=planner.codes(p)
            )
            first = len(s.path) == 0
            s.goal, s.path, s.plan_time = goal.copy(), r.smoothed, now
            s.relay = None if relay is None else np.asarray(relay, float).copy()
            s.view = False
            if first:
                s.best_to_go, s.progress_time = remaining_length(s.path, p)[0] + _beyond(s), now
            s.event = s.event or (
                "operator goal: planned" if relay is None else "operator goal: planned to a relay"
            )

    def _operator_end(self, s: ExplorationState, result: str, now: float) -> None:
        s.operator_result, s.operator_goal = result, None
        s.goal, s.path, s.relay, s.view = None, _empty_path(), None, False
        s.mode = ExplorationMode.WAITING if s.operator_wait else ExplorationMode.SELECTING
        s.no_goal_since, s.plan_time = None, -np.inf
        s.event = f"operator goal {result}"

    def select_goal(self, layers: DenseLayers, p, wps, *, exclude=None, failures=None):
        """The goal among the waypoints (thesis 4.1: hexdrake.planning.goals.select_goal); a
        team's explorer weighs its teammates' claims here (hexdrake.team.coordination)."""
        return select_goal(layers, p, wps, self.params, exclude=exclude, failures=failures,
                           margin_cells=self.relay_margin_cells(layers))  # fmt: skip

    def _dead_end(self, layers: DenseLayers, p, goal) -> bool:
        """Whether the window holds no relay (or, for an unreachable waypoint, no view point)
        for the waypoint goal but the robot's place."""
        r, _ = plan_to_waypoint(GridPlanner(layers, self.params), p, goal,
                                self.relay_margin_cells(layers))  # fmt: skip
        return r.reason.startswith((NO_RELAY, NO_VIEW))

    def relay_margin_cells(self, layers: DenseLayers) -> int:
        """relay_margin_m in cells of the window (a relay lies at least this far inside)."""
        return int(np.ceil(self.params.relay_margin_m / float(layers.resolution) - 1e-9))

    def _plan(
        self, s: ExplorationState, snapshot: MapSnapshot, p, wps, now: float, raw=None
    ) -> None:
        escaping = s.mode == ExplorationMode.ESCAPING
        if escaping:
            s.mode = ExplorationMode.SELECTING  # back on safe ground
        prm = self.params
        layers = snapshot.layers
        failures: list = []
        s.blacklist.purge(now)
        mask = s.blacklist.mask(wps, now)
        choice = self.select_goal(layers, p, wps, exclude=mask, failures=failures)
        escape, boxed = None, False
        if choice is None and boxed_in(layers, p, wps, prm.escape_max_m):
            # the start failed, not the waypoints: boxed in where a way out over the margin
            # exists, or with the robot centre in a margin (its map changed around it)
            ground = (raw or snapshot).layers
            if escaping and _escape_still_valid(ground, s.path, wps, prm.escape_max_m):
                escape = s.path  # the same path: the follower keeps its place on it
            else:
                escape = escape_path(ground, p, wps, prm.escape_max_m)
            ij = ground.world_to_index(p)
            boxed = escape is not None or ground.cell_class[ij[0], ij[1]] == CellClass.GROWN
        if boxed:
            s.boxed += 1
            s.goal, s.no_goal_since = None, None  # not done: the start failed
            if escape is not None:
                new = escape is not s.path
                s.mode, s.path = ExplorationMode.ESCAPING, escape
                s.event = "boxed in: escape" if new else "boxed in: escaping"
                s.escapes += int(new)
            else:
                s.mode, s.path = ExplorationMode.CLEARING, _empty_path()
                s.event = "boxed in: no escape, clearing"
                s.clear_request = np.array([p[0], p[1], prm.clear_radius])
            return
        for w, why in failures:
            s.blacklist.add(w, why, now)
        if choice is None and np.any(mask):
            # Nothing else is left: retry the waypoints that are out only for a while rather
            # than give up early (their failures are not counted again).
            permanent = s.blacklist.mask(wps, now, permanent_only=True)
            choice = self.select_goal(layers, p, wps, exclude=permanent)
        if choice is None:
            s.goal, s.path = None, _empty_path()
            known = np.any(layers.cell_class != CellClass.UNKNOWN)
            if s.no_goal_since is None:
                s.no_goal_since = now
            if known and now - s.no_goal_since >= prm.done_confirm_s:
                s.mode, s.event = ExplorationMode.DONE, "no reachable waypoint"
            else:
                s.mode, s.event = ExplorationMode.SELECTING, "no goal"
            return
        same_goal = s.goal is not None and np.linalg.norm(choice.goal - s.goal) <= (
            prm.blacklist_radius
        )
        s.goal, s.path, s.plan_time = choice.goal, choice.path, now
        s.relay = None if choice.relay is None else np.asarray(choice.relay, float).copy()
        s.view = bool(choice.view)
        s.relays += int(s.relay is not None)
        s.mode, s.no_goal_since = ExplorationMode.FOLLOWING, None
        s.n_plans += 1
        if not same_goal:
            s.best_to_go, s.progress_time = remaining_length(s.path, p)[0] + _beyond(s), now


def _beyond(s: ExplorationState) -> float:
    """The way on from a relay to the goal beyond the window (at least the straight line; 0 for
    a path to the goal itself): counted in the progress towards it."""
    return 0.0 if s.relay is None else float(np.linalg.norm(s.goal - s.relay))


def _remember_safe(s: ExplorationState, p: np.ndarray, spacing: float) -> None:
    s.escape_since = np.inf
    s.escape_to = -1
    t = s.safe_trail
    if len(t) == 0 or np.linalg.norm(p - t[-1]) >= spacing / 2:
        s.safe_trail = np.vstack([t, p[None, :]])[-_SAFE_TRAIL:]


def _escape_target(s: ExplorationState, p: np.ndarray, min_m: float, max_m: float):
    """The safe position an escape walks back to: the one chosen is kept until the robot is
    within min_m / 2 of it, then the next older one at least min_m away (the trail does not
    change while the robot is off safe ground: only _remember_safe appends, and it ends the
    escape); a kept one that fell beyond max_m is dropped and the search starts again from the
    newest; None when no trail position lies between min_m and max_m. Chosen afresh at every
    step, the target flipped between two trail points a turn apart each time the robot came
    within min_m of the newer one: the robot turned back and forth on the spot (the full chimney
    at 0d8c8f2: 90 s, then `stuck`)."""
    t = s.safe_trail
    k = s.escape_to
    end = len(t)
    if 0 <= k < len(t):
        d = float(np.linalg.norm(t[k] - p))
        if min_m / 2 < d <= max_m:
            return t[k].copy()
        if d <= max_m:
            end = k  # reached: on to an older one
    i = _way_back(t[:end], p, min_m, max_m)
    s.escape_to = -1 if i is None else i
    return None if i is None else t[i].copy()


def _way_back(trail: np.ndarray, p: np.ndarray, min_m: float, max_m: float) -> int | None:
    """The index of the most recent safe position at least min_m (and at most max_m) from p,
    else None."""
    for i in range(len(trail) - 1, -1, -1):
        d = float(np.linalg.norm(trail[i] - p))
        if d > max_m:
            return None
        if d >= min_m:
            return i
    return None


_SAFE_TRAIL = 20  # positions kept
_RELAY_MIN_S = 1.0  # s, a relay reached replans at most this often


def _margin_freed(snapshot: MapSnapshot, p_W: np.ndarray, radius: float) -> MapSnapshot:
    """The snapshot with the GROWN cells within `radius` of p_W that are no nearer to an
    UNTRAVERSABLE cell than the cell of p_W made TRAVERSABLE (a copy): a robot in an obstacle's
    grown margin may plan out of it, never through the obstacle nor towards it."""
    L = snapshot.layers
    cls = L.cell_class.copy()
    here = L.world_to_index(p_W[:2])
    lo = np.maximum(L.world_to_index(p_W[:2] - radius), 0)
    hi = np.minimum(L.world_to_index(p_W[:2] + radius) + 1, L.shape)
    if np.all(hi > lo) and L.contains_index(here):
        ij = np.indices(tuple(hi - lo)).transpose(1, 2, 0) + lo
        near = np.linalg.norm(L.index_to_world(ij) - p_W[:2], axis=-1) <= radius
        box = cls[lo[0] : hi[0], lo[1] : hi[1]]
        d2 = _obstacle_distance2(L.cell_class, lo, hi, radius / L.resolution)
        d_here = d2[tuple(here - lo)]
        box[near & (box == CellClass.GROWN) & (d2 >= d_here - 1e-9)] = CellClass.TRAVERSABLE
    layers = DenseLayers(L.elevation, L.variance, cls, L.cost, L.origin, L.resolution)
    return MapSnapshot(layers, snapshot.waypoints, snapshot.time)


def _obstacle_distance2(cell_class: np.ndarray, lo, hi, reach_cells: float) -> np.ndarray:
    """Squared distance, in cells, from each cell of cell_class[lo:hi] to the nearest
    UNTRAVERSABLE cell, those up to a grown margin plus reach_cells beyond the box counted
    (a GROWN cell's obstacle is within its margin; inf beyond)."""
    pad = int(np.ceil(reach_cells)) + _MARGIN_PAD
    a = np.maximum(np.asarray(lo) - pad, 0)
    b = np.minimum(np.asarray(hi) + pad, cell_class.shape)
    untrav = cell_class[a[0] : b[0], a[1] : b[1]] == CellClass.UNTRAVERSABLE
    d2 = squared_distance(untrav)
    return d2[lo[0] - a[0] : hi[0] - a[0], lo[1] - a[1] : hi[1] - a[1]]


_MARGIN_PAD = 8  # cells: a grown margin is at most robot_radius / resolution (0.35 / 0.05 = 7)
_ENTER = (CellClass.TRAVERSABLE, CellClass.FRONTIER)


def _open_components(cell_class: np.ndarray, p_W, wps, reach: float, L: DenseLayers):
    """8-connected components of TRAVERSABLE / FRONTIER cells: (labels, open) where open[k]
    says component k leads on: it holds a waypoint or reaches farther than `reach` from p_W."""
    from scipy import ndimage

    lab, n = ndimage.label(np.isin(cell_class, _ENTER), structure=np.ones((3, 3), bool))
    is_open = np.zeros(n + 1, dtype=bool)
    if n == 0:
        return lab, is_open
    wij = L.world_to_index(np.asarray(wps, dtype=float).reshape(-1, 2))
    inside = np.all((wij >= 0) & (wij < np.array(L.shape)), axis=1)
    is_open[lab[wij[inside, 0], wij[inside, 1]]] = True
    # farther than reach: every cell outside the box of half-side reach + 1 cell around p_W
    lo = np.maximum(L.world_to_index(np.asarray(p_W)[:2] - reach) - 1, 0)
    hi = np.minimum(L.world_to_index(np.asarray(p_W)[:2] + reach) + 2, L.shape)
    far = np.ones(lab.shape, dtype=bool)
    far[lo[0] : hi[0], lo[1] : hi[1]] = False
    is_open[np.unique(lab[far])] = True
    is_open[0] = False
    return lab, is_open


def boxed_in(layers: DenseLayers, p_W, wps, reach: float) -> bool:
    """The robot at p_W cannot leave where it is: the cells of `layers` it can enter
    (TRAVERSABLE / FRONTIER, 8-connected to its own cell) hold no waypoint and lie within
    `reach` of it. False on an unknown or blocked own cell (other rules handle those). Also
    true in a world no wider than 2 reach: the explorer then escapes only where a way over a
    margin leads on, or when its centre is in a margin."""
    ij = layers.world_to_index(np.asarray(p_W, dtype=float).reshape(-1)[:2])
    if not layers.contains_index(ij) or layers.cell_class[ij[0], ij[1]] not in _ENTER:
        return False
    lab, is_open = _open_components(layers.cell_class, p_W, wps, reach, layers)
    return not is_open[lab[ij[0], ij[1]]]


def escape_path(layers: DenseLayers, p_W, wps, reach: float) -> np.ndarray | None:
    """The way out for a boxed-in robot (issue 12): the cheapest 8-connected path from the
    cell of p_W over GROWN, TRAVERSABLE and FRONTIER cells (never UNTRAVERSABLE or UNKNOWN)
    within `reach` of p_W to the nearest cell of a traversable component that leads on
    (hexdrake.planning.exploration.boxed_in). A step onto a GROWN cell costs its length times
    2 + 4 (1 - d / d_max), d its distance to the nearest UNTRAVERSABLE cell: the robot keeps as
    far from its obstacles as the margin allows. (K, 2) world points from p_W, or None."""
    import heapq

    p = np.asarray(p_W, dtype=float).reshape(-1)[:2]
    L = layers
    s = L.world_to_index(p)
    if not L.contains_index(s):
        return None
    lab, is_open = _open_components(L.cell_class, p, wps, reach, L)
    own = lab[s[0], s[1]]
    if is_open[own]:
        return None  # not boxed in: nothing to escape from
    lo = np.maximum(L.world_to_index(p - reach) - 1, 0)
    hi = np.minimum(L.world_to_index(p + reach) + 2, L.shape)
    cls = L.cell_class[lo[0] : hi[0], lo[1] : hi[1]]
    lab_box = lab[lo[0] : hi[0], lo[1] : hi[1]]
    target = is_open[lab_box] & (lab_box != own)
    ij = np.indices(cls.shape).transpose(1, 2, 0) + lo
    within = np.linalg.norm(L.index_to_world(ij) - p, axis=-1) <= reach
    ok = within & (np.isin(cls, _ENTER) | (cls == CellClass.GROWN))
    d = np.sqrt(_obstacle_distance2(L.cell_class, lo, hi, 0.0))
    d_max = max(float(np.max(d[cls == CellClass.GROWN], initial=1.0)), 1.0)
    factor = np.where(cls == CellClass.GROWN, 2.0 + 4.0 * (1.0 - np.minimum(d, d_max) / d_max), 1.0)
    start = (int(s[0] - lo[0]), int(s[1] - lo[1]))
    best = {start: 0.0}
    parent = {start: None}
    heap = [(0.0, start)]
    while heap:
        g, u = heapq.heappop(heap)
        if g > best[u]:
            continue
        if target[u]:
            cells = []
            while u is not None:
                cells.append(u)
                u = parent[u]
            cells = np.array(cells[::-1][1:], dtype=np.int64).reshape(-1, 2) + lo
            return np.vstack([p, L.index_to_world(cells)])
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                v = (u[0] + di, u[1] + dj)
                if (di or dj) and 0 <= v[0] < cls.shape[0] and 0 <= v[1] < cls.shape[1] and ok[v]:
                    gv = g + (1.4142135623730951 if di and dj else 1.0) * factor[v]
                    if gv < best.get(v, np.inf):
                        best[v], parent[v] = gv, u
                        heapq.heappush(heap, (gv, v))
    return None


def _escape_still_valid(layers: DenseLayers, path: np.ndarray, wps, reach: float) -> bool:
    """The escape path being followed still crosses no UNTRAVERSABLE or UNKNOWN cell and
    still ends on traversable ground that leads on."""
    if len(path) < 2:
        return False
    ij = layers.world_to_index(path)
    if not np.all((ij >= 0) & (ij < np.array(layers.shape))):
        return False
    c = layers.cell_class[ij[:, 0], ij[:, 1]]
    if np.any((c == CellClass.UNTRAVERSABLE) | (c == CellClass.UNKNOWN)):
        return False
    if c[-1] not in _ENTER:
        return False
    lab, is_open = _open_components(layers.cell_class, path[0], wps, reach, layers)
    return bool(is_open[lab[ij[-1, 0], ij[-1, 1]]])
