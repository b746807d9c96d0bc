"""Coordinated goals of a team (issue 14), after Burgard et al., "Coordinated multi-robot
exploration" (IEEE T-RO 2005): a robot chooses the frontier of highest utility = expected new
area - cost_weight * A* path cost, where the unknown cells a teammate's claimed goal will
uncover count only claim_discount of themselves and a frontier nearer to a teammate than to the
robot is discounted by closer_discount. Robots keep apart: each plans around its teammates'
footprints, and a robot yields (holds) while a teammate listed before it is near and in its
way, so two robots never drive into each other (narrow passages)."""

import numpy as np

from hexdrake.mapping.layers import CellClass, DenseLayers, MapSnapshot
from hexdrake.planning.astar import GOAL_OUTSIDE, GridPlanner
from hexdrake.planning.goals import GoalChoice, plan_to_waypoint
from hexdrake.planning.params import PlannerParams
from hexdrake.planning.smoothing import smooth_path
from hexdrake.team.params import MultiConfig


def expected_gain(layers: DenseLayers, goals_W, radius: float, claims_W=(), discount=0.1):
    """(K,) expected new area (m^2) at each goal (K, 2): the UNKNOWN cells within `radius`,
    those also within `radius` of a claimed goal (M, 2) counting `discount` of a cell each."""
    g = np.asarray(goals_W, dtype=float).reshape(-1, 2)
    c = np.asarray(claims_W, dtype=float).reshape(-1, 2)
    res = layers.resolution
    r_cells = int(np.ceil(radius / res))
    unknown = layers.cell_class == CellClass.UNKNOWN
    out = np.zeros(len(g))
    for k, p in enumerate(g):
        ij = layers.world_to_index(p)
        lo = np.maximum(ij - r_cells, 0)
        hi = np.minimum(ij + r_cells + 1, layers.shape)
        if np.any(hi <= lo):
            continue
        ii, jj = np.mgrid[lo[0] : hi[0], lo[1] : hi[1]]
        centres = layers.index_to_world(np.stack([ii, jj], axis=-1))
        near = np.linalg.norm(centres - p, axis=-1) <= radius
        cells = near & unknown[lo[0] : hi[0], lo[1] : hi[1]]
        weight = np.ones(cells.shape)
        for q in c:
            weight[np.linalg.norm(centres - q, axis=-1) <= radius] = discount
        out[k] = float(np.sum(weight[cells])) * res * res
    return out


def utilities(gains, costs, goals_W, robot_W, teammates_W, multi: MultiConfig):
    """(K,) utility of each goal: gain (discounted when a teammate is nearer to the goal than
    the robot, straight line) - cost_weight * path cost."""
    g = np.asarray(goals_W, dtype=float).reshape(-1, 2)
    gains = np.array(gains, dtype=float)
    t = np.asarray(teammates_W, dtype=float).reshape(-1, 2)
    if len(t):
        mine = np.linalg.norm(g - np.asarray(robot_W, float)[:2], axis=1)
        theirs = np.min(np.linalg.norm(g[:, None, :] - t[None, :, :], axis=2), axis=1)
        gains[theirs < mine] *= multi.closer_discount
    return gains - multi.cost_weight * np.asarray(costs, dtype=float)


