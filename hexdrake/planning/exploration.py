"""The exploration policy of thesis 4.1 as a pure mode machine (the ExplorationSystem runs it).

At each map update (5 Hz) the current path is checked for feasibility and the goal replanned at
once when it is not; otherwise it is replanned every replan_period_s. A robot centre in the grown
margin of an obstacle plans out of it: the GROWN cells within clear_radius of it are enterable
for that plan (the map is not touched, so the path cannot cross the obstacle itself). A robot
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
from hexdrake.planning.astar import GridPlanner
from hexdrake.planning.enterable import enterable_codes
from hexdrake.planning.goals import Blacklist, select_goal
from hexdrake.planning.params import PlannerParams
from hexdrake.planning.smoothing import path_is_valid


class ExplorationMode(IntEnum):
    WAITING_FOR_MAP = 0  # no map (or an empty one) has arrived yet
    SELECTING = 1  # no goal: select one at each map update
    FOLLOWING = 2  # a goal and a feasible path
    CLEARING = 3  # the robot centre is on an untraversable cell: clearing requested
    DONE = 4  # no reachable waypoint left (absorbing)
    ESCAPING = 5  # the robot centre is on an untraversable cell: back to the last safe cell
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
    start: np.ndarray | None = None  # (2,) the first position seen ("return to start")
    operator_id: int = -1  # the last OperatorRequest handled
    operator_command: int = -1  # the request whose goal is (or was last) pursued
    operator_goal: np.ndarray | None = None  # (2,) while an operator goal is pursued
    operator_wait: bool = False  # wait at the operator goal instead of exploring again
    operator_result: str = ""  # "following", "reached", "unreachable: <reason>"
    resume_mode: ExplorationMode | None = None  # the mode a PAUSED robot resumes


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
            back = _way_back(s.safe_trail, p, prm.escape_min_m, prm.escape_max_m)
            if back is not None and now - s.escape_since < prm.progress_timeout_s:
                s.mode, s.event = ExplorationMode.ESCAPING, "robot on untraversable cell: back"
                s.path = np.array([p, back])
                return s
            s.mode, s.event = ExplorationMode.CLEARING, "robot on untraversable cell"
            s.clear_request = np.array([p[0], p[1], prm.clear_radius])
            return s  # keep the path: the robot walks on while the map is cleared (4.3.6)
        elif here == CellClass.GROWN:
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
            to_go, k = remaining_length(s.path, p)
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
            self._plan(s, snapshot, p, wps, now)
            s.event = reason if not s.event else f"{reason}: {s.event}"
        return s

    def hold(self, state: ExplorationState, dt: float) -> ExplorationState:
        """One update of dt seconds while the robot is held (its localization is lost: the
        follower stands). The mode, goal and path stay; the clocks that measure the robot's
        progress (no progress, escape, no goal, replan) stop, so standing still for a loss
        never blacklists the goal or ends the exploration. The input state is not modified."""
        s = copy.deepcopy(state)
        s.progress_time += dt
        s.plan_time += dt
        s.escape_since += dt  # inf stays inf
        if s.no_goal_since is not None:
            s.no_goal_since += dt
        s.clear_request = np.zeros(0)
        s.event = "held: localization lost"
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
            s.mode, s.goal, s.path, s.plan_time = (
                ExplorationMode.OPERATOR_GOAL,
                None,
                _empty_path(),
                -np.inf,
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
            if not path_is_valid(
                layers, np.vstack([p, s.path[k:]]), enterable_codes(layers.cell_class, ij)
            ):
                replan, s.event = True, "operator goal: path infeasible"
            elif to_go < s.best_to_go - prm.progress_min:
                s.best_to_go, s.progress_time = to_go, now
            elif now - s.progress_time >= prm.progress_timeout_s:
                return self._operator_end(s, "unreachable: no progress", now)
        if replan:
            r = GridPlanner(layers, prm).plan(p, goal)
            if not r.ok:
                return self._operator_end(s, f"unreachable: {r.reason}", now)
            first = len(s.path) == 0
            s.goal, s.path, s.plan_time = goal.copy(), r.smoothed, now
            if first:
                s.best_to_go, s.progress_time = remaining_length(s.path, p)[0], now
            s.event = s.event or "operator goal: planned"

    def _operator_end(self, s: ExplorationState, result: str, now: float) -> None:
        s.operator_result, s.operator_goal = result, None
        s.goal, s.path = None, _empty_path()
        s.mode = ExplorationMode.WAITING if s.operator_wait else ExplorationMode.SELECTING
        s.no_goal_since, s.plan_time = None, -np.inf
        s.event = f"operator goal {result}"

    def select_goal(self, layers: DenseLayers, p, wps, *, exclude=None, failures=None):
        """The goal among the waypoints (thesis 4.1: hexdrake.planning.goals.select_goal); a
        team's explorer weighs its teammates' claims here (hexdrake.team.coordination)."""
        return select_goal(layers, p, wps, self.params, exclude=exclude, failures=failures)

    def _plan(self, s: ExplorationState, snapshot: MapSnapshot, p, wps, now: float) -> None:
        if s.mode == ExplorationMode.ESCAPING:
            s.mode = ExplorationMode.SELECTING  # back on safe ground
        prm = self.params
        layers = snapshot.layers
        failures: list = []
        s.blacklist.purge(now)
        mask = s.blacklist.mask(wps, now)
        choice = self.select_goal(layers, p, wps, exclude=mask, failures=failures)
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
        s.mode, s.no_goal_since = ExplorationMode.FOLLOWING, None
        s.n_plans += 1
        if not same_goal:
            s.best_to_go, s.progress_time = remaining_length(s.path, p)[0], now


def _remember_safe(s: ExplorationState, p: np.ndarray, spacing: float) -> None:
    s.escape_since = np.inf
    t = s.safe_trail
    if len(t) == 0 or np.linalg.norm(p - t[-1]) >= spacing / 2:
        s.safe_trail = np.vstack([t, p[None, :]])[-_SAFE_TRAIL:]


def _way_back(trail: np.ndarray, p: np.ndarray, min_m: float, max_m: float):
    """The most recent safe position at least min_m (and at most max_m) from p, else None."""
    for q in trail[::-1]:
        d = float(np.linalg.norm(q - p))
        if d > max_m:
            return None
        if d >= min_m:
            return q.copy()
    return None


_SAFE_TRAIL = 20  # positions kept


def _margin_freed(snapshot: MapSnapshot, p_W: np.ndarray, radius: float) -> MapSnapshot:
    """The snapshot with the GROWN cells within `radius` of p_W made TRAVERSABLE (a copy): a
    robot in an obstacle's grown margin may plan out of it, never through the obstacle."""
    L = snapshot.layers
    cls = L.cell_class.copy()
    lo = np.maximum(L.world_to_index(p_W[:2] - radius), 0)
    hi = np.minimum(L.world_to_index(p_W[:2] + radius) + 1, L.shape)
    if np.all(hi > lo):
        ij = np.indices(tuple(hi - lo)).transpose(1, 2, 0) + lo
        near = np.linalg.norm(L.index_to_world(ij) - p_W[:2], axis=-1) <= radius
        box = cls[lo[0] : hi[0], lo[1] : hi[1]]
        box[near & (box == CellClass.GROWN)] = CellClass.TRAVERSABLE
    layers = DenseLayers(L.elevation, L.variance, cls, L.cost, L.origin, L.resolution)
    return MapSnapshot(layers, snapshot.waypoints, snapshot.time)
