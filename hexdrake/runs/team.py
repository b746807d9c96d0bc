"""Running a team's exploration diagram (issue 14) to its end and scoring it, per robot and for
the team: the loop behind `hexdrake explore --robots N` and `hexdrake bench multi`.

The simulator advances in 0.5 s chunks until every robot's explorer is done (`complete`), a
robot falls, no robot made 0.1 m of progress for 90 s (`stuck`) or the time limit. Every
simulator step the true poses are sampled (20 Hz) and robot-robot contacts counted: samples in
which two robots' footprints (discs of hexdrake.diagrams.team.footprint_radius: the hexapod's
multi.footprint_radius_m, the tracked robot's half-diagonal) overlap. Every second the team
coverage is sampled: the union of the robots' known cells over the truly reachable area
(time_to_95_s interpolates between samples). The run reads the diagram through its exported
ports only.
"""

import json
import math
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from hexdrake.atomic import write_text
from hexdrake.diagrams.exploration import TRAJECTORY_RATE_HZ
from hexdrake.diagrams.team import TeamDiagram, footprint_radius, truth_rule_key
from hexdrake.evaluation.exploration import (
    _overlap,
    coverage_time_bound,
    reachable_cells,
    score_map,
    untraversable_entries,
)
from hexdrake.mapping.layers import CellClass
from hexdrake.runs.exploration import (
    FALL_TILT_RAD,
    LostClock,
    PoseTrack,
    RunOptions,
    scenario_truth,
)
from hexdrake.runs.interrupt import StopRequest, stop_on_signals
from hexdrake.timing import frozen_heap

COVERAGE_PERIOD_S = 1.0  # s of simulated time between team coverage samples
COVERAGE_GOAL = 0.95  # time_to_95_s


@dataclass
class TeamResult:
    metrics: dict  # {"team": {...}, "robots": {name: {...}}, ...}
    tracks: dict  # name -> (true (t, p, q), est (t, p, q))
    layers: dict  # name -> DenseLayers of its merged map
    samples: list = field(default_factory=list)  # team coverage over time


