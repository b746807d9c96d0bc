"""Running an exploration diagram to its end and scoring it: the loop behind `hexdrake explore`
and examples/custom_stage.py.

The simulator advances in short chunks; between chunks the run checks the explorer's `done`,
falls (roll or pitch past 45 deg), being stuck (no progress for `stuck_timeout_s`) and the time
limit, serves the Meshcat buttons (pause/resume, save map, clear map; thesis 4.3.6), reports
progress and writes checkpoints. The run reads the diagram through its exported ports only
(`done`, `X_WB_true`, `pose_estimate`, `map`, and `elevation_map` / `slam_stats` when the
diagram exports them); the trajectories are sampled from the pose ports by the simulator's
monitor, which also stops the simulation at the next step when a stop is asked (SIGINT,
SIGTERM: hexdrake.runs.interrupt). A stage raising ends the run with status `error`; every
ending keeps the outputs for the time reached. The final metrics compare the built map and the
true trajectory with the simulator's ground truth (hexdrake.evaluation).
"""

import gc
import json
import math
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from hexdrake.atomic import atomic_path, write_text
from hexdrake.diagrams.exploration import (
    TRAJECTORY_RATE_HZ,
    ExplorationDiagram,
    exploration_bounds,
)
from hexdrake.evaluation.bounds import bounded_truth
from hexdrake.evaluation.exploration import (
    check_start_clear,
    reachable_cells,
    score_map,
    truth_grid,
    untraversable_entries,
)
from hexdrake.mapping.elevation_map import MapTooLargeError
from hexdrake.mapping.traversability import slope_rule
from hexdrake.runs.faults import fault_outcomes, fault_times
from hexdrake.runs.interrupt import StopRequest, stop_on_signals
from hexdrake.systems.stage_timing import stage_summary, total_ms
from hexdrake.timing import frozen_heap

FALL_TILT_RAD = np.deg2rad(45.0)  # roll or pitch beyond this is a fall (as `hexdrake walk`)
BUTTONS = ("Pause / resume", "Save map", "Clear map")
# How a run ended (metrics.json `status`); "running" marks a checkpoint.
STATUSES = ("complete", "fell", "stuck", "time_limit", "interrupted", "error", "running")


@dataclass
class RunOptions:
    chunk_s: float = 0.5  # s of simulated time between checks
    stuck_timeout_s: float = 90.0  # s without 0.1 m of progress while exploring -> stuck
    stuck_distance_m: float = 0.1
    time_limit_s: float | None = None  # default: the scenario's time_limit_s
    out_dir: str | None = None  # where "Save map" and the checkpoints write
    progress: Callable[[dict], None] | None = None  # called every progress_period_s
    progress_period_s: float = 2.0  # s of simulated time between samples (coverage.png, progress)
    checkpoint_s: float = 60.0  # s of simulated time between checkpoints into out_dir (0: none)
    catch_signals: bool = True  # SIGINT / SIGTERM stop the run cleanly (main thread only)
    command: list[str] | None = None  # the command line, for run_info.json (default: sys.argv)


@dataclass
class ExplorationResult:
    metrics: dict
    true_trajectory: tuple  # (t, p, q) arrays
    est_trajectory: tuple
    map_layers: object  # DenseLayers over the whole explored area
    extras: dict = field(default_factory=dict)
    waypoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (K, 2) world m


class PoseTrack:
    """A trajectory sampled from a pose port at a fixed rate (t, p, scalar-last q), fed by the
    simulator's monitor: at every step that reaches a sample time (the diagram's own periodic
    events make those step boundaries)."""

    def __init__(self, port, rate_hz: float):
        self.port = port
        self.period = 1.0 / rate_hz
        self.t: list[float] = []
        self.pq: list[np.ndarray] = []
        self._next = 0.0

    def sample(self, context) -> None:
        t = context.get_time()
        again = bool(self.t) and t - self.t[-1] < 1e-9  # two event times a rounding apart
        if t < self._next - 1e-9 and not again:
            return
        X = self.port.Eval(context)
        w, x, y, z = X.rotation().ToQuaternion().wxyz()
        if again:  # the later of the two steps: the pose after every update due at that time
            self.t.pop()
            self.pq.pop()
        self.t.append(t)
        self.pq.append(np.r_[X.translation(), x, y, z, w])
        self._next = (math.floor(t / self.period + 1e-6) + 1) * self.period

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self.t:
            return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4))
        a = np.array(self.pq)
        return np.array(self.t), a[:, :3], a[:, 3:]


