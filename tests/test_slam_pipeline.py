"""The mapping pipeline with its SLAM back end (hexdrake.slam.pipeline) on a hand-built room seen
by a simulated depth camera: drift taken out by closures, re-fusion spread over updates and
swapped in whole, bad scans skipped with a reason, copies independent, memory flat on laps."""

import copy

import numpy as np
import pytest
from test_slam_registration import room

from hexdrake.localization.params import LoopClosureParams
from hexdrake.mapping import MapParams
from hexdrake.slam.pipeline import MappingPipeline

pytestmark = pytest.mark.timeout(180)

# camera: optical axis along body +x, pitched 30 deg down, 0.35 m up
X_BC = np.eye(4)
X_BC[:3, :3] = [[0, -0.5, 0.866], [-1, 0, 0], [0, -0.866, -0.5]]
X_BC[:3, 3] = [0.08, 0, 0.1]
SCENE = room()


def _pose(x, y, yaw, z=0.25):
    c, s = np.cos(yaw), np.sin(yaw)
    X = np.eye(4)
    X[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    X[:3, 3] = [x, y, z]
    return X


def _scan(X_WB):
    X_WC = X_WB @ X_BC
    p_C = (SCENE - X_WC[:3, 3]) @ X_WC[:3, :3]
    z = p_C[:, 2]
    vis = (z > 0.2) & (z < 3.0) & (np.abs(p_C[:, 0]) < 0.8 * z) & (np.abs(p_C[:, 1]) < 0.6 * z)
    return p_C[vis]


def _out_and_back():
    """Out along y and back looking the same way (+x); the odometry drifts 5 cm in x per m."""
    ys = np.r_[np.arange(0.4, 2.2, 0.1), np.arange(2.2, 0.35, -0.1)]
    truth = [_pose(0.4, y, 0.0) for y in ys]
    path = np.r_[0, np.cumsum(np.abs(np.diff(ys)))]
    odom = []
    for X, s in zip(truth, path, strict=True):
        o = X.copy()
        o[0, 3] += 0.05 * s
        odom.append(o)
    return truth, odom, path


def _run(pipe, st, odom, t0=0.0):
    for k, X in enumerate(odom):
        pipe.update(st, t0 + float(k), X, _scan(X))


def test_closures_take_the_drift_out_of_a_return():
    truth, odom, path = _out_and_back()
    # the drift is 5 cm per metre, systematic: widen the gate's drift rate to match; the
    # closures alone (the scan matching that holds the drift on the way is the next test)
    lc = LoopClosureParams(min_age=2.0, attempt_period_s=0.0, submap_distance=1.0, drift_xy=0.06,
                           match=False)  # fmt: skip
    pipe = MappingPipeline(MapParams(resolution=0.05), X_BC, lc)
    st = pipe.initial_state()
    err = []
    for k, (X, T) in enumerate(zip(odom, truth, strict=True)):
        # the camera sees what the true pose sees; the pipeline is told the odometry
        pipe.update(st, float(k), X, _scan(T))
        err.append(np.linalg.norm((st.correction() @ X)[:2, 3] - T[:2, 3]))
    stats = pipe.stats(st)
    assert stats["closures_accepted"] >= 1 and stats["refusions"] >= 1, stats
    drift = 0.05 * path
    # a view counts as an earlier visit once it is min_age behind: the first closures come
    # at 2.3-2.7 m (search_radius 2 / 1 m), when the return sees again what the start saw
    back = path > 2.35
    # (the last metres see little that pins x: the error grows again, less than the drift)
    assert drift[-1] > 0.15 and err[-1] < 0.7 * drift[-1]
    assert np.mean(np.array(err)[back]) < 0.6 * drift[back].mean()
    early = path < 2.25  # before the first closure (2.3 m with search_radius 2, 2.7 with 1)
    assert np.allclose(np.array(err)[early], drift[early])
    # the box at (1.0-1.4, 1.8-2.1), 25 cm high, is where it stands in the re-fused map
    L = st.map.dense(0.0, 0.0, 3.0, 3.0)
    assert L.elevation[tuple(L.world_to_index([1.2, 1.95]))] == pytest.approx(0.25, abs=0.02)


@pytest.mark.timeout(300)
def test_register_z_false_leaves_the_height_to_the_odometry():
    """The odometry also climbs 3 cm per metre: the closures take part of it out (register_z,
    the default); with register_z false no registration touches the height, so the corrected
    pose's height is the odometry's to the bit while x is still corrected."""
    truth, odom, path = _out_and_back()
    for o, s in zip(odom, path, strict=True):
        o[2, 3] += 0.03 * s
    lc = dict(min_age=2.0, attempt_period_s=0.0, submap_distance=1.0, drift_xy=0.06,
              drift_z=0.04, match=False)  # fmt: skip
    out = {}
    for register_z in (True, False):
        pipe = MappingPipeline(MapParams(resolution=0.05), X_BC,
                               LoopClosureParams(register_z=register_z, **lc))  # fmt: skip
        st = pipe.initial_state()
        dz, dx = [], []
        for k, (X, T) in enumerate(zip(odom, truth, strict=True)):
            pipe.update(st, float(k), X, _scan(T))
            C = st.correction()
            dz.append(C[2, 3])
            dx.append(abs((C @ X)[0, 3] - T[0, 3]))
        assert pipe.stats(st)["closures_accepted"] >= 1
        out[register_z] = (np.array(dz), np.array(dx))
    back = path > 2.35
    z_err_on = np.abs(out[True][0][back] + 0.03 * path[back])  # corrected height error
    assert np.mean(z_err_on) < 0.8 * np.mean(0.03 * path[back])
    assert np.all(np.abs(out[False][0]) < 1e-5)  # the height is the odometry's (to 1e6 m^2 of
    # the graph's variance left on an unpinned direction)
    assert np.mean(out[False][1][back]) < 0.6 * np.mean(0.05 * path[back])  # x still corrected


def test_scan_matching_holds_the_drift_between_visits():
    """Out along y looking at the wall at +x, the odometry drifting 5 cm per metre in x: once
    the first submap is closed, each scan matched on it takes out the drift since, so before any
    revisit the error stops growing at about the first submap's own drift."""
    truth, odom, path = _out_and_back()
    out = path <= 1.8 + 1e-9  # the way out, before the first revisit
    errs = {}
    for match in (False, True):
        lc = LoopClosureParams(min_age=2.0, attempt_period_s=0.0, submap_distance=1.0,
                               drift_xy=0.06, match_drift_xy=0.06, match=match,
                               match_period_s=0.0)  # fmt: skip
        pipe = MappingPipeline(MapParams(resolution=0.05), X_BC, lc)
        st = pipe.initial_state()
        e = []
        for k, (X, T) in enumerate(zip(odom[: out.sum()], truth, strict=False)):
            pipe.update(st, float(k), X, _scan(T))
            e.append(np.linalg.norm((st.correction() @ X)[:2, 3] - T[:2, 3]))
        errs[match] = np.array(e)
        stats = pipe.stats(st)
        assert (stats["match_accepted"] >= 2) == match, stats
        assert stats["closures_accepted"] == 0  # no earlier visit on the way out
    drift = 0.05 * path[out]
    assert np.allclose(errs[False], drift)  # off: the odometry's drift, untouched
    first = path[out] <= 1.0 + 1e-9  # the first submap: nothing closed to match on yet
    assert np.allclose(errs[True][first], drift[first])
    # on: from then the error stays near the first submap's 5 cm while the drift reaches 9
    assert errs[True][~first].max() < 0.075 and drift[-1] > 0.085


def test_refusion_is_spread_over_updates_and_swapped_in_whole():
    truth, odom, _ = _out_and_back()
    lc = LoopClosureParams(min_age=2.0, attempt_period_s=0.0, submap_distance=1.0, drift_xy=0.06,
                           refuse_points_per_update=1)  # fmt: skip
    pipe = MappingPipeline(MapParams(resolution=0.05), X_BC, lc)
    st = pipe.initial_state()
    pending = []
    for k, (X, T) in enumerate(zip(odom, truth, strict=True)):
        before = None if not st.jobs else st.jobs[0].next
        pipe.update(st, float(k), X, _scan(T))
        pending.append(len(st.jobs))
        if before is not None and st.jobs:
            assert st.jobs[0].next <= before + 1  # one submap per update at this budget
    assert max(pending) >= 1
    assert pipe.stats(st)["refusions"] >= 1


def test_bad_scans_are_skipped_with_a_reason_and_change_nothing():
    lc = LoopClosureParams(attempt_period_s=0.0)
    pipe = MappingPipeline(MapParams(resolution=0.05), X_BC, lc)
    st = pipe.initial_state()
    X = _pose(0.4, 0.4, 0.0)
    pipe.update(st, 0.0, X, _scan(X))
    ref = copy.deepcopy(st)
    bad = np.full((4, 4), np.nan)
    pipe.update(st, 0.2, bad, _scan(X))
    assert st.counts["skipped:pose_not_finite"] == 1
    assert st.s == ref.s and len(st.graph) == len(ref.graph) and st.open.scans == ref.open.scans
    assert np.array_equal(
        st.map.dense_all().elevation, ref.map.dense_all().elevation, equal_nan=True
    )
    cloud = _scan(X).copy()
    cloud[::7] = np.nan
    cloud[1::7, 2] = np.inf
    pipe.update(st, 0.4, X, cloud)
    assert st.counts["skipped:non_finite_points"] == len(cloud[::7]) + len(cloud[1::7])
    pipe.update(st, 0.6, X, np.zeros((0, 3)))
    assert st.counts["skipped:empty_scan"] == 1
    assert np.all(np.isfinite(st.correction()))
    stats = pipe.stats(st)
    assert stats["skipped"] == {"pose_not_finite": 1, "non_finite_points": st.counts[
        "skipped:non_finite_points"], "empty_scan": 1}  # fmt: skip


def test_a_copy_of_the_state_is_independent():
    """The Drake Context copies the state around each update: a copy that goes on must leave
    the original exactly as it was (the map's storage is shared until one of them writes)."""
    pipe = MappingPipeline(MapParams(resolution=0.05), X_BC, LoopClosureParams(submap_distance=3.0))
    st = pipe.initial_state()
    X = _pose(0.4, 0.4, 0.0)
    pipe.update(st, 0.0, X, _scan(X))
    before = st.map.dense(0.0, 0.0, 3.0, 3.0)
    n_voxels = len(st.open)
    twin = copy.deepcopy(st)
    X2 = _pose(1.5, 1.5, 1.2)
    pipe.update(twin, 1.0, X2, _scan(X2))
    after = st.map.dense(0.0, 0.0, 3.0, 3.0)
    for name in ("elevation", "variance", "cell_class"):
        assert np.array_equal(getattr(before, name), getattr(after, name), equal_nan=True)
    assert len(st.open) == n_voxels and len(twin.open) > n_voxels
    assert twin.map.tile_count >= st.map.tile_count
    # and the original can go on by itself too
    pipe.update(st, 1.0, X2, _scan(X2))
    assert np.array_equal(
        st.map.dense(0.0, 0.0, 3.0, 3.0).elevation,
        twin.map.dense(0.0, 0.0, 3.0, 3.0).elevation,
        equal_nan=True,
    )


def _laps(n_laps, drift_x_per_m=0.0):
    """n_laps of a 6 m square loop in the room, facing along it; the odometry drifts in x by
    drift_x_per_m per metre of path."""
    corners = np.array([[0.7, 0.7], [2.2, 0.7], [2.2, 2.2], [0.7, 2.2]])
    truth = []
    for _lap in range(n_laps):
        for c in range(4):
            a, b = corners[c], corners[(c + 1) % 4]
            yaw = np.arctan2(*(b - a)[::-1])
            for f in np.arange(0.0, 1.0, 0.1):
                truth.append(_pose(*(a + f * (b - a)), yaw))
    s = np.r_[0.0, np.cumsum([np.linalg.norm(b[:2, 3] - a[:2, 3])
                              for a, b in zip(truth[:-1], truth[1:], strict=True)])]  # fmt: skip
    odom = [T.copy() for T in truth]
    for o, si in zip(odom, s, strict=True):
        o[0, 3] += drift_x_per_m * si
    return truth, odom, len(truth) // n_laps


def test_memory_stays_flat_over_laps_of_a_known_loop():
    """Eight laps of a 6 m loop in the room: revisits merge into the submaps of the same places,
    so their number stops growing after the first lap and their memory once they cover the
    room; the pose graph reuses the first laps' nodes (no node, no closure after lap 2)."""
    lc = LoopClosureParams(submap_distance=1.5, attempt_period_s=0.0)
    pipe = MappingPipeline(MapParams(resolution=0.05), X_BC, lc)
    st = pipe.initial_state()
    truth, poses, per_lap = _laps(8)
    count, sub, graph, nodes = [], [], [], []
    for k, X in enumerate(poses):
        pipe.update(st, 0.5 * k, X, _scan(X))
        if (k + 1) % per_lap == 0:
            count.append(len(st.submaps))
            sub.append(sum(sm.nbytes() for sm in st.submaps.values()))
            graph.append(st.graph_bytes())
            nodes.append((len(st.graph), len(st.graph.closures)))
    stats = pipe.stats(st)
    assert stats["submaps_absorbed"] >= 10, stats
    assert count[-1] == count[-4] <= 2 * count[0], count  # flat once the room is known
    assert sub[-1] <= 1.1 * sub[-3], sub
    assert len(st.graph.closures) <= len(st.graph)  # one closure per node at most
    assert nodes[-1] == nodes[1] and graph[-1] == graph[1], (nodes, graph)
    # a node is due every 0.5 m (12 a lap): from the first closure in lap 2 on, all are reused
    assert stats["nodes_reused"] >= 5 * 12 and stats["tracking"] is True, stats


@pytest.mark.parametrize("reuse", [True, False])
def test_revisits_with_drift_reuse_the_nodes_and_hold_the_pose(reuse):
    """The same laps with the odometry drifting 2 cm per metre (four times the matching's drift
    model): reusing the nodes, the graph stops growing after the third lap (12, 23, 30, then 30:
    the first laps' closures are added before the pose moves onto their nodes) and the corrected
    pose stays within 12 cm of the truth (6 cm on average; measured 9.6 / 5.0) on every later
    lap, as it does without reuse (9.3 / 5.1 cm, with a node and a closure per 0.5 m: the graph
    grows by a dozen nodes a lap). The odometry alone is 60 cm off by the end."""
    lc = LoopClosureParams(submap_distance=1.5, attempt_period_s=0.0, reuse_nodes=reuse)
    pipe = MappingPipeline(MapParams(resolution=0.05), X_BC, lc)
    st = pipe.initial_state()
    truth, odom, per_lap = _laps(6, 0.02)
    nodes, err = [], []
    for k, (X, T) in enumerate(zip(odom, truth, strict=True)):
        pipe.update(st, 0.5 * k, X, _scan(T))
        if k >= 2 * per_lap:
            err.append(np.linalg.norm((st.correction() @ X)[:2, 3] - T[:2, 3]))
        if (k + 1) % per_lap == 0:
            nodes.append(len(st.graph))
    assert odom[-1][0, 3] - truth[-1][0, 3] > 0.6  # the drift the back end takes out
    assert max(err) < 0.12 and np.mean(err) < 0.06, (max(err), np.mean(err))
    if reuse:
        assert nodes[-1] == nodes[2] <= 3 * nodes[0], nodes
    else:
        assert nodes[-1] - nodes[1] >= 4 * 10, nodes


def _blocks_drive(match_z: bool):
    """The true poses along 6 m of a blocks floor (1-6 cm blocks on half of it, the thesis's Fig.
    30b), depth clouds ray-cast from them (occlusion included: the ground behind a block is
    hidden from afar): the pipeline with the scan matching on, and the map scored against the
    floor's true highest point per cell."""
    from hexdrake.evaluation.exploration import _overlap, truth_grid
    from hexdrake.terrain.config import TerrainConfig
    from hexdrake.terrain.generators import make_terrain
    from hexdrake.terrain.raycast import cast_rays

    hf = make_terrain(TerrainConfig(kind="blocks", size=[8.0, 3.0], resolution=0.025, seed=3))
    u, v = np.meshgrid((np.arange(96) - 47.5) / 50.0, (np.arange(64) - 31.5) / 50.0)
    rays_C = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1)
    rays_C /= np.linalg.norm(rays_C, axis=1, keepdims=True)
    pipe = MappingPipeline(MapParams(resolution=0.075), X_BC, LoopClosureParams(match_z=match_z))
    st = pipe.initial_state()
    for k, x in enumerate(np.arange(0.5, 6.5, 0.02)):  # 0.1 m/s, a scan at 5 Hz
        X_WB = _pose(x, 1.5, 0.0, 0.3)
        X_WC = X_WB @ X_BC
        d = rays_C @ X_WC[:3, :3].T
        r = cast_rays(hf, np.repeat(X_WC[None, :3, 3], len(d), 0), d, 3.0)
        ok = np.isfinite(r)
        pipe.update(st, 0.2 * k, X_WB, rays_C[ok] * r[ok, None])
    truth = truth_grid(hf, 0.075, 0.08)
    layers = st.map.dense_all()
    sa, sb = _overlap(layers, truth)
    known = np.isfinite(layers.elevation[sa])
    return pipe.stats(st), st.correction(), (layers.elevation[sa] - truth.heights[sb])[known]


