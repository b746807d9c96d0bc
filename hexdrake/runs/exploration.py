"""Running an exploration diagram to its end and scoring it: the loop behind `hexdrake explore`
and examples/explore.py.

The simulator advances in short chunks; between chunks the run checks the explorer's `done`,
falls (roll or pitch past 45 deg), being stuck (no progress for `stuck_timeout_s`) and the time
limit, serves the Meshcat buttons (pause/resume, save map, clear map; thesis 4.3.6) and reports
progress. The final metrics compare the built map and the true trajectory with the simulator's
ground truth (hexdrake.evaluation).
"""

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator

from hexdrake.diagrams.exploration import ExplorationDiagram
from hexdrake.evaluation.exploration import (
    reachable_cells,
    score_map,
    truth_grid,
    untraversable_entries,
)
from hexdrake.mapping.elevation_map import MapTooLargeError
from hexdrake.systems.stage_timing import stage_summary

FALL_TILT_RAD = np.deg2rad(45.0)  # roll or pitch beyond this is a fall (as `hexdrake walk`)
BUTTONS = ("Pause / resume", "Save map", "Clear map")


@dataclass
class RunOptions:
    chunk_s: float = 0.5  # s of simulated time between checks
    stuck_timeout_s: float = 90.0  # s without 0.1 m of progress while exploring -> stuck
    stuck_distance_m: float = 0.1
    time_limit_s: float | None = None  # default: the scenario's time_limit_s
    out_dir: str | None = None  # where "Save map" writes
    progress: Callable[[dict], None] | None = None  # called every progress_period_s
    progress_period_s: float = 5.0


@dataclass
class ExplorationResult:
    metrics: dict
    true_trajectory: tuple  # (t, p, q) arrays
    est_trajectory: tuple
    map_layers: object  # DenseLayers over the whole explored area
    extras: dict = field(default_factory=dict)


class ExplorationRun:
    """Owns the Simulator of an ExplorationDiagram and runs it to completion."""

    def __init__(self, exp: ExplorationDiagram, options: RunOptions | None = None):
        self.exp = exp
        self.options = options or RunOptions()
        self.simulator = Simulator(exp.diagram)
        self.context = self.simulator.get_mutable_context()
        s = exp.scenario
        self.truth = truth_grid(exp.station.terrain, s.mapping.resolution, s.mapping.max_step)
        self.reachable = reachable_cells(self.truth, s.robot.start[:2], s.mapping.robot_radius)
        self._paused = False
        self._clicks = dict.fromkeys(BUTTONS, 0)
        if exp.meshcat is not None:
            for name in BUTTONS:
                exp.meshcat.AddButton(name)

    # -- the loop -----------------------------------------------------------------------------
    def run(self) -> ExplorationResult:
        opt, exp = self.options, self.exp
        limit = opt.time_limit_s or exp.scenario.time_limit_s
        d, ctx = exp.diagram, self.context
        done_port = d.GetOutputPort("done")
        true_port = d.GetOutputPort("X_WB_true")
        status = "time_limit"
        falls = 0
        wall0 = time.perf_counter()
        self.simulator.Initialize()
        last_progress_t, anchor_p, anchor_t = -np.inf, None, 0.0
        meshcat = exp.meshcat
        while ctx.get_time() < limit - 1e-9:
            if meshcat is not None and self._serve_buttons():
                time.sleep(0.05)
                continue
            self.simulator.AdvanceTo(min(ctx.get_time() + opt.chunk_s, limit))
            t = ctx.get_time()
            X = true_port.Eval(ctx)
            rpy = X.rotation().ToRollPitchYaw().vector()
            if max(abs(rpy[0]), abs(rpy[1])) > FALL_TILT_RAD:
                falls += 1
                status = "fell"
                break
            if done_port.Eval(ctx)[0] > 0.5:
                status = "complete"
                break
            p = X.translation()[:2]
            if anchor_p is None or np.linalg.norm(p - anchor_p) > opt.stuck_distance_m:
                anchor_p, anchor_t = p.copy(), t
            elif t - anchor_t > opt.stuck_timeout_s:
                status = "stuck"
                break
            if opt.progress is not None and t - last_progress_t >= opt.progress_period_s:
                last_progress_t = t
                opt.progress(self.progress_figures(limit))
        wall = time.perf_counter() - wall0
        return self._result(status, falls, wall)

    def progress_figures(self, limit: float) -> dict:
        snap = self.exp.diagram.GetOutputPort("map").Eval(self.context)
        figures = {"sim_time_s": self.context.get_time(), "time_limit_s": limit}
        if 0 in snap.layers.shape:
            return figures | {"explored_area_m2": 0.0, "coverage": 0.0}
        s = score_map(self.map_layers(), self.truth, self.reachable)
        return figures | {"explored_area_m2": s.explored_area_m2, "coverage": s.coverage}

    def live_map(self):
        """The whole live map, from the diagram's `elevation_map` port (a user's own mapper
        without that port: its `map` attribute)."""
        d = self.exp.diagram
        if d.HasOutputPort("elevation_map"):
            return d.GetOutputPort("elevation_map").Eval(self.context)
        return self.exp.mapper.map

    def clear_map(self) -> None:
        """The operator's "clear map" (4.3.6): a new map in the mapper's context."""
        mapper = self.exp.mapper
        if hasattr(mapper, "clear_map"):
            mapper.clear_map(mapper.GetMyMutableContextFromRoot(self.context))
        else:
            mapper.reset()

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
    def _result(self, status: str, falls: int, wall: float) -> ExplorationResult:
        exp, s = self.exp, self.exp.scenario
        t_end = self.context.get_time()
        true = exp.true_logger.arrays()
        est = exp.est_logger.arrays()
        p_true = true[1]
        traversed = float(np.sum(np.linalg.norm(np.diff(p_true[:, :2], axis=0), axis=1)))
        layers = self.map_layers()
        scores = score_map(layers, self.truth, self.reachable)
        modules = {}
        for stage, systems in exp.stages.items():
            timed_systems = [x for x in systems if hasattr(x, "stage_times_ms")]
            # Rate and time per update of the stage's main system; wall share of all of them.
            summary = stage_summary(
                timed_systems[0].stage_times_ms if timed_systems else [], t_end, wall
            )
            total_s = sum(sum(x.stage_times_ms) for x in timed_systems) / 1e3
            summary["wall_share"] = round(total_s / wall, 4) if wall > 0 else 0.0
            summary["systems"] = [x.get_name() for x in systems]
            modules[stage] = summary
        accounted = sum(m["wall_share"] for m in modules.values())
        modules["simulation_and_rendering_rest"] = {"wall_share": round(max(0.0, 1 - accounted), 4)}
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
            "modules": modules,
        }
        if exp.diagram.HasOutputPort("slam_stats"):  # the SLAM back end (hexdrake.slam)
            metrics["slam"] = dict(exp.diagram.GetOutputPort("slam_stats").Eval(self.context))
        return ExplorationResult(metrics, true, est, layers)


