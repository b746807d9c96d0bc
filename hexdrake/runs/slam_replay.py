"""A recorded run's mapping-stage inputs replayed through the SLAM back end offline
(`hexdrake bench slam --replay RUN_DIR`), with scenario keys overridden, and scored as the live
run was: the map against the true terrain (hexdrake.runs.exploration.scenario_truth), the
corrected pose against the run's trajectory_true.tum.

The inputs are the run's (hexdrake.slam.recording); what changes is only what the overrides
change in the back end (`localization.loop_closure.*`, the map's `mapping.*` keys that act after
the cloud: resolution, fusion, traversability); other keys are refused (they would change the
truth scored, or nothing). What acted before the recording (the cloud's stride and range cut,
the points above `mapping.max_height_above_robot` dropped by the mapper system, the
localization, the explorer) is the run's: the path is the recorded one; a lower
`max_height_above_robot` still acts through the map's own overhead split. With no overrides the replay reproduces the live run's map exactly (the same
arrays through the same deterministic pipeline), which the tests check.
"""

from __future__ import annotations

import copy
import math
import time
from pathlib import Path

import numpy as np

from hexdrake.runs.outputs import RECORDING_DIR

_REPLAYABLE = ("mapping.", "localization.loop_closure.")


class ReplayError(ValueError):
    """A run folder that cannot be replayed: no recording, no scenario.yaml, no truth."""


