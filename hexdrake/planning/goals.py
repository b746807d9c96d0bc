"""Next-goal selection among the frontier waypoints, with a blacklist (thesis 4.1).

Waypoints are presorted by Euclidean distance; the closest ones are costed by A* and the least
path cost wins. Waypoints that failed (unreachable, no progress) are kept out for a while, with
an expiry that doubles on each repeated failure and becomes permanent after max_failures.

A* runs on the robot-centred cache window (4.3.1), but the waypoints are the whole map's. A
waypoint beyond the window is planned through a **relay**: the known, enterable cell of the
window's inner part nearest to it; its cost is the path to the relay plus the straight line on
(a lower bound). It is not a failure of the waypoint when no relay is reachable: the window
moves with the robot, and the waypoint is tried for itself once it lies inside.
"""

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from hexdrake.mapping.layers import CellClass, DenseLayers
from hexdrake.planning.astar import GOAL_OUTSIDE, GridPlanner, PlanResult
from hexdrake.planning.enterable import BLOCKED, KNOWN
from hexdrake.planning.params import PlannerParams
from hexdrake.planning.smoothing import smooth_path

# Failures that say nothing of the waypoint itself (a team's robot standing in the way,
# hexdrake.systems.team_exploration_system): kept out for a while, never for good.
STANDING_IN_THE_WAY = "a teammate standing in the way"
TEMPORARY_REASONS = frozenset({STANDING_IN_THE_WAY})


@dataclass
class BlacklistEntry:
    p_W: np.ndarray  # (2,) world position of the failed waypoint, m
    reason: str  # 'unreachable', 'expansion limit', 'goal blocked', 'no progress', ...
    time_added: float  # s, when it (last) failed
    expires: float  # s, when it may be tried again (inf: never)
    failures: int = 1  # how many times it failed (TEMPORARY_REASONS not counted)


@dataclass
class Blacklist:
    """Failed waypoints with a reason and an expiry; `radius` matches re-detected waypoints."""

    radius: float = 0.3  # m
    expiry_s: float = 60.0  # s, after the first failure; doubles with each further failure
    max_failures: int = 3  # after this many failures the waypoint is out for good
    entries: list[BlacklistEntry] = field(default_factory=list)

    @classmethod
    def from_params(cls, params: PlannerParams) -> "Blacklist":
        return cls(params.blacklist_radius, params.blacklist_expiry_s, params.max_failures)

    def add(self, p_W, reason: str, now: float) -> BlacklistEntry:
        """Counts a failure of the waypoint at p_W: out for expiry_s, doubled with each further
        failure, and for good after max_failures. A reason in TEMPORARY_REASONS is not the
        waypoint's failure: it keeps it out for expiry_s from now (or longer, if it was out
        longer already) and counts towards neither the doubling nor max_failures."""
        p = np.asarray(p_W, dtype=float).reshape(2)
        temporary = reason in TEMPORARY_REASONS
        for e in self.entries:
            if np.hypot(*(e.p_W - p)) <= self.radius:
                e.failures += 0 if temporary else 1
                e.reason, e.time_added = reason, now
                break
        else:
            e = BlacklistEntry(p.copy(), reason, now, now, failures=0 if temporary else 1)
            self.entries.append(e)
        if temporary:
            e.expires = max(e.expires, now + self.expiry_s)
        elif e.failures >= self.max_failures:
            e.expires = float("inf")
        else:
            e.expires = now + self.expiry_s * 2.0 ** (e.failures - 1)
        return e

    def active(self, now: float, *, permanent_only: bool = False) -> list[BlacklistEntry]:
        return [
            e
            for e in self.entries
            if e.expires > now and (e.expires == np.inf or not permanent_only)
        ]

    def mask(self, points_W, now: float, *, permanent_only: bool = False) -> np.ndarray:
        """(K,) bool: which of the (K, 2) points are blacklisted at time now."""
        pts = np.asarray(points_W, dtype=float).reshape(-1, 2)
        act = self.active(now, permanent_only=permanent_only)
        if not act or len(pts) == 0:
            return np.zeros(len(pts), dtype=bool)
        centres = np.array([e.p_W for e in act])
        d = np.linalg.norm(pts[:, None, :] - centres[None, :, :], axis=2)
        return np.any(d <= self.radius, axis=1)

    def purge(self, now: float) -> None:
        """Forget entries that expired more than 10 expiry periods ago (permanent ones stay;
        recently expired ones stay so that a repeated failure still doubles the expiry)."""
        self.entries = [e for e in self.entries if e.expires > now - 10 * self.expiry_s]


