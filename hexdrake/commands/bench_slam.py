"""Benchmark the SLAM back end (hexdrake.slam) on a synthetic hour: laps of a loop corridor
(hexdrake.slam.synthetic) with a drifting odometry, every map update through MappingPipeline
(depth cloud, insert, closures, re-fusion, plus the Context's two state copies). Prints memory
and update time over the run, the trajectory error before and after, and compares side by side
in the same run the libraries (small_gicp registration, GTSAM iSAM2 pose graph) with our own
code on problems whose answer is known. With --json, one JSON line at the end.

With --replay RUN_DIR it replays instead a run's recorded mapping-stage inputs (`hexdrake explore
--record-mapper-inputs --out RUN_DIR`) through the back end, with --set overrides of the run's
scenario keys, and prints the replay's figures (map RMSE and coverage against the truth, the
corrected pose's ATE, update times, closures) beside the live run's: back-end settings compared
on the very same inputs (hexdrake.runs.slam_replay).
"""

import argparse
import copy
import json
import sys
import time

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=3600.0, help="simulated s (3600)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (0)")
    parser.add_argument("--pairs", type=int, default=20, help="registration pairs compared (20)")
    parser.add_argument("--laps", type=int, default=3, help="laps of the pose-graph comparison")
    parser.add_argument(
        "--replay", default=None, metavar="RUN_DIR",
        help="replay the mapper inputs recorded in RUN_DIR (explore --record-mapper-inputs) "
        "instead of the synthetic hour",
    )  # fmt: skip
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", dest="sets",
        help="with --replay: override a key of the run's scenario, e.g. "
        "localization.loop_closure.match_lever=false (repeatable)",
    )  # fmt: skip
    parser.add_argument("--json", action="store_true", help="print one JSON line at the end")


def _ate_cm(est: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((est[:, :2, 3] - truth[:, :2, 3]) ** 2, axis=1))) * 100)


def run_hour(duration_s: float, seed: int, progress=None) -> dict:
    from hexdrake.localization.params import LoopClosureParams
    from hexdrake.mapping import MapParams
    from hexdrake.slam.pipeline import MappingPipeline
    from hexdrake.slam.synthetic import X_BC, camera_cloud, loop_drive, loop_world

    world = loop_world(seed=seed)
    drive = loop_drive(duration_s, seed=seed)
    pipe = MappingPipeline(MapParams(sensor_range=3.0), X_BC, LoopClosureParams())
    st = pipe.initial_state()
    rng = np.random.default_rng(seed)
    _warm(pipe, world)
    corrected = np.empty_like(drive.odom)
    total_ms = []
    timeline = []
    wall0 = time.perf_counter()
    for k in range(len(drive.t)):
        cloud = camera_cloud(world, drive.truth[k], rng=rng)[::2]
        w0 = time.perf_counter()
        st = copy.deepcopy(st)  # the Context copies the state before the update ...
        pipe.update(st, float(drive.t[k]), drive.odom[k], cloud)
        st = copy.deepcopy(st)  # ... and the result back into the context
        total_ms.append((time.perf_counter() - w0) * 1e3)
        corrected[k] = st.correction() @ drive.odom[k]
        if k % 1500 == 0 or k == len(drive.t) - 1:
            timeline.append({
                "t_s": round(float(drive.t[k]), 1),
                "kept_megabytes": round(st.kept_bytes() / 1e6, 3),
                "graph_megabytes": round(st.graph_bytes() / 1e6, 3),
                "submaps": len(st.submaps),
                "mean_update_ms_last": round(float(np.mean(total_ms[-1500:])), 2),
            })  # fmt: skip
            if progress:
                progress(f"t = {drive.t[k]:.0f} s of {duration_s:.0f} s, "
                         f"{time.perf_counter() - wall0:.0f} s wall, "
                         f"kept {st.kept_bytes() / 1e6:.2f} MB")  # fmt: skip
    stats = pipe.stats(st)
    return {
        "duration_s": round(float(drive.t[-1]), 1),
        "path_m": round(drive.path_m, 1),
        "kept_megabytes": stats["kept_megabytes"],
        "graph_megabytes": stats["graph_megabytes"],
        "map_megabytes": stats["map_megabytes"],
        "max_update_ms": round(float(np.max(total_ms)), 2),
        "mean_update_ms": round(float(np.mean(total_ms)), 2),
        "closures_accepted": stats["closures_accepted"],
        "closures_rejected": stats["closures_rejected"],
        "submaps": stats["submaps"],
        "submaps_absorbed": stats["submaps_absorbed"],
        "submaps_trimmed": stats["submaps_trimmed"],
        "refusions": stats["refusions"],
        "ate_before_cm": round(_ate_cm(drive.odom, drive.truth), 2),
        "ate_after_cm": round(_ate_cm(corrected, drive.truth), 2),
        "timeline": timeline,
    }


def _warm(pipe, world) -> None:
    """Compile the numba kernels before timing (one-off compilation is not an update's cost)."""
    from hexdrake.slam.synthetic import camera_cloud

    st = pipe.initial_state()
    X = np.eye(4)
    X[:3, 3] = [1.0, 1.0, 0.25]
    pipe.update(st, 0.0, X, camera_cloud(world, X))
    pipe.update_ms.clear()