@pytest.mark.timeout(120)
def test_the_matching_does_not_lift_the_map_on_ground_seen_from_afar():
    """With the true poses, nothing is to be corrected. The scan matching registers each scan
    on submaps built from farther back, which saw less of the ground behind each block: their
    voxel means sit higher, and a fit that uses the height lifts the pose a little each time
    (match_z true: the map's mean error rises above 0.5 mm over these 6 m; replayed on the
    corridor with the true poses, 2 cm over 25 m). By default the height is not taken from
    the recent submaps: the correction's height stays 0 and the map keeps the truth's level."""
    stats, C, err = _blocks_drive(match_z=False)
    assert stats["match_accepted"] >= 10, stats
    assert C[2, 3] == 0.0
    assert abs(err.mean()) < 0.0005 and np.sqrt(np.mean(err**2)) < 0.006, (err.mean(), err.std())
    stats_z, C_z, err_z = _blocks_drive(match_z=True)
    assert stats_z["match_accepted"] >= 10, stats_z
    assert C_z[2, 3] > 0.001 and err_z.mean() > 0.0005, (C_z[2, 3], err_z.mean())


def _boxed_corridor():
    """A straight corridor 2 m wide and 8 m long between 0.8 m walls, with 0.3 m boxes against
    its walls every 1.2 m, alternately left and right: what pins a scan along its axis."""
    from hexdrake.terrain.config import TerrainConfig
    from hexdrake.terrain.generators import make_terrain

    cfg = TerrainConfig(kind="corridor", size=[12.0, 4.0], resolution=0.025, seed=0)
    cfg.corridor.width, cfg.corridor.pitch = 2.0, 3.0
    hf = make_terrain(cfg)
    for k, x in enumerate(np.arange(2.2, 10.0, 1.2)):
        i = int(x / 0.025)
        j = slice(40, 52) if k % 2 else slice(108, 120)  # against y = 1 or y = 3
        hf.heights[i : i + 12, j] = 0.3
    return hf


