"""The mapping pipeline of the exploration loop with its SLAM back end: what the mapping stage
does at each map update (thesis 4.1, 4.3, plus loop closure, which the thesis does not have).

Per update (`MappingPipeline.update`, a function of the state it is given):
1. the scan is checked (non-finite points and poses, empty scans: skipped with a counted reason);
2. with the back end on, the odometry pose is corrected by the pose graph's latest node, the
   scan is fused into the open submap (a new one every `submap_distance` m or
   `submap_period_s` s) and inserted into the live elevation map at the corrected pose;
3. once every `attempt_period_s`, the scan is registered on the earlier submap that saw the same
   place (hexdrake.slam.registration); an accepted closure is added to the pose graph
   (hexdrake.slam.pose_graph), which is re-solved, and every submap whose anchor moved has the
   tiles it covers re-fused from the submaps there at their new poses: a job queued in the state
   and spread over the following updates (`refuse_points_per_update`), built on the side and
   swapped in when complete, so no update stalls and the map is never half re-fused;
4. the map is processed around the robot (five operations), and a queued window elsewhere;
5. the explorer's clear request is applied (4.3.6).

A closed submap that lies mostly on an older one it was registered on is fused into it, so a
revisited place adds no memory. Raw scans are never kept. Everything lives in `SlamState`, whose
deep copy shares the closed submaps and the map's storage (copy-on-write), so the Drake
Context holds it cheaply.
"""

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import chi2

from hexdrake.localization.params import LoopClosureParams
from hexdrake.mapping.elevation_map import ElevationMap
from hexdrake.mapping.fusion import cloud_height_sigma, place_cloud
from hexdrake.mapping.params import MapParams
from hexdrake.slam.pose_graph import delta_transform, make_pose_graph
from hexdrake.slam.registration import (
    IcpResult,
    LazyNormals,
    RegistrationJob,
    icp_small_gicp,
    near_mask,
    near_points,
    voxel_downsample,
    voxel_mean,
)
from hexdrake.slam.submap import Submap
from hexdrake.timing import StageTimes


@dataclass
class RefuseJob:
    """Re-fusing the tiles `tiles` from the submaps `order` (ids, oldest first; -1: the open
    submap, always last) into a map on the side."""

    tiles: np.ndarray  # (K, 2) tile coordinates
    order: list[int]
    staging: ElevationMap
    next: int = 0
    last_s0: float | None = None

    def __deepcopy__(self, memo):
        import copy

        return RefuseJob(self.tiles, list(self.order), copy.deepcopy(self.staging, memo),
                         self.next, self.last_s0)  # fmt: skip


@dataclass
class ClosureTask:
    """A closure being registered over several updates: the scan's node and odometry pose, the
    earlier submap's id and node, and the registration job."""

    job: RegistrationJob
    node: int
    old_node: int
    old_id: int
    X: np.ndarray  # (4, 4) the scan's (base-corrected) odometry pose
    tracking: bool = False  # started while tracking an earlier visit

    def __deepcopy__(self, memo):
        import copy

        return ClosureTask(copy.deepcopy(self.job, memo), self.node, self.old_node, self.old_id,
                           self.X, self.tracking)  # fmt: skip


def _yaw_lever(trail: np.ndarray, s_c: float, xy_c, s_now: float, xy_now) -> np.ndarray:
    """(2,) d(position error)/d(heading-rate error) over the path from path length s_c (at
    xy_c) to s_now (at xy_now) through the trail's (s, x, y) rows between: a rate error dr
    turns the step at path length s by dr (s - s_c), which moves the end by that angle times
    the step turned by 90 deg. For a straight path it is the displacement turned, times half
    the path length."""
    rows = trail[(trail[:, 0] > s_c) & (trail[:, 0] < s_now)]
    ss = np.r_[s_c, rows[:, 0], s_now]
    xy = np.vstack([np.asarray(xy_c, dtype=float)[:2], rows[:, 1:3],
                    np.asarray(xy_now, dtype=float)[:2]])  # fmt: skip
    step = np.diff(xy, axis=0)
    arm = 0.5 * (ss[:-1] + ss[1:]) - s_c
    return np.array([-(arm @ step[:, 1]), arm @ step[:, 0]])


@dataclass
class MatchTask:
    """Scan-to-map matching in progress (the local SLAM): the registration job of a scan, the
    path length at it and the ids of the submaps it is registered on."""

    job: RegistrationJob
    s: float  # m, path length at its scan
    on: set = field(default_factory=set)
    tracking: bool = False  # started while tracking an earlier visit
    # the content it is registered on: the path since its mean path length, and the matched
    # odometry's displacement since (the lever of the drift rates; match_lever)
    ds_content: float = math.nan
    d_content: np.ndarray | None = None
    # (2,) the position error a unit heading-rate error made on the way since: the sum over the
    # path of (path length since the content) x (the step turned by 90 deg)
    yaw_lever: np.ndarray | None = None

    def __deepcopy__(self, memo):
        import copy

        return MatchTask(copy.deepcopy(self.job, memo), self.s, set(self.on), self.tracking,
                         self.ds_content, self.d_content, self.yaw_lever)  # fmt: skip