def select_team_goal(
    layers: DenseLayers,
    robot_W,
    waypoints_W,
    params: PlannerParams,
    multi: MultiConfig,
    *,
    claims_W=(),
    teammates_W=(),
    taken_W=(),
    exclude=None,
    failures: list | None = None,
    margin_cells: int = 0,
) -> GoalChoice | None:
    """The reachable waypoint of highest utility among the n_candidates nearest reachable ones
    (select_goal's candidates, at most max_goal_attempts A* runs; one beyond the window through
    its relay, hexdrake.planning.goals.plan_to_waypoint). The waypoints within
    gain_radius_m of a goal in taken_W (M, 2: those claimed by the teammates listed before the
    robot) come after all the others: the nearest untaken ones are the candidates (one robot
    alone has the same as before)."""
    wps = np.asarray(waypoints_W, dtype=float).reshape(-1, 2)
    if len(wps) == 0:
        return None
    p = np.asarray(robot_W, dtype=float).reshape(-1)[:2]
    dist = np.linalg.norm(wps - p, axis=1)
    c = np.asarray(taken_W, dtype=float).reshape(-1, 2)
    c = c[np.all(np.isfinite(c), axis=1)]
    if len(c):
        claimed = np.min(np.linalg.norm(wps[:, None] - c[None], axis=2), axis=1) <= (
            multi.gain_radius_m
        )
        dist = dist + np.where(claimed, 1e6, 0.0)  # after every unclaimed one
    order = np.argsort(dist, kind="stable")
    if exclude is not None:
        order = order[~np.asarray(exclude, dtype=bool).reshape(-1)[order]]
    if len(order) == 0:
        return None
    planner = GridPlanner(layers, params)
    found, failed = [], []
    n_cand = params.n_candidates
    for attempt, k in enumerate(order):
        if len(found) >= n_cand or attempt >= params.max_goal_attempts:
            break
        r, relay = plan_to_waypoint(planner, p, wps[k], margin_cells)
        if r.reason.startswith("start"):
            break
        if not r.ok:
            if not r.reason.startswith(GOAL_OUTSIDE):
                failed.append((wps[k].copy(), r.reason))
            continue
        found.append((int(k), r, relay))
    if failures is not None:
        failures.extend(failed)
    if not found:
        return None
    idx = np.array([k for k, _, _ in found])
    costs = np.array([r.cost for _, r, _ in found])
    gains = expected_gain(layers, wps[idx], multi.gain_radius_m, claims_W, multi.claim_discount)
    u = utilities(gains, costs, wps[idx], p, teammates_W, multi)
    best = int(np.argmax(u))
    k, r, relay = found[best]
    r.smoothed, r.window = smooth_path(
        layers, r.path, params.smoothing_window, codes=planner.codes(p)
    )
    return GoalChoice(wps[k].copy(), r.smoothed, r.cost, k, r, failed, relay=relay)


def with_teammates(snapshot: MapSnapshot, teammates_W, radius: float, free_W=None,
                   free_radius: float = 0.0) -> MapSnapshot:  # fmt: skip
    """The snapshot with the known cells within `radius` of each teammate (M, 2) UNTRAVERSABLE
    (a copy), so a plan keeps the robot's centre that far from every teammate's; the cells
    within free_radius of free_W (the robot itself) are left as they are."""
    t = np.asarray(teammates_W, dtype=float).reshape(-1, 2)
    L = snapshot.layers
    if len(t) == 0 or L is None or 0 in L.shape:
        return snapshot
    cls = L.cell_class.copy()
    r = int(np.ceil(radius / L.resolution))
    for q in t:
        ij = L.world_to_index(q)
        lo = np.maximum(ij - r, 0)
        hi = np.minimum(ij + r + 1, L.shape)
        if np.any(hi <= lo):
            continue
        ii, jj = np.mgrid[lo[0] : hi[0], lo[1] : hi[1]]
        centres = L.index_to_world(np.stack([ii, jj], -1))
        near = np.linalg.norm(centres - q, axis=-1) <= radius
        if free_W is not None:
            near &= np.linalg.norm(centres - np.asarray(free_W)[:2], axis=-1) > free_radius
        box = cls[lo[0] : hi[0], lo[1] : hi[1]]
        box[near & (box != CellClass.UNKNOWN)] = CellClass.UNTRAVERSABLE
    layers = DenseLayers(L.elevation, L.variance, cls, L.cost, L.origin, L.resolution)
    return MapSnapshot(layers, snapshot.waypoints, snapshot.time)