def _drifting_drive(lc: LoopClosureParams, scale: float, rate: float):
    """Along the boxed corridor at 0.1 m/s, depth clouds ray-cast from the true poses (2.5 m
    range, as the corridor scenario's), the odometry drifting as our T265 model does: its
    displacement `scale` too long and its heading turning `rate` rad per metre of path. Returns
    the pipeline's stats and the corrected pose's final position and heading errors."""
    from hexdrake.terrain.raycast import cast_rays

    hf = _boxed_corridor()
    u, v = np.meshgrid((np.arange(96) - 47.5) / 50.0, (np.arange(64) - 31.5) / 50.0)
    rays_C = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1)
    rays_C /= np.linalg.norm(rays_C, axis=1, keepdims=True)
    pipe = MappingPipeline(MapParams(resolution=0.075), X_BC, lc)
    st = pipe.initial_state()
    xs = np.arange(1.8, 9.0, 0.02)
    p_odom, s = np.array([xs[0], 2.0]), 0.0
    for k, x in enumerate(xs):
        if k:
            s += 0.02
            p_odom = p_odom + (1.0 + scale) * 0.02 * np.array([np.cos(rate * s), np.sin(rate * s)])
        X_WB = _pose(x, 2.0, 0.0, 0.3)
        X_odom = _pose(p_odom[0], p_odom[1], rate * s, 0.3)
        X_WC = X_WB @ X_BC
        d = rays_C @ X_WC[:3, :3].T
        r = cast_rays(hf, np.repeat(X_WC[None, :3, 3], len(d), 0), d, 2.5)
        ok = np.isfinite(r)
        pipe.update(st, 0.2 * k, X_odom, rays_C[ok] * r[ok, None])
    X = st.correction() @ X_odom
    pos = float(np.linalg.norm(X[:2, 3] - X_WB[:2, 3]))
    yaw = float(np.arctan2(X[1, 0], X[0, 0]))
    return pipe.stats(st), pos, yaw