def _truth_track(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(t (K,), xyz (K, 3)) of a TUM file (t x y z qx qy qz qw)."""
    try:
        a = np.loadtxt(path, ndmin=2)
    except (OSError, ValueError) as e:
        raise ReplayError(f"{path}: not a readable TUM trajectory ({e})") from None
    if a.shape[0] == 0 or a.shape[1] != 8 or not np.all(np.isfinite(a)):
        raise ReplayError(f"{path}: expected rows of 8 finite numbers (t x y z qx qy qz qw)")
    order = np.argsort(a[:, 0], kind="stable")
    return a[order, 0], a[order, 1:4]


def _at(t_track: np.ndarray, p_track: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The track's positions linearly interpolated at times t (held at its ends)."""
    return np.stack([np.interp(t, t_track, p_track[:, i]) for i in range(3)], axis=1)


def replay_run(run_dir, overrides: dict | None = None, progress=None, *, keep_map=False) -> dict:
    """Replays RUN_DIR's mapper_inputs/ with the run's scenario.yaml (plus `overrides`: dotted
    scenario keys -> values, as `--set`). Returns the replay's figures and, when the folder
    holds the live run's metrics.json, the live run's same figures beside them. Ctrl-C stops
    the replay early: what it reached is scored (`interrupted` true). keep_map: the replayed
    ElevationMap under the key `map` (not JSON)."""
    from hexdrake.diagrams.exploration import exploration_bounds
    from hexdrake.evaluation.exploration import reachable_cells, score_map
    from hexdrake.mapping.elevation_map import MapTooLargeError
    from hexdrake.runs.batch import load_with_overrides
    from hexdrake.runs.exploration import scenario_truth
    from hexdrake.slam.pipeline import MappingPipeline
    from hexdrake.slam.recording import check_chunks, read_inputs, read_meta
    from hexdrake.terrain.generators import make_terrain

    run = Path(run_dir)
    if not run.is_dir():
        raise ReplayError(f"{run}: no such folder (give the run's --out folder)")
    if run.name == RECORDING_DIR and (run / "meta.json").is_file():
        run = run.parent  # the recording's own folder given: its run is the one above
    rec = run / RECORDING_DIR
    meta = read_meta(rec)  # a clear error when there is no recording
    bad = [k for k in (overrides or {}) if not k.startswith(_REPLAYABLE)]
    if bad:
        raise ReplayError(
            f"--set {bad[0]}: a replay changes only the back end's keys (mapping.*, "
            "localization.loop_closure.*); the recorded inputs and the truth stay the run's"
        )
    check_chunks(rec)  # a truncated chunk is found now, not after minutes of replay
    if not (run / "scenario.yaml").is_file():
        raise ReplayError(f"{run}: no scenario.yaml (the run's resolved scenario)")
    if not (run / "trajectory_true.tum").is_file():
        raise ReplayError(f"{run}: no trajectory_true.tum (the truth the pose is scored on)")
    s = load_with_overrides(str(run / "scenario.yaml"), dict(overrides or {}))
    terrain = make_terrain(s.terrain, s.base_dir)
    truth = scenario_truth(s, terrain)
    reach = reachable_cells(truth, s.robot.start[:2], s.mapping.robot_radius)
    lc = s.localization.loop_closure
    use_lc = lc.enabled and meta.get("source") != "truth"
    pipe = MappingPipeline(
        s.mapping, np.asarray(meta["X_BC"]), lc if use_lc else None,
        exploration_bounds(s, terrain.extent),
    )  # fmt: skip
    pipe.warmup()  # one-off compilation is not an update's cost
    st = pipe.initial_state()
    rows = []  # (t, odometry xyz, corrected xyz, ms) per update replayed
    interrupted = False
    wall0 = time.perf_counter()
    last_note = wall0
    try:
        for t, X, pts, clear, reset in read_inputs(rec, with_reset=True):
            w0 = time.perf_counter()
            if reset:  # the operator cleared the map here in the run
                st = pipe.cleared(st)
            new = copy.deepcopy(st)  # the Context copies the state before the update ...
            pipe.update(new, t, X, pts, clear)
            new = copy.deepcopy(new)  # ... and the result back into the context
            row = (t, X[:3, 3].copy(), (new.correction() @ X)[:3, 3],
                   (time.perf_counter() - w0) * 1e3)  # fmt: skip
            st = new  # one assignment: a Ctrl-C leaves the state before or after an update
            rows.append(row)
            if progress and time.perf_counter() - last_note >= 10.0:
                last_note = time.perf_counter()
                progress(f"replayed {t:.0f} s of the run, {last_note - wall0:.0f} s wall")
    except KeyboardInterrupt:
        interrupted = True
    if not rows:
        raise ReplayError(f"{rec}: the recording holds no update")
    ts = np.array([r[0] for r in rows])
    odom = np.array([r[1] for r in rows])
    corr = np.array([r[2] for r in rows])
    ms = [r[3] for r in rows]
    t_true, p_true = _truth_track(run / "trajectory_true.tum")
    # scored where the truth was logged and the pose is finite (a non-finite recorded pose is
    # a skipped update for the pipeline, not an error of the replay)
    scored = (ts >= t_true[0] - 1e-6) & (ts <= t_true[-1] + 0.05)
    scored &= np.all(np.isfinite(odom), axis=1) & np.all(np.isfinite(corr), axis=1)
    if not scored.any():
        raise ReplayError(f"{run}: trajectory_true.tum does not cover the recorded updates")
    P = _at(t_true, p_true, ts[scored])
    err_odom = np.linalg.norm(odom[scored, :2] - P[:, :2], axis=1)
    err = np.linalg.norm(corr[scored, :2] - P[:, :2], axis=1)
    try:
        layers = st.map.dense_all()
    except MapTooLargeError:
        x0, y0 = truth.origin
        x1, y1 = truth.origin + np.array(truth.heights.shape) * truth.resolution
        layers = st.map.dense(x0, y0, x1, y1)
    sc = score_map(layers, truth, reach)
    stats = pipe.stats(st) if use_lc else {}
    out = {
        "run": str(run),
        "overrides": dict(overrides or {}),
        "interrupted": interrupted,
        "updates": len(ts),
        "updates_scored": int(scored.sum()),  # within the truth's times, finite poses
        "sim_time_s": round(float(ts[-1]), 1),
        "wall_time_s": round(time.perf_counter() - wall0, 1),
        "map_rmse_cm": round(100 * sc.map_rmse_m, 2),
        "coverage": round(sc.coverage, 4),
        "ate_odometry_cm": round(100 * float(np.sqrt(np.mean(err_odom**2))), 2),
        "ate_cm": round(100 * float(np.sqrt(np.mean(err**2))), 2),
        "final_error_cm": round(100 * float(err[-1]), 2),
        "max_error_cm": round(100 * float(err.max()), 2),
        "mean_update_ms": round(float(np.mean(ms)), 2),
        "max_update_ms": round(float(np.max(ms)), 2),
        "slam": _slam_figures(stats),
    }
    out["live"] = _live(run / "metrics.json")
    if keep_map:
        out["map"] = st.map
    return out


_SLAM_KEYS = ("closures_accepted", "match_accepted", "submaps", "kept_megabytes",
              "heading_drift_mrad_per_m", "scale_error_percent")  # fmt: skip


def _slam_figures(stats: dict) -> dict:
    return {k: stats[k] for k in _SLAM_KEYS if k in stats}


def _live(path: Path) -> dict | None:
    """The live run's figures to set beside the replay's (None without a metrics.json)."""
    import json

    try:
        m = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    rmse = m.get("map_rmse_m")
    slam = m.get("slam") or {}
    return {
        "status": m.get("status"),
        "map_rmse_cm": None if rmse is None or not math.isfinite(rmse) else round(100 * rmse, 2),
        "coverage": m.get("coverage"),
        "mean_update_ms": slam.get("mean_update_ms"),
        "max_update_ms": slam.get("max_update_ms"),
        "slam": _slam_figures(slam),
    }