def scenario_truth(s, terrain):
    """The truth a run scores its map against: the terrain on the map's lattice by the map's
    own rule (eq. (24), the slope filter, the clearance under a roof), outside the
    exploration bounds untraversable."""
    truth = truth_grid(terrain, s.mapping.resolution, s.mapping.max_step,
                       rule=slope_rule(s.mapping), min_clearance=s.mapping.min_clearance)  # fmt: skip
    return bounded_truth(truth, exploration_bounds(s, terrain.extent))


class LostClock:
    """Simulated time during which a `localization_lost` port read 1, fed by the simulator's
    monitor after every step: a step counts as lost when the port was 1 at its start (the value
    holds between the localization's updates, which bound the steps)."""

    def __init__(self, port):
        self.port = port
        self.total_s = 0.0
        self._t: float | None = None
        self._lost = False

    def sample(self, context) -> None:
        t = context.get_time()
        if self._t is not None and self._lost:
            self.total_s += max(0.0, t - self._t)
        self._t, self._lost = t, bool(self.port.Eval(context)[0] > 0.5)


class ExplorationRun:
    """Owns the Simulator of an ExplorationDiagram and runs it to completion."""

    def __init__(self, exp: ExplorationDiagram, options: RunOptions | None = None):
        self.exp = exp
        self.options = options or RunOptions()
        d = exp.diagram
        self.simulator = Simulator(d)
        self.context = self.simulator.get_mutable_context()
        s = exp.scenario
        self.truth = scenario_truth(s, exp.station.terrain)
        # a robot on an obstacle (or its edge) walks off it: refused before anything runs
        check_start_clear(self.truth, s.robot.start, s.mapping.robot_radius, s.mapping.max_step)
        self.reachable = reachable_cells(self.truth, s.robot.start[:2], s.mapping.robot_radius)
        self.ports = {
            name: d.GetOutputPort(name) for name in ("done", "X_WB_true", "pose_estimate", "map")
        }
        self.lost = LostClock(d.GetOutputPort("localization_lost")) if d.HasOutputPort(
            "localization_lost") else None  # fmt: skip
        self.true_track = PoseTrack(self.ports["X_WB_true"], TRAJECTORY_RATE_HZ)
        self.est_track = PoseTrack(self.ports["pose_estimate"], TRAJECTORY_RATE_HZ)
        self.stop = StopRequest()
        self.checkpoints = 0  # checkpoints written
        self.samples: list[dict] = []  # progress_figures() over the run: coverage over time
        self._wall0 = time.perf_counter()
        self._paused = False
        self._clicks = dict.fromkeys(BUTTONS, 0)
        self._monitor_error: BaseException | None = None
        # called with the context after every simulator step, and with the run between chunks
        # (hexdrake.runs.sharing: the LCM log, the ZeroMQ bridge, operator commands)
        self.step_hooks: list[Callable] = []
        self.chunk_hooks: list[Callable] = []
        self.simulator.set_monitor(self._monitor)
        if exp.meshcat is not None:
            for name in BUTTONS:
                exp.meshcat.AddButton(name)

    # -- the loop -----------------------------------------------------------------------------
    def request_stop(self, reason: str = "requested") -> None:
        """Stops the run at the next simulator step; it ends with status `interrupted`."""
        self.stop.request(reason)

    def _monitor(self, context) -> EventStatus:
        """Called by the simulator after every step: samples the trajectories and ends
        AdvanceTo early when a stop was asked. Never raises (a failure stops the run)."""
        try:
            self.true_track.sample(context)
            self.est_track.sample(context)
            if self.lost is not None:
                self.lost.sample(context)
            for hook in self.step_hooks:
                hook(context)
        except Exception as e:  # reported as the run's error by run()
            self._monitor_error = e
            return EventStatus.ReachedTermination(self.exp.diagram, f"monitor failed: {e}")
        if self.stop:
            return EventStatus.ReachedTermination(self.exp.diagram, f"stop: {self.stop.reason}")
        return EventStatus.DidNothing()

    def run(self) -> ExplorationResult:
        with frozen_heap():
            if self.options.catch_signals:
                with stop_on_signals(self.stop):
                    return self._run()
            return self._run()

    def time_limit(self) -> float:
        limit = self.options.time_limit_s
        return self.exp.scenario.time_limit_s if limit is None else limit

    def _run(self) -> ExplorationResult:
        opt = self.options
        limit = self.time_limit()
        if not (math.isfinite(limit) and limit > 0):
            raise ValueError(f"time limit must be a positive number of seconds, got {limit}")
        ctx = self.context
        status, falls, error = "time_limit", 0, None
        wall0 = self._wall0 = time.perf_counter()
        last_progress_t, anchor_p, anchor_t = -np.inf, None, 0.0
        next_checkpoint = opt.checkpoint_s if opt.checkpoint_s and opt.out_dir else math.inf
        meshcat = self.exp.meshcat
        # the run stops at the faults' window ends for their figures (metrics.json `faults`)
        marks = [x for x in fault_times(self.exp.faults) if 0.0 < x < limit]
        try:
            self.simulator.Initialize()
            self.samples.append(self.progress_figures(limit))
            while ctx.get_time() < limit - 1e-9:
                if self.stop:
                    break
                for hook in self.chunk_hooks:
                    hook(self)
                if meshcat is not None and self._serve_buttons():
                    time.sleep(0.05)
                    continue
                target = min(ctx.get_time() + opt.chunk_s, limit)
                while marks and marks[0] <= ctx.get_time() + 1e-9:
                    marks.pop(0)
                if marks and marks[0] < target:
                    target = marks[0]
                self.simulator.AdvanceTo(target)
                if self._monitor_error is not None:
                    raise self._monitor_error
                if self.stop:
                    break
                t = ctx.get_time()
                X = self.ports["X_WB_true"].Eval(ctx)
                rpy = X.rotation().ToRollPitchYaw().vector()
                if max(abs(rpy[0]), abs(rpy[1])) > FALL_TILT_RAD:
                    falls += 1
                    status = "fell"
                    break
                if self.ports["done"].Eval(ctx)[0] > 0.5:
                    status = "complete"
                    break
                p = X.translation()[:2]
                if self._held():  # an operator's pause or wait, a lost localization: not stuck
                    anchor_p, anchor_t = p.copy(), t
                if anchor_p is None or np.linalg.norm(p - anchor_p) > opt.stuck_distance_m:
                    anchor_p, anchor_t = p.copy(), t
                elif t - anchor_t > opt.stuck_timeout_s:
                    status = "stuck"
                    break
                at_mark = abs(t - target) < 1e-9 and target in fault_times(self.exp.faults)
                if t - last_progress_t >= opt.progress_period_s or at_mark:
                    last_progress_t = t
                    self.samples.append(self.progress_figures(limit))
                    if opt.progress is not None:
                        opt.progress(self.samples[-1])
                if t >= next_checkpoint - 1e-9:
                    self.write_checkpoint(time.perf_counter() - wall0)
                    next_checkpoint = (
                        math.floor(t / opt.checkpoint_s + 1e-9) + 1
                    ) * opt.checkpoint_s
            if not self.samples or self.samples[-1]["sim_time_s"] < ctx.get_time():
                self.samples.append(self.progress_figures(limit))  # the end, for coverage.png
        except Exception as e:  # a stage (or the run) raised: keep what was reached
            error = e
        if error is not None:
            status = "error"
        elif self.stop:
            status = "interrupted"
        wall = time.perf_counter() - wall0
        return self._result(status, falls, wall, error)

    def _held(self) -> bool:
        """The explorer holds the robot: on an operator's command (paused or waiting), or while
        the localization is lost (the robot stands until it is back; a loss that never ends
        ends the run at its time limit, not as stuck)."""
        d = self.exp.diagram
        if self.lost is not None and self.lost.port.Eval(self.context)[0] > 0.5:
            return True
        if not d.HasOutputPort("exploration_status"):
            return False
        mode = d.GetOutputPort("exploration_status").Eval(self.context).get("mode")
        return mode in ("paused", "waiting")

    def write_checkpoint(self, wall: float) -> list[Path]:
        """The outputs so far (metrics.json with status `running`, the map, the trajectories)
        into out_dir, so a run killed without warning leaves its last checkpoint."""
        result = self._result("running", 0, wall, None)
        written = write_outputs(self, result, self.options.out_dir, checkpoint=True)
        self.checkpoints += 1
        # the pictures' matplotlib figures are reference cycles (tens of thousands of objects):
        # collected here, between updates, not by a full collection inside a later map update
        # (one took 60 ms of it)
        gc.collect()
        return written

    # -- what the ports say -------------------------------------------------------------------
    def map_snapshot(self):
        """The `map` port: the MapSnapshot of the cache window (layers, waypoints, time)."""
        return self.ports["map"].Eval(self.context)

    def live_map(self):
        """The whole live map (an ElevationMap), from the diagram's `elevation_map` port (a
        user's own mapper without that port: its `map` attribute)."""
        d = self.exp.diagram
        if d.HasOutputPort("elevation_map"):
            return d.GetOutputPort("elevation_map").Eval(self.context)
        return self.exp.mapper.map

    def map_layers(self):
        """The whole map as DenseLayers; a map too large for that (MapTooLargeError: data far
        beyond the terrain) is cut to the terrain's extent, which is all the metrics score."""
        m = self.live_map()
        try:
            return m.dense_all()
        except MapTooLargeError:
            x0, y0 = self.truth.origin
            x1, y1 = self.truth.origin + np.array(self.truth.heights.shape) * self.truth.resolution
            return m.dense(x0, y0, x1, y1)

    def clear_map(self) -> None:
        """The operator's "clear map" (4.3.6): a new map in the mapper's context."""
        mapper = self.exp.mapper
        if hasattr(mapper, "clear_map"):
            mapper.clear_map(mapper.GetMyMutableContextFromRoot(self.context))
        else:
            mapper.reset()

    def slam_stats(self) -> dict | None:
        """metrics.json `slam`: the diagram's `slam_stats` port (a dict) when it exports one."""
        d = self.exp.diagram
        if not d.HasOutputPort("slam_stats"):
            return None
        return _jsonable(dict(d.GetOutputPort("slam_stats").Eval(self.context)))

    def progress_figures(self, limit: float) -> dict:
        snap = self.map_snapshot()
        figures = {
            "sim_time_s": self.context.get_time(),
            "time_limit_s": limit,
            "wall_time_s": time.perf_counter() - self._wall0,
        }
        if 0 in snap.layers.shape:
            return figures | {"explored_area_m2": 0.0, "coverage": 0.0}
        s = score_map(self.map_layers(), self.truth, self.reachable)
        return figures | {"explored_area_m2": s.explored_area_m2, "coverage": s.coverage}

    def _serve_buttons(self) -> bool:
        """Handles Meshcat button clicks; returns True while paused."""
        m = self.exp.meshcat
        for name in BUTTONS:
            n = m.GetButtonClicks(name)
            if n == self._clicks[name]:
                continue
            self._clicks[name] = n
            if name == "Pause / resume":
                self._paused = not self._paused
            elif name == "Save map":
                out = Path(self.options.out_dir or ".")
                out.mkdir(parents=True, exist_ok=True)
                self.live_map().save(out / f"map_t{self.context.get_time():.0f}.hxmap")
            elif name == "Clear map":
                self.clear_map()
        return self._paused

    # -- scoring ------------------------------------------------------------------------------
    def _result(self, status: str, falls: int, wall: float, error) -> ExplorationResult:
        """The metrics and outputs for the time reached. After an error each part is taken
        separately: what cannot be evaluated any more is left empty, never a second raise."""
        exp, s = self.exp, self.exp.scenario
        t_end = self.context.get_time()
        true = self.true_track.arrays()
        est = self.est_track.arrays()
        p_true = true[1]
        traversed = float(np.sum(np.linalg.norm(np.diff(p_true[:, :2], axis=0), axis=1)))
        problems = []
        try:
            layers = self.map_layers()
        except Exception as e:
            if error is None:
                raise
            problems.append(f"map: {type(e).__name__}: {e}")
            layers = _empty_layers(s.mapping.resolution)
        try:
            waypoints = np.asarray(self.map_snapshot().waypoints, dtype=float).reshape(-1, 2)
        except Exception as e:
            if error is None:
                raise
            problems.append(f"waypoints: {type(e).__name__}: {e}")
            waypoints = np.zeros((0, 2))
        scores = score_map(layers, self.truth, self.reachable)
        metrics = {
            "scenario": s.name,
            "fidelity": exp.fidelity,
            "localization": exp.source,
            "status": status,
            "exploration_time_s": round(t_end, 3),
            "traversed_distance_m": round(traversed, 3),
            "explored_area_m2": round(scores.explored_area_m2, 3),
            "reachable_area_m2": round(float(self.reachable.sum()) * s.mapping.resolution**2, 3),
            "coverage": round(scores.coverage, 4),
            "map_rmse_m": _r(scores.map_rmse_m, 4),
            "map_rmse_all_m": _r(scores.map_rmse_all_m, 4),
            "misclassified_fraction": _r(scores.misclassified_fraction, 4),
            "untraversable_entries": untraversable_entries(self.truth, p_true),
            "falls": falls,
            "wall_time_s": round(wall, 2),
            "real_time_factor": round(t_end / wall, 3) if wall > 0 else None,
            "modules": self._modules(t_end, wall),
        }
        if self.lost is not None:  # the robot stood this long for a lost localization
            metrics["localization_lost_s"] = round(self.lost.total_s, 3)
        if self.stop and status == "interrupted":
            metrics["interrupted_by"] = self.stop.reason
        if exp.faults:  # the scenario's `faults:` and what they did
            metrics["faults"] = fault_outcomes(
                exp.faults, true, est, self.samples, t_end, scores.explored_area_m2, error
            )
        if exp.station.platform == "tracked":  # the LIDAR's cost and odometry (issue 12)
            from hexdrake.diagrams.platforms.tracked import lidar_stats

            metrics["lidar"] = lidar_stats(exp.station, self.context)
        try:
            slam = self.slam_stats()  # the SLAM back end (hexdrake.slam)
            if slam is not None:
                metrics["slam"] = slam
        except Exception as e:
            if error is None:
                raise
            problems.append(f"slam: {type(e).__name__}: {e}")
        if error is not None:
            metrics["error"] = f"{type(error).__name__}: {error}"
            metrics["traceback"] = "".join(
                traceback.format_exception(type(error), error, error.__traceback__)
            )
            if problems:
                metrics["error_outputs"] = problems
        extras = {"progress": list(self.samples)}
        return ExplorationResult(metrics, true, est, layers, extras, waypoints=waypoints)

    def _modules(self, t_end: float, wall: float) -> dict:
        modules = {}
        for stage, systems in self.exp.stages.items():
            timed_systems = [x for x in systems if hasattr(x, "stage_times_ms")]
            # Rate and time per update of the stage's main system; wall share of all of them.
            summary = stage_summary(
                timed_systems[0].stage_times_ms if timed_systems else [], t_end, wall
            )
            total_s = sum(total_ms(x.stage_times_ms) for x in timed_systems) / 1e3
            summary["wall_share"] = round(total_s / wall, 4) if wall > 0 else 0.0
            summary["systems"] = [x.get_name() for x in systems]
            modules[stage] = summary
        accounted = sum(m["wall_share"] for m in modules.values())
        modules["simulation_and_rendering_rest"] = {"wall_share": round(max(0.0, 1 - accounted), 4)}
        return modules