@pytest.mark.timeout(300)
def test_the_matching_learns_the_odometrys_scale_and_heading_drift():
    """Our T265 model's odometry is too long by a scale error and turns by a heading drift per
    metre, both drawn once a run. A matching on the last metres' submaps measures the drift since
    that content was made (its lever, match_lever), so with the scale and the rate estimated over
    it the filter learns both within 7 m of boxes (each between 0.3 and 1.5 times the truth) and
    ends nearer the truth than the filter that learns the rate over the path since its last
    update and no scale (before match_lever): together at most 70 % of its final error, and
    each case within 11 cm (the odometry alone ends 13-19 cm off)."""
    cases = [(0.02, 0.005), (-0.015, -0.003), (0.009, -0.003)]
    new, old = [], []
    for scale, rate in cases:
        stats, pos, _ = _drifting_drive(LoopClosureParams(), scale, rate)
        assert stats["match_accepted"] >= 15, stats
        est = stats["scale_error_percent"] / 100.0
        assert 0.3 * abs(scale) <= est * np.sign(scale) <= 1.5 * abs(scale), (scale, est)
        drift = stats["heading_drift_mrad_per_m"] / 1e3
        assert 0.3 * abs(rate) <= drift * np.sign(rate) <= 1.5 * abs(rate), (rate, drift)
        new.append(pos)
        stats_old, pos_old, _ = _drifting_drive(
            LoopClosureParams(match_lever=False, match_scale_sigma=0.0), scale, rate
        )
        assert stats_old["scale_error_percent"] == 0.0
        old.append(pos_old)
    assert sum(new) < 0.7 * sum(old), (new, old)
    assert max(new) < 0.11, new  # the odometry alone ends 13-19 cm off