@dataclass
class SlamState:
    """The mapping stage's whole state (abstract state of the Drake Context)."""

    map: ElevationMap
    graph: object | None = None  # GtsamPoseGraph | PoseGraph (None: back end off)
    submaps: dict = field(default_factory=dict)  # id -> closed Submap
    open: Submap | None = None
    fused: dict = field(default_factory=dict)  # id -> correction (4x4) it was last fused at
    base: np.ndarray = field(default_factory=lambda: np.eye(4))  # carried over a map clear
    # the scan matching's correction of the (base-corrected) odometry: local @ base @ X_odom is
    # the matched odometry the submaps and the pose graph are built on
    local: np.ndarray = field(default_factory=lambda: np.eye(4))
    match: "MatchTask | None" = None  # a scan-to-map matching in progress
    last_match_t: float = -math.inf
    last_match_s: float = -math.inf  # m, path length at the last matching started
    matched_s: float = 0.0  # m, path length at the last accepted matching
    matched_c: np.ndarray | None = None  # (2,) the scan's position there (the yaw's pivot)
    # (6, 6) covariance of the matched odometry's error (yaw, x, y, z, the heading drift
    # rate's and the scale's) there: the matching is a Kalman update of `local`, `heading_rate`
    # and `scale` (the odometry's drift since against the registration's noise)
    local_P: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))
    # rad/m, the yaw per metre of path that takes the odometry's heading drift out (its negative)
    heading_rate: float = 0.0
    scale: float = 0.0  # the odometry's scale error (m per m of its displacement), taken out
    # (s, x, y) of the matched odometry every 0.1 m of path over the last match_window and a
    # metre more (match_lever): where the content a matching lands on was seen from
    trail: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    match_updates: int = 0
    s: float = 0.0  # m, path length of the (base-corrected) odometry
    # the pose-graph node the pose is on now (its correction applies), the path length when it
    # became so, and whether it is an earlier visit's node reused on a revisit (tracking: no
    # nodes are added, the scans are matched on the earlier visit's submaps)
    node: int = -1
    node_s: float = 0.0
    tracking: bool = False
    localized_s: float = -math.inf  # m, at the last closure (or matching while tracking)
    last_xy: np.ndarray | None = None
    last_attempt_t: float = -math.inf
    next_id: int = 0
    closed_on: set = field(default_factory=set)  # submaps the open one was registered on
    closed_node: int = -1  # the last node a closure was accepted on (one per node)
    closure: "ClosureTask | None" = None  # a registration in progress (one step an update)
    job_queued_now: bool = False  # a re-fusion queued in this update starts in the next
    jobs: list = field(default_factory=list)  # RefuseJob queue
    windows: list = field(default_factory=list)  # (2,) centres still to process after a swap
    counts: dict = field(default_factory=dict)  # attempts, accepted, rejected:*, skipped:* ...

    def __deepcopy__(self, memo):
        import copy

        return SlamState(
            map=copy.deepcopy(self.map, memo),
            graph=copy.deepcopy(self.graph, memo),
            submaps=dict(self.submaps),  # closed submaps are immutable: shared
            open=None if self.open is None else self.open.copy(),
            fused=dict(self.fused),
            base=self.base.copy(),
            local=self.local.copy(),
            match=copy.deepcopy(self.match, memo),
            last_match_t=self.last_match_t,
            last_match_s=self.last_match_s,
            matched_s=self.matched_s,
            matched_c=None if self.matched_c is None else self.matched_c.copy(),
            local_P=self.local_P.copy(),
            heading_rate=self.heading_rate,
            scale=self.scale,
            trail=self.trail,  # replaced, never written into
            match_updates=self.match_updates,
            s=self.s,
            node=self.node,
            node_s=self.node_s,
            tracking=self.tracking,
            localized_s=self.localized_s,
            last_xy=None if self.last_xy is None else self.last_xy.copy(),
            last_attempt_t=self.last_attempt_t,
            next_id=self.next_id,
            closed_on=set(self.closed_on),
            closed_node=self.closed_node,
            closure=copy.deepcopy(self.closure, memo),
            job_queued_now=self.job_queued_now,
            jobs=[copy.deepcopy(j, memo) for j in self.jobs],
            windows=list(self.windows),
            counts=dict(self.counts),
        )

    def correction(self) -> np.ndarray:
        """The world-frame correction (4x4) to apply to a raw odometry pose now."""
        if self.graph is None or self.node < 0:
            return self.local @ self.base
        return self.graph.transform(self.node) @ self.local @ self.base

    def kept_bytes(self) -> int:
        """Bytes of the arrays the back end holds: submaps (open included), pose graph, jobs;
        the elevation map itself is not counted (ElevationMap.memory_bytes)."""
        n = sum(sm.nbytes() for sm in self.submaps.values())
        n += 0 if self.open is None else self.open.nbytes()
        n += self.graph_bytes()
        n += sum(j.staging.memory_bytes() for j in self.jobs)
        return int(n)

    def graph_bytes(self) -> int:
        return 0 if self.graph is None else int(self.graph.memory_bytes())

    def count(self, key: str, k: int = 1) -> None:
        self.counts[key] = self.counts.get(key, 0) + k