def _r(x: float, n: int):
    return None if not np.isfinite(x) else round(float(x), n)


def _jsonable(x):
    """A port's plain value as JSON-ready Python (numpy scalars and arrays, tuples, NaN)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _empty_layers(resolution: float):
    from hexdrake.mapping import DenseLayers

    z = np.zeros((0, 0))
    return DenseLayers(z, z, z.astype(np.uint8), z, np.zeros(2), resolution)


def _saveable_map(run: ExplorationRun, result: ExplorationResult):
    """The run's live ElevationMap when it can be saved as a map file, else None."""
    from hexdrake.mapping.elevation_map import ElevationMap

    try:
        live = run.live_map()
    except Exception:
        if result.metrics.get("status") != "error":
            raise
        return None  # after a stage's error the map may not be readable: the dense layers
    return live if isinstance(live, ElevationMap) else None


def write_outputs(
    run: ExplorationRun, result: ExplorationResult, out_dir, *, checkpoint: bool = False
) -> list[Path]:
    """metrics.json, map.npz (the map file of ElevationMap.save: `hexdrake map show|convert`),
    map.png, trajectory_true.tum, trajectory_est.tum and, unless this
    is a checkpoint, diagram.svg and through hexdrake.evaluation.report the other pictures
    (trajectory.png, errors.png, coverage.png), coverage.csv, scenario.yaml, run_info.json and
    report.html (replay.html is written by the caller, which owns the Meshcat recording; the
    report links it). Each file is written to a temporary name in out_dir and renamed into
    place; metrics.json comes last, so it never describes files that are not there yet."""
    from hexdrake.diagrams.drawing import stage_groups, write_diagram
    from hexdrake.evaluation.report import write_run_files
    from hexdrake.localization.trajectory import Trajectory, write_tum

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    L = result.map_layers
    path = out / "map.npz"
    live = _saveable_map(run, result)
    if live is not None:  # the map file of ElevationMap.save and the Meshcat "Save map" button
        live.save(path)
    else:  # a user's own map class, or no map after an error: the dense layers' arrays
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(
                f,
                elevation=L.elevation,
                variance=L.variance,
                cell_class=L.cell_class,
                cost=L.cost,
                origin=L.origin,
                resolution=np.float64(L.resolution),
            )
    written.append(path)
    for name, (t, p, q) in (
        ("trajectory_true.tum", result.true_trajectory),
        ("trajectory_est.tum", result.est_trajectory),
    ):
        path = out / name
        write_tum(path, Trajectory(t, p, q))
        written.append(path)
    if not checkpoint:
        groups = stage_groups(run.exp)  # the stages drawn as labelled blocks
        try:
            written.append(write_diagram(run.exp.diagram, out / "diagram.svg", groups=groups))
        except RuntimeError as e:  # no Graphviz: keep the .dot source instead
            written.append(write_diagram(run.exp.diagram, out / "diagram.dot", groups=groups))
            print(f"note: {e}; wrote diagram.dot instead")
    # the pictures (map.png a figure), and unless a checkpoint coverage.csv, scenario.yaml,
    # run_info.json and report.html (built from those and the metrics given here)
    written += write_run_files(run, result, out, checkpoint=checkpoint)
    written.append(write_text(out / "metrics.json", json.dumps(result.metrics, indent=2) + "\n"))
    return written