@dataclass
class GoalChoice:
    goal: np.ndarray  # (2,) the chosen waypoint, world m
    path: np.ndarray  # (K, 2) the smoothed path to it, world m
    cost: float  # A* path cost (ERRATA 7 model)
    index: int = -1  # index of the goal in the waypoints given
    result: PlanResult | None = None  # the full A* result
    failures: list[tuple[np.ndarray, str]] = field(default_factory=list)  # (waypoint, reason)
    relay: np.ndarray | None = None  # (2,) where the path ends when the goal is beyond the window

    @property
    def view(self) -> bool:
        """Whether the relay is a view point of an unreachable waypoint in the window."""
        return self.result is not None and self.result.view


NO_RELAY = f"{GOAL_OUTSIDE}: no relay"  # beyond the window, and no relay there for it
NO_VIEW = "no view point"  # unreachable in the window, and no cell to observe it from


def relay_point(layers: DenseLayers, codes: np.ndarray, goal_W, margin_cells: int = 0,
                start_ij=None):  # fmt: skip
    """The centre (2,) of the known, enterable cell (TRAVERSABLE or FRONTIER, `codes` KNOWN)
    nearest to goal_W among those at least margin_cells inside the window's border (whose
    classes the map does not keep) and, given start_ij, 8-connected to it through cells A*
    may enter (`codes` not BLOCKED: a cell behind a wall is no relay), or None if none."""
    return _nearest_cell(_relay_cells(layers, codes, margin_cells, start_ij), layers, goal_W)


def _relay_cells(layers, codes, margin_cells, start_ij) -> np.ndarray:
    cls = layers.cell_class
    known = codes == KNOWN
    ok = known & ((cls == CellClass.TRAVERSABLE) | (cls == CellClass.FRONTIER))
    m = int(margin_cells)
    if m > 0:
        if 2 * m >= min(cls.shape):
            return np.zeros_like(ok)
        inner = np.zeros_like(ok)
        inner[m:-m, m:-m] = True
        ok &= inner
    if start_ij is not None:  # connected through what A* may enter from the start
        i, j = (int(v) for v in start_ij)
        label, _ = ndimage.label(codes != BLOCKED, structure=np.ones((3, 3), dtype=bool))
        ok &= label == label[i, j] if label[i, j] > 0 else np.zeros_like(ok)
    return ok


def _nearest_cell(ok: np.ndarray, layers: DenseLayers, goal_W):
    ii, jj = np.nonzero(ok)
    if len(ii) == 0:
        return None
    g = (np.asarray(goal_W, dtype=float).reshape(2) - layers.origin) / layers.resolution - 0.5
    k = int(np.argmin((ii - g[0]) ** 2 + (jj - g[1]) ** 2))
    return layers.index_to_world(np.array([ii[k], jj[k]]))


def view_reached(params, resolution: float) -> float:
    """m, how near a view point counts as there: goal_reached_radius, at least one cell."""
    return max(float(params.goal_reached_radius), float(resolution))