class MappingPipeline:
    """Stateless steps over a SlamState (see the module docstring). `loop_closure` None or
    disabled: the thesis's pipeline (insert at the given pose, process)."""

    def __init__(
        self, params: MapParams, X_BC, loop_closure: LoopClosureParams | None = None, bounds=None
    ):
        """bounds: (K, 2) exploration bounds polygon of the map (ElevationMap.set_bounds)."""
        self.params = params
        self.bounds = None if bounds is None else np.asarray(bounds, dtype=float)
        self.X_BC = np.asarray(X_BC, dtype=float)
        if self.X_BC.shape != (4, 4):
            raise ValueError(f"X_BC must be a 4x4 pose, got {self.X_BC.shape}")
        self.lc = loop_closure if loop_closure is not None and loop_closure.enabled else None
        if self.lc is not None:
            make_pose_graph(self.lc)  # fails now on a misspelled backend name
            if self.lc.registration not in ("ours", "small_gicp"):
                raise ValueError(
                    "localization.loop_closure.registration must be ours or small_gicp, got "
                    f"{self.lc.registration!r}"
                )
        if self.lc is not None:
            lc = self.lc
            for key in ("reuse_radius", "reuse_window"):
                if not (math.isfinite(getattr(lc, key)) and getattr(lc, key) >= 0):
                    raise ValueError(
                        f"localization.loop_closure.{key} must be a number >= 0, got "
                        f"{getattr(lc, key)!r}"
                    )
            if not (0.0 < lc.gate_probability < 1.0):
                raise ValueError(
                    "localization.loop_closure.gate_probability must be within (0, 1), got "
                    f"{lc.gate_probability!r} (the chi-square gate would then accept everything)"
                )
            if not (0.0 <= lc.reuse_new_fraction <= 1.0):
                raise ValueError(
                    "localization.loop_closure.reuse_new_fraction must be within [0, 1], got "
                    f"{lc.reuse_new_fraction!r}"
                )
        if self.lc is not None:  # the scan matching's registration: fewer, shorter stages
            self._match_params = dataclasses.replace(
                self.lc, icp_distances=list(self.lc.match_distances),
                basin_points=self.lc.match_basin_points,
            )  # fmt: skip
        self.update_ms = StageTimes()  # wall times of the updates (diagnostics, not state)
        self._phase: dict[str, float] = {}  # this update's phases, ms
        self.slowest: dict = {}  # the phases of the slowest update so far, ms

    def warmup(self) -> None:
        """Runs each kernel an update uses once on a small scene, so numba's one-off compilation
        (or the load from its cache) happens here and not inside a timed map update."""
        rng = np.random.default_rng(0)
        p_C = np.c_[rng.uniform(-1, 1, (3000, 2)), rng.uniform(1.0, 2.5, 3000)]
        st = self.initial_state()
        X = np.eye(4)
        X[:3, 3] = [0.0, 0.0, 0.25]
        self.update(st, 0.0, X, p_C)
        X[0, 3] = 0.5
        self.update(st, 1.0, X, p_C)
        m = ElevationMap(self.params)
        m.insert_fused(p_C, np.full(len(p_C), 1e-4))
        m.process([0.0, 0.0])
        voxel_downsample(p_C, 0.04)
        # a registration's normals, for a writeable target and a read-only one (RegistrationJob's:
        # numba compiles the kernel for those apart; 0.6 s inside the first update that matched)
        ro = p_C.copy()
        ro.flags.writeable = False
        for tgt in (p_C, ro):
            LazyNormals(tgt, cKDTree(tgt), 10).take(np.arange(len(tgt)))
        sm = Submap(0, 0, np.eye(4), 0.04)
        sm.add_scan(0.0, 0.0, X, self.X_BC, p_C, np.full(len(p_C), 0.01))
        sm = sm.close()
        sm.without_all([(sm, np.eye(4))])  # a closing submap's trim
        self.update_ms.clear()
        self.slowest = {}

    # -- state -------------------------------------------------------------------------------
    def initial_state(self) -> SlamState:
        m = ElevationMap(self.params)
        m.set_bounds(self.bounds)
        return SlamState(map=m, graph=None if self.lc is None else make_pose_graph(self.lc))

    def cleared(self, st: SlamState) -> SlamState:
        """A new, empty map and back end; the correction reached so far is kept as the base, so
        the corrected pose does not jump (the operator's "clear map", 4.3.6)."""
        new = self.initial_state()
        new.base = st.correction()
        new.counts = dict(st.counts)
        # the odometry did not change: what the matching learnt of its heading drift and scale
        # error (and how sure it is) carries over; the pose's own error starts at zero on the
        # new map, which is anchored where the robot now stands
        new.heading_rate, new.scale = st.heading_rate, st.scale
        new.match_updates = st.match_updates  # 0: the priors still (_P)
        new.local_P[4:, 4:] = st.local_P[4:, 4:]
        return new

    # -- one update --------------------------------------------------------------------------
    def update(self, st: SlamState, t: float, X_WB_odom, points_C, clear=None) -> None:
        """One map update at time t from the source's pose (4x4) and a depth cloud (N, 3) in
        the camera frame; `clear` [x, y, radius] or None. Mutates st."""
        w0 = (time.perf_counter(), time.thread_time())
        X = np.asarray(X_WB_odom, dtype=float)
        p_C = np.asarray(points_C, dtype=np.float64).reshape(-1, 3)
        if X.shape != (4, 4) or not np.all(np.isfinite(X)):
            st.count("skipped:pose_not_finite")
            self._finish(st, t, None, clear)
            self._record(w0)
            return
        finite = np.all(np.isfinite(p_C), axis=1)
        if not finite.all():
            st.count("skipped:non_finite_points", int((~finite).sum()))
            p_C = p_C[finite]
        if len(p_C) == 0:
            st.count("skipped:empty_scan")
        if self.lc is None:
            if len(p_C):
                st.map.insert_from_camera(p_C, X @ self.X_BC, X[:3, 3])
            self._finish(st, t, X[:3, 3], clear)
        else:
            X_corr = self._slam_step(st, t, X, p_C)
            self._finish(st, t, X_corr[:3, 3], clear)
        self._record(w0)

    def _tick(self, name: str, t0: float) -> float:
        now = time.perf_counter()
        self._phase[name] = self._phase.get(name, 0.0) + (now - t0) * 1e3
        return now

    def _record(self, w0: tuple[float, float]) -> None:
        ms = (time.perf_counter() - w0[0]) * 1e3
        cpu_ms = (time.thread_time() - w0[1]) * 1e3
        if not self.update_ms.count or ms > self.update_ms.max_ms:
            self.slowest = {"total": round(ms, 2)} | {
                k: round(v, 2) for k, v in self._phase.items()
            }
        self.update_ms.append(ms, cpu_ms)
        self._phase = {}

    def _finish(self, st: SlamState, t: float, p_W, clear) -> None:
        t0 = time.perf_counter()
        if st.windows:  # a window elsewhere after a swap: one per update
            st.map.process(st.windows.pop(0), full=False, visit=False)
            t0 = self._tick("window_elsewhere", t0)
        if p_W is not None:
            st.map.process(p_W, time=t)
            self._tick("process", t0)
        elif st.map._window is not None:
            st.map.time = float(t)
        if clear is not None:
            # after process(), so the snapshot carries it; the next process() undoes it (4.3.6)
            req = np.asarray(clear, dtype=float).reshape(-1)
            if req.size == 3 and np.all(np.isfinite(req)) and req[2] >= 0:
                st.map.clear_untraversable(req[:2], float(req[2]))

    def _slam_step(self, st: SlamState, t: float, X_odom: np.ndarray, p_C: np.ndarray):
        p = self.lc
        X = st.local @ st.base @ X_odom  # the matched odometry
        xy = X[:2, 3]
        if st.last_xy is not None:
            ds = float(np.linalg.norm(xy - st.last_xy))
            if (st.heading_rate != 0.0 or st.scale != 0.0) and ds > 0.0:
                # the heading drift and the scale error estimated, taken out
                d = -st.scale * (xy - st.last_xy)
                st.local = delta_transform([st.heading_rate * ds, d[0], d[1], 0.0], xy) @ st.local
                X = st.local @ st.base @ X_odom
                xy = X[:2, 3]
            st.s += ds
        st.last_xy = xy.copy()
        if self.lc.match_lever and (not len(st.trail) or st.s - st.trail[-1, 0] >= 0.1):
            keep = st.trail[:, 0] >= st.s - self.lc.match_window - 1.0
            st.trail = np.vstack([st.trail[keep], [[st.s, xy[0], xy[1]]]])
        g = st.graph
        t0 = time.perf_counter()
        new_submap = (
            st.open is None
            or st.s - st.open.s0 >= p.submap_distance
            or t - st.open.t0 >= p.submap_period_s
        )
        if st.node < 0:
            st.node, st.node_s = g.add_node(st.s, X), st.s
        elif st.s - st.node_s >= p.node_spacing or (
            new_submap and not st.tracking and st.node_s < st.s
        ):
            X = self._next_node(st, X, st.base @ X_odom)
        node = st.node
        t0 = self._tick("node", t0)
        if new_submap:
            self._close_open(st)
            st.open = Submap(st.next_id, node, X.copy(), p.voxel)
            st.fused[st.next_id] = g.transform(node)
            st.next_id += 1
            st.count("submaps")
            t0 = self._tick("close_submap", t0)
        X_corr = g.transform(node) @ X
        X_WC = X_corr @ self.X_BC
        prm = self.params
        p_W, keep = place_cloud(
            p_C, X_WC, prm.sensor_range, X_corr[:2, 3], prm.body_radius, prm.body_height
        )
        kept_C, n_kept = p_C[keep], int(keep.sum())
        sigma = cloud_height_sigma(prm, kept_C, X_WC[:3, :3])  # the sensor's model
        t0 = self._tick("place", t0)
        # scan-to-map matching: starts on this scan before it joins the submap; it waits while a
        # closure is being registered (one registration's steps an update: none stalls)
        if p.match and st.closure is None:
            if st.match is not None:
                self._advance_match(st)
            elif (t - st.last_match_t >= p.match_period_s
                  and st.s - st.last_match_s >= p.match_distance
                  and n_kept >= p.min_pairs):  # fmt: skip
                self._start_match(st, t, X_corr, p_W[keep], node)
            t0 = self._tick("match", t0)
        # the scan in the frame of the open submap's node (the pose may have moved onto a reused
        # node since the submap began: X is then the matched odometry on that node)
        X_sm = (
            X
            if st.open.node == node
            else np.linalg.solve(g.transform(st.open.node), g.transform(node)) @ X
        )
        st.open.add_scan(t, st.s, X_sm, self.X_BC, kept_C, sigma)
        t0 = self._tick("submap", t0)
        if len(p_C):  # the live map: this scan at the corrected pose (the map filters it too)
            st.map.insert(p_W, X_WC[:3, 3], R_WC=X_WC[:3, :3], robot_position_W=X_corr[:3, 3])
        t0 = self._tick("insert", t0)
        # one closure per node: more add factors (memory) but hardly any information (while
        # tracking an earlier visit, a closure corrects the pose on its node and adds none)
        due = t - st.last_attempt_t >= p.attempt_period_s and node != st.closed_node
        if st.closure is not None:  # one step of the registration in progress
            if self._advance_closure(st):
                X_corr = g.transform(node) @ X
            t0 = self._tick("closure", t0)
        elif due and n_kept >= p.min_pairs:
            st.last_attempt_t = t
            if self._start_closure(st, X, X_corr, kept_C, node):
                X_corr = g.transform(node) @ X
            t0 = self._tick("closure", t0)
        self._work(st)
        self._tick("refusion", t0)
        return X_corr

    def _next_node(self, st: SlamState, X: np.ndarray, X_base: np.ndarray) -> np.ndarray:
        """The pose moves onto a new node, or onto an earlier visit's node where the robot is
        back on mapped ground and registered there (the reduced pose graph: a revisit adds no
        nodes). `local` is re-expressed on the reused node, so the corrected pose does not jump.
        Returns the matched odometry X (re-expressed)."""
        g = st.graph
        k = self._reusable(st, g.transform(st.node) @ X)
        if k is None:
            st.node = g.add_node(st.s, X, parent=st.node, ds=st.s - st.node_s)
            if st.tracking:
                st.count("tracking_left")
            st.tracking = False
        else:
            if k != st.node:
                st.local = np.linalg.solve(g.transform(k), g.transform(st.node)) @ st.local
                X = st.local @ X_base
                st.node = k
            if not st.tracking:
                st.count("tracking_entered")
            st.tracking = True
            st.count("nodes_reused")
        st.node_s = st.s
        return X

    def _reusable(self, st: SlamState, X_corr: np.ndarray) -> int | None:
        """The earlier visit's node nearest the corrected pose, within reuse_radius, if the pose
        was registered on mapped ground in the last reuse_window metres of path (a closure, or
        the matching while tracking) and the node is at least min_age metres of path back. None
        without the matching: it is what holds the pose on a reused node."""
        p = self.lc
        g = st.graph
        if not (p.reuse_nodes and p.match) or st.s - st.localized_s > p.reuse_window:
            return None
        if st.closure is not None and not st.closure.tracking:
            return None  # its factor goes on the current node: the pose stays on it till then
        old = np.flatnonzero(np.asarray(g.s) <= st.s - p.min_age)
        if old.size == 0:
            return None
        d = np.linalg.norm(g.positions_xy()[old] - X_corr[:2, 3], axis=1)
        i = int(np.argmin(d))
        return int(old[i]) if d[i] <= p.reuse_radius else None

    # -- scan-to-map matching (local SLAM) ----------------------------------------------------
    def _start_match(self, st: SlamState, t: float, X_corr, p_W, node) -> None:
        """Starts registering the scan (world points at the corrected pose) on what the closed
        submaps of the last match_window metres of path hold around its view."""
        p = self.lc
        st.last_match_t, st.last_match_s = t, st.s
        cam = X_corr @ self.X_BC
        ax = cam[:2, 2] / max(float(np.linalg.norm(cam[:2, 2])), 1e-9)
        here = cam[:2, 3] + p.view_distance * ax
        # closed submaps only: the open one holds the scans since the last matching, drifted as
        # this one is, and would pull the fit back to the odometry
        if st.tracking:  # on an earlier visit's node: what that visit's submaps hold there (the
            # recent ones were built on this pose, drift and all, and would hold it back)
            near = [sm for sm in st.submaps.values()
                    if sm.s1 < st.s - p.match_window and self._near(st, sm, here, p.match_radius)]  # fmt: skip
        else:
            near = [sm for sm in st.submaps.values() if sm.s1 >= st.s - p.match_window]
        near = [sm for sm in near if len(sm)]
        parts = [sm.points_W(self._anchor_W(st, sm)) for sm in near]
        if not parts:
            return
        tgt = np.vstack(parts)
        w = p.match_lever_at
        s_made = np.repeat([(1.0 - w) * sm.s0 + w * sm.s1 for sm in near], [len(q) for q in parts])
        keep = np.sum((tgt[:, :2] - here) ** 2, axis=1) <= p.match_radius**2
        tgt, s_made = tgt[keep], s_made[keep]
        src = voxel_mean(p_W, p.icp_voxel)
        if len(src) > p.match_source_points:
            rng = np.random.default_rng(st.counts.get("match_attempts", 0))
            src = src[rng.choice(len(src), p.match_source_points, False)]
        # only what the source can reach (the first stage's distance and a basin step more)
        keep = near_mask(tgt, src, p.match_distances[0] + p.basin_step_xy)
        tgt, s_made = tgt[keep], s_made[keep]
        st.count("match_attempts")
        job = RegistrationJob(src, tgt, X_corr[:2, 3], self._match_params)
        task = MatchTask(job, st.s, {sm.id for sm in near}, st.tracking)
        if p.match_lever and len(s_made) and len(st.trail) and not st.tracking:
            s_c = float(np.mean(s_made))
            xy_c = [np.interp(s_c, st.trail[:, 0], st.trail[:, k]) for k in (1, 2)]
            task.ds_content = max(st.s - s_c, 0.0)
            task.d_content = st.last_xy - np.asarray(xy_c)
            task.yaw_lever = _yaw_lever(st.trail, s_c, xy_c, st.s, st.last_xy)
        st.match = task

    def _advance_match(self, st: SlamState) -> None:
        task = st.match
        for _ in range(max(1, self.lc.closure_steps_per_update)):
            if task.job.step():
                break
        else:
            return
        st.match = None
        # the height only on an earlier visit (a fixed reference): on the recent submaps the
        # fit's height is biased by the view (LoopClosureParams.match_z) and would integrate
        use_z = self.lc.register_z and (self.lc.match_z or task.tracking)
        lever = (
            None if task.d_content is None
            else (task.ds_content, task.d_content, task.yaw_lever)
        )  # fmt: skip
        if self._local_update(st, task.job.result, task.job.c, task.s, "match_", use_z=use_z,
                              lever=lever):  # fmt: skip
            st.count("match_accepted")
            if task.tracking and st.tracking:  # registered on the earlier visit: still on it
                st.localized_s = task.s
                st.closed_on |= task.on & set(st.submaps)

    def _informed(
        self, st: SlamState, res: IcpResult, prefix: str, use_z: bool = True
    ) -> np.ndarray | None:
        """The directions (of res.axes) a registration pins, or None (a counted rejection);
        use_z False leaves the height out."""
        p = self.lc
        if not res.ok:
            kinds = {"inlier": "overlap", "residual": "residual"}
            st.count(prefix + "rejected:" + kinds.get(res.reason.split(" ")[0], "too_few_points"))
            return None
        informed = res.support >= p.min_support
        if res.basin is not None:
            informed[:3] &= res.basin
        if not use_z:
            informed[3] = False
        if not informed.any():
            st.count(prefix + "rejected:unconstrained")
            return None
        return informed

    def _local_update(self, st: SlamState, res: IcpResult, c, s: float, prefix: str,
                      drift=None, use_z: bool = True, lever=None) -> bool:  # fmt: skip
        """A Kalman update of `local` and of the odometry's heading drift rate and scale error by
        a registration of the scan taken at path length s (yaw about c). The state: the matched
        odometry's error (yaw, x, y, z) and the errors of the rate and scale estimates. The
        prior is the matched odometry's drift since the last update (a random walk per metre of
        path: `drift` (yaw, x, y, z) per sqrt(m), default the match_drift_* model), the
        measurement the registration (its covariance with the closures' floor) in the directions
        the fit pins. With `lever` (ds_c, d_c), the path and the displacement since the content
        registered on was made (a matching on the last metres' submaps; match_lever), the
        measurement is the drift since then: the rates' errors act over that lever, and the
        content's own random walk since is measurement noise. Without it, over the path since the
        last update. False if rejected (counted under prefix)."""
        p = self.lc
        if drift is None:
            drift = [p.match_drift_yaw, p.match_drift_xy, p.match_drift_xy, p.match_drift_z]
        informed = self._informed(st, res, prefix, use_z)
        if informed is None:
            return False
        Bi = res.axes[:, informed]
        z = Bi.T @ res.delta
        ds = max(s - st.matched_s, 0.0)
        c = np.asarray(c, dtype=float)[:2]
        n = 6
        q = np.r_[
            drift,
            p.match_rate_walk if p.match_rate_sigma > 0 else 0.0,
            p.match_scale_walk if p.match_scale_sigma > 0 else 0.0,
        ]
        F = np.eye(n)
        # A: the error (yaw, x, y, z) the rate's and the scale's errors made over the lever
        A = np.zeros((4, 2))
        if lever is None:
            d = np.zeros(2) if st.matched_c is None else c - st.matched_c
            F[0, 4] = ds  # the heading error grows by the rate's error over the path
            F[1:3, 5] = -d  # the position error by the scale's error times the displacement
        else:
            ds_c, d_c = lever[:2]
            yaw_lever = lever[2] if len(lever) > 2 else None
            A[0, 0] = ds_c
            if yaw_lever is None:  # a straight path's
                yaw_lever = np.array([-d_c[1], d_c[0]]) * ds_c / 2.0
            A[1:3, 0] = yaw_lever  # the yaw made on the way
            A[1:3, 1] = -np.asarray(d_c)
        P = F @ self._P(st) @ F.T + np.diag(q**2) * ds
        floor = np.array([p.min_sigma_yaw, p.min_sigma_xy, p.min_sigma_xy, p.min_sigma_z])
        R = Bi.T @ res.covariance @ Bi + np.diag(floor[informed] ** 2)
        if lever is not None:  # the content's own drift since it was made
            R = R + Bi.T @ np.diag(q[:4] ** 2 * max(lever[0] - ds, 0.0)) @ Bi
        H = np.zeros((len(z), n))
        H[:, :4] = Bi.T
        H[:, 4:] = Bi.T @ A
        S = H @ P @ H.T + R
        try:
            m2 = float(z @ np.linalg.solve(S, z))
            K = P @ H.T @ np.linalg.inv(S)
        except np.linalg.LinAlgError:
            st.count(prefix + "rejected:singular_information")
            return False
        if not np.isfinite(m2) or m2 > chi2.ppf(p.gate_probability, int(informed.sum())):
            st.count(prefix + "rejected:gate")
            return False
        x = K @ z
        # the correction: the error now, the rates' share over the lever included
        D = delta_transform(x[:4] + A @ x[4:], c)
        T = st.graph.transform(st.node)  # a closure would have dropped a matching in flight
        st.local = np.linalg.solve(T, D @ T) @ st.local
        if p.match_rate_sigma > 0:
            st.heading_rate += float(x[4])
        if p.match_scale_sigma > 0:
            st.scale += float(x[5])
        Tm = np.eye(n)  # the covariance of what is left once that correction is applied
        Tm[:4, 4:] = A
        st.local_P = Tm @ ((np.eye(n) - K @ H) @ P) @ Tm.T
        st.matched_s = s
        st.matched_c = c.copy()
        st.match_updates += 1
        return True

    def _P(self, st: SlamState) -> np.ndarray:
        """The matching filter's covariance; before the first update, the heading drift rate's
        and the scale's priors (match_rate_sigma, match_scale_sigma: 0 leaves either out)."""
        if st.match_updates == 0:
            return np.diag([0.0, 0.0, 0.0, 0.0, self.lc.match_rate_sigma**2,
                            self.lc.match_scale_sigma**2])  # fmt: skip
        return st.local_P

    # -- submaps -------------------------------------------------------------------------------
    def _anchor_W(self, st: SlamState, sm: Submap) -> np.ndarray:
        return st.graph.transform(sm.node) @ sm.X_WA

    def _near(self, st: SlamState, sm: Submap, xy, radius: float) -> bool:
        """Whether the submap's box (at its anchor) comes within radius of xy."""
        if len(sm) == 0:
            return False
        b = sm.bounds_A()
        A = self._anchor_W(st, sm)
        corners = np.array([[b[i, 0], b[j, 1]] for i in (0, 1) for j in (0, 1)])
        w = corners @ A[:2, :2].T + A[:2, 3]
        gap = np.maximum(np.maximum(w.min(axis=0) - xy, xy - w.max(axis=0)), 0.0)
        return float(np.hypot(*gap)) <= radius

    def _close_open(self, st: SlamState) -> None:
        sm = st.open
        st.open = None
        if sm is None:
            return
        sm = sm.close()
        if len(sm) == 0:
            st.fused.pop(sm.id, None)
            st.closed_on = set()
            return
        A_new = self._anchor_W(st, sm)
        p = self.lc
        # Older submaps keep what they saw first (the reference later closures register on)
        # and this one keeps only what is new: the ones just before it (in its frame by the
        # odometry) and, once it was registered on an earlier one, every older one it overlaps
        # (in its frame by the closure). Submap memory then follows the area seen, not the path.
        tile_m = st.map._tree.T * self.params.resolution
        mine = sm.tiles_W(A_new, tile_m)
        lo, hi = mine.min(axis=0), mine.max(axis=0)
        known = bool(st.closed_on) or st.tracking  # registered on earlier submaps
        overlapping = []
        for oid in sorted(st.submaps):
            old = st.submaps[oid]
            recent = old.s1 >= sm.s0 - p.submap_distance - p.node_spacing
            if not (recent or known):
                continue
            A_old = self._anchor_W(st, old)
            c = old.tiles_W(A_old, tile_m)
            if np.any(np.all((c >= lo) & (c <= hi), axis=1)):
                overlapping.append((old, np.linalg.solve(A_new, A_old)))
        rest = sm.without_all(overlapping) if overlapping else sm
        # on an earlier visit's ground (tracking) only a view that is mostly new is kept: the
        # rest of what a revisit adds is the edges of the views and what the depth noise
        # scatters into new voxels, lap after lap (merged into the earlier submaps it would
        # carry the tracking's error into them: measured, it doubled the error)
        new_share = p.reuse_new_fraction if st.tracking else (1.0 - p.merge_overlap)
        absorbed = len(rest) == 0 or (known and len(rest) < new_share * len(sm))
        if absorbed:
            st.fused.pop(sm.id, None)  # a revisit of known places: nothing new to keep apart
            st.count("absorbed")
            for job in st.jobs:
                job.order = [i for i in job.order if i != sm.id]
        else:
            if len(rest) < len(sm):
                st.count("trimmed")
            st.submaps[sm.id] = rest
        st.closed_on = set()

    # -- loop closure --------------------------------------------------------------------------
    def _start_closure(self, st: SlamState, X, X_corr, p_C, node) -> bool:
        """Starts registering the scan on an earlier submap (ours: a RegistrationJob the next
        updates advance; small_gicp: at once). True if a closure was accepted now."""
        p = self.lc
        old = self._earlier_submap(st, X_corr)
        if old is None:
            return False
        st.count("tracking_attempts" if st.tracking else "attempts")
        cam = X_corr @ self.X_BC
        # the visit: the submap found and those of the same stretch of path (they hold the rest
        # of what was seen there, each placed by its own anchor)
        visit = [
            sm for sm in st.submaps.values()
            if sm is old or (abs(sm.s0 - old.s0) <= 2 * p.submap_distance
                             and sm.s1 <= st.s - p.min_age)
        ]  # fmt: skip
        tgt = np.vstack([sm.points_W(self._anchor_W(st, sm)) for sm in visit])
        r2 = (self.params.sensor_range + 0.5) ** 2
        tgt = voxel_mean(tgt[np.sum((tgt[:, :2] - cam[:2, 3]) ** 2, axis=1) <= r2], p.icp_voxel)
        src = voxel_mean(p_C @ cam[:3, :3].T + cam[:3, 3], p.icp_voxel)
        if len(src) > p.max_source_points:
            rng = np.random.default_rng(st.counts.get("attempts", 0))
            src = src[rng.choice(len(src), p.max_source_points, False)]
        tgt = near_points(tgt, src, p.icp_distances[0] + p.basin_step_xy)
        if p.registration == "small_gicp":
            res = icp_small_gicp(src, tgt, X_corr[:2, 3], p)
            return self._finish_closure(st, res, node, old.node, old.id, X, X_corr[:2, 3],
                                        st.tracking)  # fmt: skip
        st.closure = ClosureTask(RegistrationJob(src, tgt, X_corr[:2, 3], p), node, old.node,
                                 old.id, X.copy(), st.tracking)  # fmt: skip
        return False

    def _advance_closure(self, st: SlamState) -> bool:
        task = st.closure
        for _ in range(max(1, self.lc.closure_steps_per_update)):
            if task.job.step():
                break
        else:
            return False
        st.closure = None
        return self._finish_closure(st, task.job.result, task.node, task.old_node, task.old_id,
                                    task.X, task.job.c, task.tracking)  # fmt: skip

    def _finish_closure(self, st: SlamState, res: IcpResult, node, o, old_id, X, c,
                        tracking=False) -> bool:  # fmt: skip
        """Accepts or rejects a registration's result; True if the closure was accepted. One
        registered while tracking an earlier visit corrects the pose on its node, as a matching
        does (the earlier nodes are not moved for the drift since), and adds no factor."""
        p = self.lc
        g = st.graph
        if tracking:
            st.closed_node = node
            # the prior: the graph's drift model, as a closure's gate (wider than the matching's)
            drift = [p.drift_yaw, p.drift_xy, p.drift_xy, p.drift_z]
            if self._local_update(st, res, c, st.s, "tracking_", drift, use_z=p.register_z):
                st.count("tracking_accepted")
                st.localized_s = st.s
                st.match = None  # measured before this correction
                if old_id in st.submaps:
                    st.closed_on.add(old_id)
                return True
            return False
        informed = self._informed(st, res, "", use_z=p.register_z)
        if informed is None:
            return False
        B = res.axes
        floor = np.array([p.min_sigma_yaw, p.min_sigma_xy, p.min_sigma_xy, p.min_sigma_z])
        cov_b = B.T @ res.covariance @ B + np.diag(floor**2)
        if not np.all(np.isfinite(cov_b)):
            st.count("rejected:singular_information")
            return False
        Bi = B[:, informed]
        z = Bi.T @ res.delta
        S = cov_b[np.ix_(informed, informed)] + Bi.T @ np.diag(g.predicted_sigma(node, o) ** 2) @ Bi
        try:
            m2 = float(z @ np.linalg.solve(S, z))
        except np.linalg.LinAlgError:
            st.count("rejected:singular_information")
            return False
        if m2 > chi2.ppf(p.gate_probability, int(informed.sum())):
            st.count("rejected:gate")
            return False
        cov_b[~informed, :] = 0.0
        cov_b[:, ~informed] = 0.0
        cov_b[~informed, ~informed] = 1e6
        cov = B @ cov_b @ B.T
        t0 = time.perf_counter()
        g.add_closure(node, o, X, Bi @ z, cov)
        g.solve()
        self._tick("pose_graph", t0)
        st.count("accepted")
        st.localized_s = st.s
        st.match = None  # measured against the submaps where they were before the closure
        st.closed_node = node
        if old_id in st.submaps:
            st.closed_on.add(old_id)
        self._queue_moved(st)
        return True

    def _earlier_submap(self, st: SlamState, X_corr) -> Submap | None:
        """The closed submap whose camera saw the place this scan sees at least min_age metres
        of path ago (view centres within search_radius, axes within max_view_angle)."""
        p = self.lc
        cam = X_corr @ self.X_BC
        ax = cam[:2, 2] / max(float(np.linalg.norm(cam[:2, 2])), 1e-9)
        here = cam[:2, 3] + p.view_distance * ax
        best, best_d = None, p.search_radius
        for sm in st.submaps.values():
            if sm.s0 > st.s - p.min_age or len(sm) == 0:
                continue
            v = np.asarray(sm.views_A, dtype=float)
            v = v[v[:, 4] <= st.s - p.min_age]
            if len(v) == 0:
                continue
            A = self._anchor_W(st, sm)
            xy = v[:, :2] @ A[:2, :2].T + A[:2, 3]
            axis = v[:, 2:4] @ A[:2, :2].T
            d = np.linalg.norm(xy + p.view_distance * axis - here, axis=1)
            d[(axis @ ax) <= np.cos(p.max_view_angle)] = np.inf
            k = float(d.min())
            if k < best_d:
                best, best_d = sm, k
        return best

    def _queue_moved(self, st: SlamState) -> None:
        """Queues the re-fusion of the tiles of every submap whose anchor moved."""
        p = self.lc
        m = st.map
        tile_m = m._tree.T * self.params.resolution
        moved_tiles = []
        for sm in [*st.submaps.values(), *([st.open] if st.open is not None else [])]:
            C_new = st.graph.transform(sm.node)
            C_old = st.fused.get(sm.id, C_new)
            A_new, A_old = C_new @ sm.X_WA, C_old @ sm.X_WA
            shift = float(np.linalg.norm(A_new[:3, 3] - A_old[:3, 3]))
            turn = float(np.linalg.norm(A_new[:3, :3] - A_old[:3, :3])) / math.sqrt(2)
            if shift + turn * p.rebuild_lever <= p.rebuild_tolerance or len(sm) == 0:
                continue
            moved_tiles.append(sm.tiles_W(A_old, tile_m))
            moved_tiles.append(sm.tiles_W(A_new, tile_m))
            st.fused[sm.id] = C_new
        if not moved_tiles:
            return
        tiles = np.unique(np.vstack(moved_tiles), axis=0)
        lo, hi = tiles.min(axis=0), tiles.max(axis=0)
        order = []
        for sid in sorted(st.submaps):  # submaps whose cover meets the tiles' box
            sm = st.submaps[sid]
            c = sm.tiles_W(self._anchor_W(st, sm), tile_m)
            if np.any(np.all((c >= lo) & (c <= hi), axis=1)):
                order.append(sid)
        order.append(-1)
        st.jobs.append(RefuseJob(tiles, order, ElevationMap(self.params)))  # heights only
        st.job_queued_now = True  # started next update: a closure's update does enough
        st.count("refusions_queued")

    def _work(self, st: SlamState) -> None:
        """Advances the queued re-fusion by at most refuse_points_per_update points."""
        budget = self.lc.refuse_points_per_update
        if st.job_queued_now:
            st.job_queued_now = False
            return
        while st.jobs and budget > 0:
            job = st.jobs[0]
            tile_m = job.staging._tree.T * self.params.resolution
            keys = job.tiles[:, 0] * (1 << 32) + job.tiles[:, 1]
            while job.next < len(job.order) and budget > 0:
                sid = job.order[job.next]
                job.next += 1
                sm = st.open if sid == -1 else st.submaps.get(sid)
                if sm is None or len(sm) == 0:
                    continue
                P = sm.points_W(self._anchor_W(st, sm))
                tk = np.floor(P[:, :2] / tile_m).astype(np.int64)
                inside = np.isin(tk[:, 0] * (1 << 32) + tk[:, 1], keys)
                if job.last_s0 is not None:
                    job.staging.grow_variance(max(sm.s0 - job.last_s0, 0.0))
                job.last_s0 = sm.s0
                job.staging.insert_fused(P[inside], np.asarray(sm.variance, float)[inside])
                A = self._anchor_W(st, sm)
                job.staging.mark_visited_many(np.asarray(sm.path_A, float) @ A[:3, :3].T + A[:3, 3])
                budget -= len(P)
            if job.next >= len(job.order):
                st.map.replace_tiles(job.staging, job.tiles)
                st.jobs.pop(0)
                st.count("refusions")
                st.windows.extend(self._windows_over(st.map, job.tiles))
            else:
                break

    def _windows_over(self, m: ElevationMap, tiles: np.ndarray) -> list:
        """Centres of cache windows that together cover the tiles (process_all's tiling)."""
        tile_m = m._tree.T * self.params.resolution
        lo = tiles.min(axis=0) * tile_m
        hi = (tiles.max(axis=0) + 1) * tile_m
        w0 = m.window_bounds([0.0, 0.0], inner=True)
        step = max(min(w0[2] - w0[0], w0[3] - w0[1]) - 2 * tile_m, tile_m)
        return [
            np.array([x, y])
            for x in np.arange(lo[0] + step / 2, hi[0] + step / 2, step)
            for y in np.arange(lo[1] + step / 2, hi[1] + step / 2, step)
        ]

    # -- figures -------------------------------------------------------------------------------
    def stats(self, st: SlamState) -> dict:
        """The `slam` block of metrics.json."""
        c = st.counts
        rejected = {k.split(":", 1)[1]: v for k, v in c.items() if k.startswith("rejected:")}
        skipped = {k.split(":", 1)[1]: v for k, v in c.items() if k.startswith("skipped:")}
        ms = self.update_ms
        return {
            "enabled": self.lc is not None,
            "submaps": len(st.submaps) + (st.open is not None),
            "submaps_created": c.get("submaps", 0),
            "submaps_absorbed": c.get("absorbed", 0),
            "submaps_trimmed": c.get("trimmed", 0),
            "nodes": 0 if st.graph is None else len(st.graph),
            "nodes_reused": c.get("nodes_reused", 0),
            "tracking": st.tracking,
            "tracking_entered": c.get("tracking_entered", 0),
            "tracking_attempts": c.get("tracking_attempts", 0),
            "tracking_accepted": c.get("tracking_accepted", 0),
            "tracking_rejected": {
                k.split(":", 1)[1]: v for k, v in c.items() if k.startswith("tracking_rejected:")
            },
            "attempts": c.get("attempts", 0),
            "closures_accepted": c.get("accepted", 0),
            "closures_rejected": rejected,
            "match_attempts": c.get("match_attempts", 0),
            "heading_drift_mrad_per_m": round(-st.heading_rate * 1e3, 3),  # the odometry's
            "scale_error_percent": round(st.scale * 100.0, 3),
            "match_accepted": c.get("match_accepted", 0),
            "match_rejected": {
                k.split(":", 1)[1]: v for k, v in c.items() if k.startswith("match_rejected:")
            },
            "skipped": skipped,
            "refusions": c.get("refusions", 0),
            "refusions_pending": len(st.jobs),
            "kept_megabytes": round(st.kept_bytes() / 1e6, 3),
            "graph_megabytes": round(st.graph_bytes() / 1e6, 3),
            "map_megabytes": round(st.map.memory_bytes() / 1e6, 3),
            "max_update_ms": round(ms.max_ms, 2),
            "mean_update_ms": round(ms.mean_ms, 2),
            # the same in this thread's CPU time (what other processes on the machine do not
            # inflate; wall time is the figure the budget is set in)
            "max_update_cpu_ms": round(ms.max_cpu_ms, 2),
            "mean_update_cpu_ms": round(ms.mean_cpu_ms, 2),
            "updates": int(ms.count),
            "slowest_update_ms": dict(self.slowest),
            "registration": None if self.lc is None else self.lc.registration,
            "pose_graph": None if self.lc is None else self.lc.pose_graph,
        }