def compare_registration(pairs: int, seed: int) -> dict:
    """Ours and small_gicp on the same pairs: a scan from a true pose on the loop, placed with a
    known error (yaw up to 2 deg, 8 cm, 2 cm), registered on the world around it (a submap's
    4 cm voxels). error_cm: RMS distance of the registered scan's points from where they are."""
    from hexdrake.localization.params import LoopClosureParams
    from hexdrake.slam.registration import (
        apply_delta,
        icp_small_gicp,
        icp_yaw_xyz,
        voxel_downsample,
    )
    from hexdrake.slam.synthetic import X_BC, camera_cloud, loop_drive, loop_world

    rng = np.random.default_rng(seed + 1)
    world = loop_world(seed=seed)
    drive = loop_drive(240.0, seed=seed)
    p = LoopClosureParams()
    out = {"ours": {"ms": [], "error_cm": []}, "library": {"ms": [], "error_cm": []}}
    for k in rng.choice(len(drive.t), pairs, replace=False):
        X = drive.truth[k]
        cam = X @ X_BC
        cloud = camera_cloud(world, X, rng=rng)
        true_W = voxel_downsample(cloud @ cam[:3, :3].T + cam[:3, 3], p.icp_voxel)
        if len(true_W) > p.max_source_points:
            true_W = true_W[rng.choice(len(true_W), p.max_source_points, replace=False)]
        near = np.sum((world[:, :2] - cam[:2, 3]) ** 2, axis=1) < 3.5**2
        target = voxel_downsample(world[near], 0.04)
        err = np.r_[
            rng.uniform(-0.035, 0.035), rng.uniform(-0.08, 0.08, 2), rng.uniform(-0.02, 0.02)
        ]
        src = apply_delta(true_W, err, X[:2, 3])
        for name, fn in (("ours", icp_yaw_xyz), ("library", icp_small_gicp)):
            t0 = time.perf_counter()
            res = fn(src, target, X[:2, 3], p)
            out[name]["ms"].append((time.perf_counter() - t0) * 1e3)
            back = apply_delta(src, res.delta, X[:2, 3])
            out[name]["error_cm"].append(
                float(np.sqrt(np.mean(np.sum((back - true_W) ** 2, 1)))) * 100
            )
    return {
        name: {"ms": round(float(np.mean(v["ms"])), 2),
               "error_cm": round(float(np.mean(v["error_cm"])), 3),
               "error_cm_max": round(float(np.max(v["error_cm"])), 3)}
        for name, v in out.items()
    }  # fmt: skip


def compare_pose_graph(laps: int, seed: int) -> dict:
    """GTSAM's iSAM2 and ours on the same graph: nodes every 0.5 m of a drifting odometry over
    `laps` laps, and from the second lap on a closure per node to the first lap's node at the
    same place (the true relative pose, 1 cm / 0.2 deg noise); solved after every closure, as
    the pipeline does. error_cm: RMS position error of the corrected nodes against the truth."""
    from hexdrake.localization.params import LoopClosureParams
    from hexdrake.slam.pose_graph import GtsamPoseGraph, PoseGraph, correction_about
    from hexdrake.slam.synthetic import loop_drive

    lap_s = 2 * (8 + 4) / 0.1 + 4 * (np.pi / 2) / 0.3
    drive = loop_drive(laps * lap_s, seed=seed)
    rng = np.random.default_rng(seed + 2)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(drive.truth[:, :2, 3], axis=0), axis=1))]
    idx = [0]
    for k in range(1, len(s)):
        if s[k] - s[idx[-1]] >= 0.5:
            idx.append(k)
    idx = np.array(idx)
    first = idx[s[idx] < s[-1] / laps]
    p = LoopClosureParams()
    noise = np.array([np.deg2rad(0.2), 0.01, 0.01, 0.005])
    meas_noise = rng.normal(0.0, 1.0, (len(idx), 4)) * noise
    out = {}
    for name, cls in (("ours", PoseGraph), ("library", GtsamPoseGraph)):
        g = cls(p)
        ms = []
        for n, k in enumerate(idx):
            g.add_node(float(s[k]), drive.odom[k])
            if s[k] < s[-1] / laps + 1.0:
                continue
            d = np.linalg.norm(drive.truth[first, :2, 3] - drive.truth[k, :2, 3], axis=1)
            yaw_diff = np.abs(np.angle(np.exp(1j * (
                np.arctan2(drive.truth[first, 1, 0], drive.truth[first, 0, 0])
                - np.arctan2(drive.truth[k, 1, 0], drive.truth[k, 0, 0])))))  # fmt: skip
            d[yaw_diff > 0.3] = np.inf
            j = int(np.argmin(d))
            if d[j] > 0.3:
                continue
            o = int(np.flatnonzero(idx == first[j])[0])
            Xa = g.transform(n) @ drive.odom[k]
            Xo = g.transform(o) @ drive.odom[first[j]]
            D = Xo @ np.linalg.solve(drive.truth[first[j]], drive.truth[k]) @ np.linalg.inv(Xa)
            delta = correction_about(D, Xa[:2, 3]) + meas_noise[n]
            t0 = time.perf_counter()
            g.add_closure(n, o, drive.odom[k], delta, np.diag(noise**2))
            g.solve()
            ms.append((time.perf_counter() - t0) * 1e3)
        C = g.transforms()
        est = np.einsum("kij,kjl->kil", C, drive.odom[idx])
        out[name] = {"ms": round(float(np.mean(ms)), 2) if ms else 0.0,
                     "error_cm": round(_ate_cm(est, drive.truth[idx]), 3),
                     "closures": len(ms), "nodes": len(idx)}  # fmt: skip
    out["odometry_error_cm"] = round(_ate_cm(drive.odom[idx], drive.truth[idx]), 3)
    return out