def test_a_map_clear_keeps_what_the_matching_learnt_of_the_odometry():
    """The operator's "clear map" starts a new map, not a new odometry: the heading drift rate
    and the scale error learnt (and their covariance) carry over, the pose's own error starts at
    zero where the robot stands, and the corrected pose does not jump."""
    pipe = MappingPipeline(MapParams(resolution=0.075), X_BC, LoopClosureParams())
    st = pipe.initial_state()
    st.heading_rate, st.scale, st.match_updates = 0.004, -0.012, 7
    A = np.arange(36.0).reshape(6, 6) / 36.0
    st.local_P = A @ A.T + np.eye(6) * 1e-3
    st.local = _pose(0.05, -0.02, 0.01, 0.0)
    new = pipe.cleared(st)
    assert new.heading_rate == 0.004 and new.scale == -0.012 and new.match_updates == 7
    assert np.array_equal(new.local_P[4:, 4:], st.local_P[4:, 4:])
    assert not new.local_P[:4].any() and not new.local_P[:, :4].any()
    assert np.allclose(new.correction(), st.correction())
    assert len(new.submaps) == 0 and new.map is not st.map
    # a state that never matched keeps its priors
    fresh = pipe.cleared(pipe.initial_state())
    assert fresh.match_updates == 0 and np.allclose(
        np.diag(pipe._P(fresh))[4:],
        [LoopClosureParams().match_rate_sigma ** 2, LoopClosureParams().match_scale_sigma ** 2],
    )