def _r(x: float, n: int):
    return None if not np.isfinite(x) else round(float(x), n)


def write_outputs(run: ExplorationRun, result: ExplorationResult, out_dir) -> list[Path]:
    """metrics.json, map.npz, map.png, trajectory_true.tum, trajectory_est.tum, diagram.svg
    (replay.html is written by the caller, which owns the Meshcat recording)."""
    from hexdrake.diagrams.drawing import write_diagram
    from hexdrake.localization.trajectory import Trajectory, write_tum
    from hexdrake.mapping.image import write_png

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    path = out / "metrics.json"
    path.write_text(json.dumps(result.metrics, indent=2) + "\n")
    written.append(path)
    L = result.map_layers
    path = out / "map.npz"
    np.savez_compressed(
        path,
        elevation=L.elevation,
        variance=L.variance,
        cell_class=L.cell_class,
        cost=L.cost,
        origin=L.origin,
        resolution=np.float64(L.resolution),
    )
    written.append(path)
    path = out / "map.png"
    travelled = result.true_trajectory[1][:, :2] if len(result.true_trajectory[0]) else None
    scale = max(1, int(round(600 / max(L.shape)))) if max(L.shape) else 1
    write_png(path, L, scale=scale, waypoints=run.live_map().waypoints, travelled=travelled)
    written.append(path)
    for name, (t, p, q) in (
        ("trajectory_true.tum", result.true_trajectory),
        ("trajectory_est.tum", result.est_trajectory),
    ):
        path = out / name
        write_tum(path, Trajectory(t, p, q))
        written.append(path)
    try:
        written.append(write_diagram(run.exp.diagram, out / "diagram.svg"))
    except RuntimeError as e:  # no Graphviz: keep the .dot source instead
        written.append(write_diagram(run.exp.diagram, out / "diagram.dot"))
        print(f"note: {e}; wrote diagram.dot instead")
    return written