class TeamRun:
    def __init__(self, td: TeamDiagram, options: RunOptions | None = None):
        self.td = td
        self.options = options or RunOptions()
        d = td.diagram
        self.simulator = Simulator(d)
        self.context = self.simulator.get_mutable_context()
        s = td.scenario
        # each robot's truth by its own platform's rule (a mixed team: the hexapod's step and
        # footprint are not the tracked robot's), all on the team's map lattice
        self.truths, by_rule = {}, {}
        for r in td.robots:
            m = r.scenario.mapping
            key = truth_rule_key(m)
            if key not in by_rule:
                by_rule[key] = scenario_truth(r.scenario, td.terrain)
            self.truths[r.name] = by_rule[key]
        self.truth = self.truths[td.robots[0].name]
        # reachable from any robot's start by that robot's rule (they may start in different
        # rooms; a tracked robot and a hexapod reach different places)
        self.reachable = np.zeros(self.truth.heights.shape, dtype=bool)
        self._reach = {}  # each robot's truly reachable cells from its start
        for r in td.robots:
            self._reach[r.name] = reachable_cells(self.truths[r.name], r.scenario.robot.start[:2],
                                                  r.scenario.mapping.robot_radius)  # fmt: skip
            self.reachable |= self._reach[r.name]
        self._bound = None  # time_to_95_bound_s, made once
        self.names = td.names
        self.port = {(n, p): d.GetOutputPort(f"{n}/{p}") for n in self.names
                     for p in ("done", "X_WB_true", "pose_estimate", "elevation_map")}  # fmt: skip
        self.true_tracks = {n: PoseTrack(self.port[(n, "X_WB_true")], TRAJECTORY_RATE_HZ)
                            for n in self.names}  # fmt: skip
        self.est_tracks = {n: PoseTrack(self.port[(n, "pose_estimate")], TRAJECTORY_RATE_HZ)
                           for n in self.names}  # fmt: skip
        # simulated time each robot's localization was lost (its `localization_lost` port)
        self.lost = {n: LostClock(d.GetOutputPort(f"{n}/localization_lost")) for n in self.names
                     if d.HasOutputPort(f"{n}/localization_lost")}  # fmt: skip
        # two robots touch when their centres are nearer than their footprints' radii summed
        radii = np.array([footprint_radius(s, r.scenario.robot) for r in td.robots])
        self.contact_distance = (radii[:, None] + radii[None])[np.triu_indices(len(radii), 1)]
        self.contacts = 0  # samples with two footprints overlapping
        self.min_separation = math.inf
        self._next_contact = 0.0
        self.samples: list[dict] = []
        self.stop = StopRequest()
        self._monitor_error = None
        self._wall0 = time.perf_counter()
        self.simulator.set_monitor(self._monitor)

    def _monitor(self, context) -> EventStatus:
        try:
            for n in self.names:
                self.true_tracks[n].sample(context)
                self.est_tracks[n].sample(context)
            for clock in self.lost.values():
                clock.sample(context)
            t = context.get_time()
            if t >= self._next_contact - 1e-9 and len(self.names) > 1:
                self._next_contact = t + 1.0 / TRAJECTORY_RATE_HZ
                p = np.array([self.port[(n, "X_WB_true")].Eval(context).translation()[:2]
                              for n in self.names])  # fmt: skip
                d = np.linalg.norm(p[:, None] - p[None], axis=2)
                d = d[np.triu_indices(len(p), 1)]
                self.min_separation = min(self.min_separation, float(d.min()))
                if np.any(d < self.contact_distance):
                    self.contacts += 1
        except Exception as e:
            self._monitor_error = e
            return EventStatus.ReachedTermination(self.td.diagram, f"monitor failed: {e}")
        if self.stop:
            return EventStatus.ReachedTermination(self.td.diagram, f"stop: {self.stop.reason}")
        return EventStatus.DidNothing()

    def time_limit(self) -> float:
        lim = self.options.time_limit_s
        return self.td.scenario.time_limit_s if lim is None else lim

    def run(self) -> TeamResult:
        with frozen_heap():
            if self.options.catch_signals:
                with stop_on_signals(self.stop):
                    return self._run()
            return self._run()

    def _run(self) -> TeamResult:
        opt = self.options
        limit = self.time_limit()
        if not (math.isfinite(limit) and limit > 0):
            raise ValueError(f"time limit must be a positive number of seconds, got {limit}")
        ctx = self.context
        status, falls, error = "time_limit", 0, None
        self._wall0 = time.perf_counter()
        anchor = {n: (None, 0.0) for n in self.names}
        next_sample = 0.0
        try:
            self.simulator.Initialize()
            while ctx.get_time() < limit - 1e-9 and not self.stop:
                self.simulator.AdvanceTo(min(ctx.get_time() + opt.chunk_s, limit))
                if self._monitor_error is not None:
                    raise self._monitor_error
                t = ctx.get_time()
                if t >= next_sample - 1e-9:
                    next_sample = t + COVERAGE_PERIOD_S
                    self.samples.append(self.progress_figures(limit))
                    if opt.progress is not None:
                        opt.progress(self.samples[-1])
                done, moving = True, False
                for n in self.names:
                    X = self.port[(n, "X_WB_true")].Eval(ctx)
                    rpy = X.rotation().ToRollPitchYaw().vector()
                    if max(abs(rpy[0]), abs(rpy[1])) > FALL_TILT_RAD:
                        falls += 1
                    done &= self.port[(n, "done")].Eval(ctx)[0] > 0.5
                    p = X.translation()[:2]
                    a, ta = anchor[n]
                    if a is None or np.linalg.norm(p - a) > opt.stuck_distance_m:
                        anchor[n] = (p.copy(), t)
                    if self.port[(n, "done")].Eval(ctx)[0] > 0.5 or t - anchor[n][1] <= (
                        opt.stuck_timeout_s
                    ):
                        moving = True
                if falls:
                    status = "fell"
                    break
                if done:
                    status = "complete"
                    break
                if not moving:
                    status = "stuck"
                    break
        except Exception as e:
            error = e
        if error is not None:
            status = "error"
        elif self.stop:
            status = "interrupted"
        if not self.samples or self.samples[-1]["sim_time_s"] < ctx.get_time():
            try:
                self.samples.append(self.progress_figures(limit))
            except Exception:
                pass
        return self._result(status, falls, time.perf_counter() - self._wall0, error)

    # -- figures --------------------------------------------------------------------------------
    def layers(self, name: str):
        m = self.port[(name, "elevation_map")].Eval(self.context)
        x0, y0 = self.truth.origin
        x1, y1 = self.truth.origin + np.array(self.truth.heights.shape) * self.truth.resolution
        return m.dense(x0, y0, x1, y1)

    def known_on_truth(self, layers) -> np.ndarray:
        """(I, J) bool on the truth's lattice: the cells the layers know."""
        out = np.zeros(self.truth.heights.shape, dtype=bool)
        ov = _overlap(layers, self.truth)
        if ov is not None:
            sa, sb = ov
            out[sb] = layers.cell_class[sa] != CellClass.UNKNOWN
        return out

    def own_on_truth(self, name: str) -> np.ndarray:
        """(I, J) bool: the cells robot `name` measured itself (its mapper's own-cell grid)."""
        r = next(r for r in self.td.robots if r.name == name)
        mapper = r.stages.mapper
        own = mapper.own_cells(mapper.GetMyContextFromRoot(self.context))
        out = np.zeros(self.truth.heights.shape, dtype=bool)
        if own is None:
            return out
        grid, origin = own
        res = self.truth.resolution
        a0 = np.rint(np.asarray(origin) / res).astype(int)
        b0 = np.rint(self.truth.origin / res).astype(int)
        lo, hi = np.maximum(a0, b0), np.minimum(a0 + grid.shape, b0 + out.shape)
        if np.all(hi > lo):
            out[lo[0] - b0[0] : hi[0] - b0[0], lo[1] - b0[1] : hi[1] - b0[1]] = grid[
                lo[0] - a0[0] : hi[0] - a0[0], lo[1] - a0[1] : hi[1] - a0[1]
            ]
        return out

    def team_coverage(self) -> float:
        n = int(self.reachable.sum())
        if n == 0:
            return 0.0
        known = np.zeros(self.truth.heights.shape, dtype=bool)
        for name in self.names:
            known |= self.known_on_truth(self.layers(name))
        return float((known & self.reachable).sum()) / n

    def progress_figures(self, limit: float) -> dict:
        cov = self.team_coverage()
        return {
            "sim_time_s": self.context.get_time(),
            "time_limit_s": limit,
            "wall_time_s": time.perf_counter() - self._wall0,
            "coverage": cov,
            "explored_area_m2": cov * float(self.reachable.sum()) * self.truth.resolution**2,
        }

    def time_to_95_bound(self) -> float:
        """s, the least time in which any exploration by these robots from their starts could
        know 95 % of the reachable area (evaluation.exploration.coverage_time_bound: each robot
        at its top speed, follower.v_max, along the shortest true path, sees within
        mapping.sensor_range of its sensor all round)."""
        if self._bound is None:
            robots = []
            for r in self.td.robots:
                sc = r.scenario
                robots.append((sc.robot.start[:2], self._reach[r.name], sc.follower.v_max,
                               sc.mapping.sensor_range, _sensor_offset(r)))  # fmt: skip
            b = coverage_time_bound(self.reachable, self.truth.resolution, self.truth.origin,
                                    robots, COVERAGE_GOAL)  # fmt: skip
            self._bound = math.floor(b * 10.0) / 10.0  # a bound: rounded down
        return self._bound

    def time_to(self, goal: float = COVERAGE_GOAL) -> float | None:
        """Simulated s at which team coverage first reached `goal` (linear between samples)."""
        prev = None
        for s in self.samples:
            if s["coverage"] >= goal:
                if prev is None or s["coverage"] <= prev["coverage"]:
                    return round(s["sim_time_s"], 2)
                f = (goal - prev["coverage"]) / (s["coverage"] - prev["coverage"])
                t = prev["sim_time_s"] + f * (s["sim_time_s"] - prev["sim_time_s"])
                return round(t, 2)
            prev = s
        return None

    def _result(self, status: str, falls: int, wall: float, error) -> TeamResult:
        s = self.td.scenario
        t_end = self.context.get_time()
        res2 = s.mapping.resolution**2
        link = self.td.diagram.GetOutputPort("link_stats").Eval(self.context)
        link_obj = self.td.link.link(self.td.link.GetMyContextFromRoot(self.context))
        robots, tracks, layers = {}, {}, {}
        own_count = np.zeros(self.truth.heights.shape, dtype=np.int32)
        known_union = np.zeros(self.truth.heights.shape, dtype=bool)
        rmses = []
        for name in self.names:
            true, est = self.true_tracks[name].arrays(), self.est_tracks[name].arrays()
            tracks[name] = (true, est)
            p = true[1]
            dist = float(np.sum(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1))) if len(p) else 0
            try:
                L = self.layers(name)
            except Exception:
                if error is None:
                    raise
                continue
            layers[name] = L
            truth = self.truths[name]
            sc = score_map(L, truth, self.reachable)
            known_union |= self.known_on_truth(L)
            own = self.own_on_truth(name) & self.reachable
            own_count += own
            mean_kbps, peak_kbps = link_obj.kbps(name, t_end)
            pr = link["per_robot"][name]
            done = bool(self.port[(name, "done")].Eval(self.context)[0] > 0.5)
            if sc.map_rmse_m == sc.map_rmse_m:
                rmses.append(sc.map_rmse_m)
            r_scn = next(r for r in self.td.robots if r.name == name).scenario
            r_cfg = r_scn.robot
            robots[name] = {
                "done": done,
                "start": [float(v) for v in r_cfg.start],
                "coverage": round(sc.coverage, 4),
                "own_coverage": round(float(own.sum()) / max(int(self.reachable.sum()), 1), 4),
                "distance_m": round(dist, 3),
                "explored_area_m2": round(sc.explored_area_m2, 3),
                "map_rmse_m": _r(sc.map_rmse_m, 4),
                "misclassified_fraction": _r(sc.misclassified_fraction, 4),
                "platform": r_cfg.platform,
                "localization": r_scn.localization.source,
                "untraversable_entries": untraversable_entries(truth, p) if len(p) else 0,
                "mean_kbps": round(mean_kbps, 3),
                "peak_kbps": round(peak_kbps, 3),
                "messages_sent": pr["sent"],
                "messages_dropped_cap": pr["dropped_cap"],
                "messages_lost": pr["lost"],
                "messages_received": pr["received"],
            }  # fmt: skip
            if name in self.lost:
                robots[name]["localization_lost_s"] = round(self.lost[name].total_s, 3)
        n_reach = max(int(self.reachable.sum()), 1)
        seen = own_count > 0
        team = {
            "robots": len(self.names),
            "coverage": round(float((known_union & self.reachable).sum()) / n_reach, 4),
            "time_to_95_s": self.time_to(COVERAGE_GOAL),
            "time_to_95_bound_s": self.time_to_95_bound(),
            "distance_m": round(sum(r["distance_m"] for r in robots.values()), 3),
            "overlap_fraction": round(float((own_count > 1).sum()) / max(int(seen.sum()), 1), 4),
            "overlap_area_m2": round(float((own_count > 1).sum()) * res2, 3),
            "mean_kbps": round(float(np.mean([r["mean_kbps"] for r in robots.values()])), 3)
            if robots else 0.0,
            "peak_kbps": round(max((r["peak_kbps"] for r in robots.values()), default=0.0), 3),
            "messages_lost": int(link["total"]["lost_random"] + link["total"]["lost_range"]
                                 + link["total"]["lost_sight"] + link["total"]["lost_down"]),
            "messages_dropped_cap": int(link["total"]["dropped_cap"]),
            "contacts": int(self.contacts),
            "min_separation_m": None if not math.isfinite(self.min_separation)
            else round(self.min_separation, 3),
            "falls": falls,
            "untraversable_entries": int(sum(r["untraversable_entries"] for r in robots.values())),
            "map_rmse_mean_m": _r(float(np.mean(rmses)), 4) if rmses else None,
            "map_rmse_worst_m": _r(float(np.max(rmses)), 4) if rmses else None,
        }  # fmt: skip
        metrics = {
            "scenario": s.name,
            "fidelity": self.td.fidelity,
            "localization": self.td.source,
            "coordination": s.multi.coordination,
            "status": status,
            "exploration_time_s": round(t_end, 3),
            "reachable_area_m2": round(float(self.reachable.sum()) * res2, 3),
            "wall_time_s": round(wall, 2),
            "real_time_factor": round(t_end / wall, 3) if wall > 0 else None,
            "team": team,
            "robots": robots,
            "link": {"params": _link_params(s.multi.link), **link["total"]},
        }
        if self.td.faults:  # the scenario's `faults:`, injected into every robot
            metrics["faults"] = self.td.faults
        if self.stop and status == "interrupted":
            metrics["interrupted_by"] = self.stop.reason
        if error is not None:
            metrics["error"] = f"{type(error).__name__}: {error}"
            metrics["traceback"] = "".join(
                traceback.format_exception(type(error), error, error.__traceback__)
            )
        return TeamResult(metrics, tracks, layers, list(self.samples))