def must_yield(p_W, path_W, higher_W, radius: float, clearance: float, headings=None) -> bool:
    """Whether a robot at p_W (2,) following path_W (K, 2) holds for the teammates listed before
    it (M, 2): one is within `radius` and either within `clearance` of the path's part within
    `radius` ahead of the robot (from its vertex nearest the robot), or within 45 deg of the
    robot's direction of travel (_first_leg: LEAD_M ahead along that part; not the path's
    first vertex, which can lie behind the robot). headings (M, 2): the
    unit directions the teammates are going in (zeros: unknown); a teammate is not yielded to
    while the two draw apart: it goes away from the robot (its heading within 60 deg of the
    direction from the robot to it) or the robot's path leaves it behind (its direction of
    travel within 60 deg of the direction from it to the robot). A column going the same way does not
    stop; head on, or across, the robot yields."""
    p = np.asarray(p_W, dtype=float).reshape(2)
    h = np.asarray(higher_W, dtype=float).reshape(-1, 2)
    path = np.asarray(path_W, dtype=float).reshape(-1, 2)
    if len(h) == 0 or len(path) == 0:
        return False
    hd = np.zeros_like(h) if headings is None else np.asarray(headings, float).reshape(-1, 2)
    pts = np.vstack([p, path_from_robot(p, path)])
    near_path = pts[np.cumsum(np.r_[0, np.linalg.norm(np.diff(pts, axis=0), axis=1)]) <= radius]
    ahead = _first_leg(p, path)
    ahead_n = float(np.linalg.norm(ahead))
    apart = np.cos(np.pi / 3)
    for q, v in zip(h, hd, strict=True):
        d = q - p
        dist = float(np.linalg.norm(d))
        if dist > radius:
            continue
        if dist > 0 and np.linalg.norm(v) > 0.5 and float(np.dot(v, d)) >= apart * dist:
            continue  # it goes away from the robot
        if dist > 0 and ahead_n > 0 and float(np.dot(ahead, -d)) >= apart * dist * ahead_n:
            continue  # the robot goes away from it
        if _segment_distance(near_path, q) <= clearance:
            return True
        if (
            ahead_n > 0
            and dist > 0
            and float(np.dot(d, ahead)) >= np.cos(np.pi / 4) * dist * ahead_n
        ):
            return True
    return False


LEAD_M = 0.25  # m ahead along its path where a robot's direction of travel is taken


def path_from_robot(p: np.ndarray, path: np.ndarray) -> np.ndarray:
    """The part of the path still ahead of a robot at p: from its vertex nearest p on. A path
    starts where the robot stood when it was planned; the robot has since moved along it (or
    drifted a few cm off it), so the vertices before the nearest one lie behind it."""
    if len(path) == 0:
        return path
    return path[int(np.argmin(np.linalg.norm(path - p, axis=1))) :]


def _first_leg(p: np.ndarray, path: np.ndarray, lead: float = LEAD_M) -> np.ndarray:
    """The vector from p to where its path goes: the first vertex more than `lead` from p
    after the one nearest p (else the path's end when more than 5 cm away; zeros: none).
    Not the path's first vertex more than 5 cm away: that is often behind the robot (where it
    stood when the path was planned), and a robot would take itself to be heading back."""
    ahead = path_from_robot(p, path)
    if len(ahead) == 0:
        return np.zeros(2)
    d = np.linalg.norm(ahead - p, axis=1)
    far = d > lead
    if far.any():
        return ahead[np.argmax(far)] - p
    return (ahead[-1] - p) if d[-1] > 0.05 else np.zeros(2)


def goal_conflicts(goal_W, higher_goals_W, radius: float) -> np.ndarray:
    """(M,) whether each claimed goal of a teammate listed before the robot (M, 2) lies
    within `radius` of the robot's goal (2,): their expected new areas overlap, and the robot
    listed later gives its goal up (chooses again, the claim discounted)."""
    g = np.asarray(goal_W, dtype=float).reshape(2)
    h = np.asarray(higher_goals_W, dtype=float).reshape(-1, 2)
    ok = np.all(np.isfinite(h), axis=1)
    return ok & (np.linalg.norm(np.where(ok[:, None], h, 0.0) - g, axis=1) <= radius)


def in_front(p_W, path_W, teammates_W, radius: float, half_angle: float = np.pi / 3) -> bool:
    """Whether a teammate (M, 2) stands within `radius` of p_W and within half_angle of the
    robot's direction of travel on the path (K, 2) (_first_leg): driving on would run into
    it."""
    p = np.asarray(p_W, dtype=float).reshape(2)
    t = np.asarray(teammates_W, dtype=float).reshape(-1, 2)
    path = np.asarray(path_W, dtype=float).reshape(-1, 2)
    if len(t) == 0 or len(path) == 0:
        return False
    a = _first_leg(p, path)
    if not np.any(a):
        return False
    a = a / np.linalg.norm(a)
    for q in t:
        d = q - p
        n = float(np.linalg.norm(d))
        if 0 < n <= radius and float(np.dot(d, a)) >= np.cos(half_angle) * n:
            return True
    return False