def main(args: argparse.Namespace) -> int:
    def progress(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    if args.replay is not None:
        return _main_replay(args, progress)
    if args.sets:
        print("hexdrake bench slam: --set needs --replay RUN_DIR", file=sys.stderr)
        return 2
    if not args.duration > 0:
        print(
            f"hexdrake bench slam: --duration must be > 0 s, got {args.duration}", file=sys.stderr
        )
        return 2
    result = run_hour(args.duration, args.seed, progress)
    result["compare"] = {
        "registration": compare_registration(args.pairs, args.seed),
        "pose_graph": compare_pose_graph(args.laps, args.seed),
    }
    r = result
    print(f"synthetic loop: {r['duration_s']:.0f} s, {r['path_m']:.0f} m, {r['submaps']} submaps "
          f"({r['submaps_absorbed']} absorbed, {r['submaps_trimmed']} trimmed), {r['closures_accepted']} closures, "
          f"{r['refusions']} re-fusions")  # fmt: skip
    print(f"kept {r['kept_megabytes']:.2f} MB (pose graph {r['graph_megabytes']:.2f} MB); "
          f"update mean {r['mean_update_ms']:.1f} ms, max {r['max_update_ms']:.1f} ms; "
          f"ATE {r['ate_before_cm']:.1f} cm -> {r['ate_after_cm']:.1f} cm")  # fmt: skip
    print(f"{'t [s]':>8} {'kept MB':>8} {'graph MB':>9} {'submaps':>8} {'ms/update':>10}")
    for row in r["timeline"]:
        print(f"{row['t_s']:8.0f} {row['kept_megabytes']:8.2f} {row['graph_megabytes']:9.3f} "
              f"{row['submaps']:8d} {row['mean_update_ms_last']:10.1f}")  # fmt: skip
    for what, c in r["compare"].items():
        for name in ("library", "ours"):
            print(f"{what:>12} {name:>8}: {c[name]['ms']:7.2f} ms per call, "
                  f"error {c[name]['error_cm']:.2f} cm")  # fmt: skip
    if args.json:
        print(json.dumps(result))
    return 0


def _main_replay(args: argparse.Namespace, progress) -> int:
    from hexdrake.runs.batch import BatchError, parse_sets
    from hexdrake.runs.slam_replay import ReplayError, replay_run
    from hexdrake.scenarios import ScenarioError
    from hexdrake.slam.recording import RecordingError

    try:
        r = replay_run(args.replay, parse_sets(args.sets), progress)
    except (BatchError, ReplayError, RecordingError, ScenarioError) as e:
        print(f"hexdrake bench slam --replay: {e}", file=sys.stderr)
        return 2
    live = r["live"] or {}
    what = "interrupted after" if r["interrupted"] else "replayed"
    sets = ", ".join(f"{k}={v}" for k, v in r["overrides"].items()) or "none"
    print(f"{r['run']}: {what} {r['updates']} updates ({r['sim_time_s']:.0f} s of the run) "
          f"in {r['wall_time_s']:.0f} s; overrides: {sets}")  # fmt: skip
    rows = [
        ("map RMSE [cm]", r["map_rmse_cm"], live.get("map_rmse_cm")),
        ("coverage", r["coverage"], live.get("coverage")),
        # the replay's: the pipeline and the two state copies; the live run's add the cloud
        ("update mean [ms]", r["mean_update_ms"], live.get("mean_update_ms")),
        ("update max [ms]", r["max_update_ms"], live.get("max_update_ms")),
    ]
    ls = live.get("slam", {})
    rows += [(k, v, ls.get(k)) for k, v in r["slam"].items()]
    print(f"{'':>26} {'replay':>10} {'live run':>10}")
    for name, a, b in rows:
        print(f"{name:>26} {_fmt(a):>10} {_fmt(b):>10}")
    print(
        "(update times: the replay's are the pipeline and the state copies, the live run's "
        "also the cloud's preparation)"
    )
    print(f"position error [cm]: odometry ATE {r['ate_odometry_cm']:.2f}, corrected ATE "
          f"{r['ate_cm']:.2f}, final {r['final_error_cm']:.2f}, max {r['max_error_cm']:.2f}")  # fmt: skip
    if args.json:
        print(json.dumps(r))
    return 130 if r["interrupted"] else 0


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"
    return str(v)