def _link_params(p) -> dict:
    from dataclasses import asdict

    return asdict(p)


def _r(x, n):
    return None if x is None or not np.isfinite(x) else round(float(x), n)


ROBOT_COLOURS = ("#1f3fbf", "#d0208a", "#e07b00", "#008a5e", "#7a3db8", "#8c564b")


def write_team_outputs(run: TeamRun, result: TeamResult, out_dir) -> list[Path]:
    """metrics.json (team and per robot), map.png (the first robot's merged map with every
    robot's true path in its colour), coverage.csv, and per robot robots/<name>/metrics.json,
    map.npz (its merged map), trajectory_true.tum, trajectory_est.tum."""
    import matplotlib

    matplotlib.use("Agg")
    from hexdrake.evaluation.plots import map_figure, save_figure
    from hexdrake.evaluation.report import write_coverage_csv
    from hexdrake.localization.trajectory import Trajectory, write_tum

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name in run.names:
        d = out / "robots" / name
        d.mkdir(parents=True, exist_ok=True)
        (true, est) = result.tracks[name]
        for fname, (t, p, q) in (("trajectory_true.tum", true), ("trajectory_est.tum", est)):
            write_tum(d / fname, Trajectory(t, p, q))
            written.append(d / fname)
        try:
            run.port[(name, "elevation_map")].Eval(run.context).save(d / "map.npz")
            written.append(d / "map.npz")
        except Exception:
            if result.metrics["status"] != "error":
                raise
        m = result.metrics["robots"].get(name, {})
        body = {"scenario": result.metrics["scenario"], "robot": name, **m}
        written.append(write_text(d / "metrics.json", json.dumps(body, indent=2) + "\n"))
    first = run.names[0]
    if first in result.layers:
        mt = result.metrics
        fig = map_figure(
            result.layers[first],
            title=f"{mt['scenario']}: team of {len(run.names)} ({mt['coordination']}), "
            f"{mt['status']}, coverage {mt['team']['coverage']:.3f}; {first}'s merged map",
        )
        for k, name in enumerate(run.names):
            (t, p, _), _ = result.tracks[name]
            if not len(p):
                continue
            c = ROBOT_COLOURS[k % len(ROBOT_COLOURS)]
            for ax in fig.axes[:2]:
                ax.plot(p[:, 0], p[:, 1], "-", lw=1.8, color=c, label=name if ax is fig.axes[1]
                        else None)  # fmt: skip
                ax.plot(*p[0, :2], "o", ms=8, mfc="white", mec=c, mew=2)
                ax.plot(*p[-1, :2], "X", ms=9, mfc=c, mec="k", mew=1)
        fig.axes[1].legend(loc="upper right", fontsize=8, title="robots (true paths)")
        written.append(save_figure(fig, out / "map.png"))
    written.append(write_coverage_csv(out / "coverage.csv", result.samples))
    written.append(write_text(out / "metrics.json", json.dumps(result.metrics, indent=2) + "\n"))
    return written