def give_way_spot(layers: DenseLayers, p_W, other_W, teammates_W, footprint: float,
                  heading=None):  # fmt: skip
    """Where a robot at p_W steps aside for a teammate at other_W: a TRAVERSABLE cell 0.3-0.9 m
    to either side of the line between them (else 0.3-0.6 m back, away from it), reached in a
    straight line over known free cells, that keeps two footprints and 0.1 m from every
    teammate; None when there is none. Without the teammate's heading the cell of least
    distance cost (farthest from obstacles) is taken; with it (the unit direction the teammate
    is going in, (2,)) the cell farthest from the line it is coming along, on the side the
    robot already is (in a corridor: against the wall it is nearer, not into the middle)."""
    p = np.asarray(p_W, dtype=float).reshape(2)
    q = np.asarray(other_W, dtype=float).reshape(2)
    t = np.asarray(teammates_W, dtype=float).reshape(-1, 2)
    h = None if heading is None else np.asarray(heading, dtype=float).reshape(2)
    if h is not None and np.linalg.norm(h) < 0.5:
        h = None
    u = p - q
    n = float(np.linalg.norm(u))
    u = u / n if n > 1e-9 else np.array([1.0, 0.0])
    side = np.array([-u[1], u[0]])
    if h is not None:
        # across its line of travel, to the robot's side of it (both when on the line)
        lat = np.array([-h[1], h[0]])
        sgn = float(np.sign(np.dot(lat, p - q)))
        sides = (lat,) if sgn > 0 else (-lat,) if sgn < 0 else (lat, -lat)
        tries = [(d, v) for d in (0.3, 0.45, 0.6, 0.75, 0.9) for v in sides]
        tries += [(d, (v + h) / np.sqrt(2)) for d in (0.3, 0.45, 0.6) for v in sides]
        tries += [(None, None)] + [(d, v) for d in (0.3, 0.45, 0.6, 0.75, 0.9)
                                   for v in ((-s_ for s_ in sides) if sgn else ())]  # fmt: skip
        tries += [(None, None)] + [(d, u) for d in (0.3, 0.45, 0.6)]
    else:
        # to either side first (never along the line: the teammate comes that way); back,
        # away from it, only when neither side has room
        tries = [(d, v) for d in (0.3, 0.45, 0.6, 0.75, 0.9) for v in (side, -side)]
        tries += [(None, None)] + [(d, u) for d in (0.3, 0.45, 0.6)]
    best, best_cost = None, np.inf
    for d, v in tries:
        if d is None:
            if best is not None:
                break
            continue
        c = p + d * v
        ij = layers.world_to_index(c)
        if not layers.contains_index(ij):
            continue
        if layers.cell_class[ij[0], ij[1]] != CellClass.TRAVERSABLE:
            continue
        if len(t) and np.min(np.linalg.norm(t - c, axis=1)) < 2 * footprint + 0.1:
            continue
        # straight-line clear of obstacles from p (sampled at the cell size)
        k = max(2, int(np.ceil(d / layers.resolution)) + 1)
        line = p + np.linspace(0, 1, k)[:, None] * (c - p)
        line = line[np.linalg.norm(line - p, axis=1) > footprint]  # under itself: unseen
        lij = layers.world_to_index(line)
        inside = layers.contains_index(lij)
        cls = layers.cell_class[lij[inside, 0], lij[inside, 1]]
        if not inside.all() or np.any(
            (cls == CellClass.UNTRAVERSABLE) | (cls == CellClass.UNKNOWN)
        ):
            continue
        if h is not None:  # farthest from its line of travel; then room
            cost = -abs(float(np.dot(np.array([-h[1], h[0]]), c - q)))
            cost += 0.01 * float(layers.cost[ij[0], ij[1]])
        else:
            cost = float(layers.cost[ij[0], ij[1]]) - 0.05 * d  # prefer room, then distance
        if cost < best_cost:
            best, best_cost = c, cost
    return best


def _segment_distance(poly: np.ndarray, q: np.ndarray) -> float:
    if len(poly) == 1:
        return float(np.linalg.norm(poly[0] - q))
    a, b = poly[:-1], poly[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", q - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab),
                                                              1e-12), 0, 1)  # fmt: skip
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - q, axis=1)))