def test_the_yaw_lever_is_the_paths_own():
    """The position error a heading-rate error makes on the way (the matching's lever, A[1:3, 0])
    summed along the trail: for a straight path the displacement turned by 90 deg times half
    the path; for a quarter circle what turning each step of the true path by the rate error
    times its path length gives (brute force)."""
    from hexdrake.slam.pipeline import _yaw_lever

    trail = np.array([[s, 1.0 + s, 2.0] for s in np.arange(0.0, 3.01, 0.1)])
    assert np.allclose(_yaw_lever(trail, 0.5, [1.5, 2.0], 2.5, [3.5, 2.0]), [0.0, 2.0])
    R = 2.0
    th = np.linspace(0.0, np.pi / 2, 2001)
    s = R * th
    xy = np.c_[R * np.sin(th), R - R * np.cos(th)]
    dr = 1e-6
    step = np.diff(xy, axis=0)
    ang = dr * 0.5 * (s[:-1] + s[1:])
    turned = np.c_[
        np.cos(ang) * step[:, 0] - np.sin(ang) * step[:, 1],
        np.sin(ang) * step[:, 0] + np.cos(ang) * step[:, 1],
    ]
    brute = (turned.sum(0) - step.sum(0)) / dr  # (-R^2, R^2 (pi/2 - 1)) in closed form
    assert np.allclose(brute, [-(R**2), R**2 * (np.pi / 2 - 1)], atol=1e-3)
    got = _yaw_lever(np.c_[s, xy][::10], 0.0, xy[0], s[-1], xy[-1])  # a trail every 0.1 rad
    assert np.allclose(got, brute, atol=2e-3)
    # the straight-line formula would be off by more than half a metre per unit rate here
    d = xy[-1] - xy[0]
    assert np.linalg.norm(np.array([-d[1], d[0]]) * s[-1] / 2 - brute) > 0.5


def test_a_gate_probability_outside_0_1_is_refused():
    """chi2.ppf(p) is NaN for p > 1 and inf at 1: the gate would accept every registration."""
    for bad in (0.0, 1.0, 2.0, float("nan")):
        with pytest.raises(ValueError, match="gate_probability"):
            MappingPipeline(MapParams(), X_BC, LoopClosureParams(gate_probability=bad))
    MappingPipeline(MapParams(), X_BC, LoopClosureParams(gate_probability=0.95))