def start_team_replay(td: TeamDiagram) -> None:
    """Frames the terrain and starts recording the robots and the first robot's map."""
    from hexdrake.runs.replay import frame_terrain

    frame_terrain(td.meshcat, td.terrain.extent)
    td.robot_visualizer.StartRecording()
    if td.visualizers:
        td.visualizers[0].start_history()


def team_replay_html(run: TeamRun) -> str:
    """The recording of all robots as one HTML page, the final merged map and every path."""
    from hexdrake.systems.map_visualizer import with_path_legend

    td = run.td
    if td.visualizers and td.visualizers[0].history is not None:
        td.visualizers[0].finish_history(run.context.get_time())
    td.robot_visualizer.StopRecording()
    td.robot_visualizer.PublishRecording()
    for v in td.visualizers:
        v.ForcedPublish(v.GetMyContextFromRoot(run.context))
    try:
        snap = run.port[(run.names[0], "elevation_map")].Eval(run.context).snapshot()
    except ValueError:
        snap = None
    if snap is not None and td.visualizers:
        td.visualizers[0].draw_map(snap)
    return with_path_legend(td.meshcat.StaticHtml())


def _sensor_offset(robot) -> float:
    """m, how far the robot's mapping sensor sits from its body origin in the horizontal: the
    tracked robot's LIDAR mount, the hexapod's RGB-D camera frame."""
    if robot.scenario.robot.platform == "tracked":
        p = robot.scenario.robot.tracked.lidar_mount
    else:
        from hexdrake.diagrams.sensors import frame_pose_in_body

        p = frame_pose_in_body(robot.station.parts, "rgbd_optical").translation()
    return float(np.hypot(p[0], p[1]))