def plan_to_waypoint(
    planner: GridPlanner,
    p_W,
    goal_W,
    margin_cells: int = 0,
    min_gain: float | None = None,
    observe: bool = True,
) -> tuple[PlanResult, np.ndarray | None]:
    """A* from p_W to a waypoint (unsmoothed), or, for one beyond the window, to its relay:
    (result, relay or None). The relay is relay_point's from the robot's cell (so never
    farther from the waypoint than the robot); it must lie at least min_gain (m) from the robot
    (planner.params.relay_replan_m when None: a relay reached sooner would replan at once;
    nearer, the robot stands where the window gets closest to the waypoint: a dead end).
    Through a relay the cost adds the straight line from the relay to the waypoint, and a
    failure's reason starts with GOAL_OUTSIDE (not the waypoint's failure), or with "start" when
    the robot's cell is at fault. With planner.params.observe_radius > 0 (and `observe`), a
    waypoint in the window that A* cannot enter or reach ("goal blocked", "unreachable") is
    planned the same way to the relay cell nearest it if that lies within observe_radius of it
    (a view point; the result's `view` is True); with the robot there already (within
    view_reached) the reason starts with NO_VIEW. The relay cells are computed once per planner
    and start."""
    if min_gain is None:
        min_gain = planner.params.relay_replan_m
    r = planner.plan(p_W, goal_W, smooth=False)
    observe = float(planner.params.observe_radius) if observe else 0.0
    outside = r.reason == GOAL_OUTSIDE
    # a view point only for a waypoint A* cannot enter or reach (not one it gave up on)
    if not (outside or (observe > 0.0 and r.reason in ("goal blocked", "unreachable"))):
        return r, None
    layers = planner.layers
    s_ij = layers.world_to_index(np.asarray(p_W, dtype=float).reshape(-1)[:2])
    if layers.cell_class[s_ij[0], s_ij[1]] in (CellClass.UNTRAVERSABLE, CellClass.GROWN):
        r.reason = "start blocked"  # as GridPlanner.plan says for a goal inside
        return r, None
    key = (int(s_ij[0]), int(s_ij[1]), int(margin_cells))
    cells = planner.memo.get(("relay cells", key))
    if cells is None:
        cells = _relay_cells(layers, planner.codes(p_W), margin_cells, s_ij)
        planner.memo[("relay cells", key)] = cells
    relay = _nearest_cell(cells, layers, goal_W)
    g = np.asarray(goal_W, dtype=float).reshape(-1)[:2]
    p = np.asarray(p_W, dtype=float).reshape(-1)[:2]
    if not outside:  # in the window but unreachable: a view point within observe_radius
        if relay is None or np.linalg.norm(relay - g) > observe:
            return r, None  # A*'s own reason
        if np.linalg.norm(relay - p) <= view_reached(planner.params, layers.resolution):
            r.reason = f"{NO_VIEW} but the robot's place ({r.reason})"
            return r, None
        first = r
        r = planner.plan(p_W, relay, smooth=False)
        if not r.ok:
            return first, None  # A*'s own answer for the waypoint
        r.cost += float(np.linalg.norm(g - relay))
        r.view = True
        return r, relay
    if relay is None or np.linalg.norm(relay - p) < min_gain:
        r.reason = f"{NO_RELAY} in the window apart from the robot's place"
        return r, None
    r = planner.plan(p_W, relay, smooth=False)
    if not r.ok:
        if not r.reason.startswith("start"):
            r.reason = f"{GOAL_OUTSIDE}: relay {r.reason}"
        return r, None
    r.cost += float(np.linalg.norm(g - relay))
    return r, relay


def select_goal(
    layers: DenseLayers,
    robot_W,
    waypoints_W,
    params: PlannerParams | None = None,
    *,
    exclude: np.ndarray | None = None,
    failures: list | None = None,
    margin_cells: int = 0,
) -> GoalChoice | None:
    """The waypoint of least A* path cost among the n_candidates closest reachable ones (4.1).

    exclude: (K,) bool of waypoints not to consider (e.g. Blacklist.mask). Waypoints that
    cannot be reached are skipped, and reported in GoalChoice.failures (and appended to the
    `failures` list when given, which also reports them when None is returned). At most
    params.max_goal_attempts A* searches are run. A waypoint beyond the window is costed
    through its relay (plan_to_waypoint; margin_cells: the window's border the map does not
    keep) and, unreachable, is skipped but not reported as a failure.
    """
    params = params or PlannerParams()
    wps = np.asarray(waypoints_W, dtype=float)
    if wps.size == 0:
        return None
    if wps.ndim != 2 or wps.shape[1] < 2:
        raise ValueError(f"waypoints_W must be a (K, 2) array of world points, got {wps.shape}")
    wps = wps[:, :2]
    p = np.asarray(robot_W, dtype=float).reshape(-1)[:2]
    order = np.argsort(np.linalg.norm(wps - p, axis=1), kind="stable")
    if exclude is not None:
        exclude = np.asarray(exclude, dtype=bool).reshape(-1)
        if exclude.shape[0] != wps.shape[0]:
            raise ValueError(f"exclude must have one flag per waypoint ({wps.shape[0]})")
        order = order[~exclude[order]]
    failed: list[tuple[np.ndarray, str]] = []
    if len(order) == 0:
        return None
    planner = GridPlanner(layers, params)  # one padded grid and buffers for all candidates
    best: GoalChoice | None = None
    reachable = 0
    for attempt, k in enumerate(order):
        if reachable >= params.n_candidates or attempt >= params.max_goal_attempts:
            break
        r, relay = plan_to_waypoint(planner, p, wps[k], margin_cells)  # smoothed: the winner
        if r.reason.startswith("start"):  # the robot's cell, not the waypoint, is at fault
            break
        if not r.ok:
            if not r.reason.startswith((GOAL_OUTSIDE, NO_VIEW)):
                failed.append((wps[k].copy(), r.reason))
            continue
        reachable += 1
        if best is None or r.cost < best.cost:
            best = GoalChoice(wps[k].copy(), r.smoothed, r.cost, int(k), r, relay=relay)
    if failures is not None:
        failures.extend(failed)
    if best is not None:
        best.failures = failed
        r = best.result
        r.smoothed, r.window = smooth_path(
            layers, r.path, params.smoothing_window, codes=planner.codes(p)
        )
        best.path = r.smoothed
    return best
