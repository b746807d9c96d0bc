"""The mine terrain and scenarios (issue 12): the generator's drifts, rails, rubble and roof, and
the tracked robot exploring the small mine (kinematic) with the true pose and with its LIDAR
odometry."""

import numpy as np
import pytest

from hexdrake.scenarios import load_scenario
from hexdrake.terrain.generators import make_terrain


@pytest.mark.timeout(60)
def test_the_mine_has_drifts_rails_and_a_roof_two_to_three_metres_above_its_floor():
    s = load_scenario("mine-small")
    hf = make_terrain(s.terrain, s.base_dir)
    p = s.terrain.mine
    floor = np.isfinite(hf.ceiling)
    assert 0.4 < floor.mean() < 0.8  # drifts and crosscuts through the rock
    # the roof over the floor's smooth base: 2-3 m; rubble (<= 0.6 m) and rails lie under it
    x = (np.arange(hf.heights.shape[0]) + 0.5) * hf.resolution
    base_max = p.floor_slope * x[:, None] + 4 * p.roughness + p.quantum
    clearance = (hf.ceiling - hf.heights)[floor]
    assert clearance.min() >= p.roof[0] - max(p.rubble_height) - 4 * p.roughness - 0.01
    assert clearance.max() <= p.roof[1] + 4 * p.roughness + p.rail_height + 0.01
    assert np.all(hf.heights[~floor] > np.nanmax(hf.ceiling))  # rock above every roof
    assert np.all(hf.heights[floor] < np.broadcast_to(base_max, hf.heights.shape)[floor] + 0.61)
    # two rails along the main drift, rail_gauge apart, rail_height above the floor beside them
    j_main = int(6.0 / hf.resolution)
    i = int(7.0 / hf.resolution)
    col = hf.heights[i, j_main - 10 : j_main + 10]
    rails = np.flatnonzero(col > np.median(col) + 0.03)
    assert len(rails) >= 2
    gap = (rails.max() - rails.min()) * hf.resolution
    assert gap == pytest.approx(p.rail_gauge, abs=2 * hf.resolution)
    # the start hint stands on the floor, in the main drift
    x0, y0, _ = hf.start_hint
    assert floor[int(x0 / hf.resolution), int(y0 / hf.resolution)]


@pytest.mark.timeout(60)
def test_rubble_piles_are_cones_at_their_angle_of_repose_and_plainly_untraversable():
    # issue 12: paraboloid mounds of 0.25 m over 1 m passed the tracked robot's rules (steps of
    # 7 cm per 15 cm cell, 3 x 3 planes under 30 deg) while their feet stood at 45 deg; the map's
    # noise on the flanks then boxed the robot in on top of one. Piles of broken rock stand at
    # 40-45 deg (rubble_slope_deg): none of their cells higher than g_max can be reached.
    from hexdrake.evaluation.exploration import reachable_cells, truth_grid
    from hexdrake.mapping.traversability import slope_rule

    s = load_scenario("mine-small")
    mp, m = s.terrain.mine, s.mapping
    mp.roughness, mp.rails, mp.rubble_per_m2 = 0.0, False, 0.1  # the floor is its grade alone
    hf = make_terrain(s.terrain, s.base_dir)
    res = hf.resolution
    x = (np.arange(hf.heights.shape[0]) + 0.5) * res
    base = np.round(mp.floor_slope * x / mp.quantum)[:, None] * mp.quantum
    rise = np.where(np.isfinite(hf.ceiling), hf.heights - base, 0.0)
    pile = rise > 0.03
    gy, gx = np.gradient(hf.heights, res)
    flank = np.degrees(np.arctan(np.hypot(gx, gy)))
    inner = pile & (rise > 0.06)
    for axis in (0, 1):
        for shift in (1, -1):
            inner &= np.roll(pile, shift, axis)
    assert inner.sum() > 500  # several piles
    lo, mid, hi = np.percentile(flank[inner], [5, 50, 95])
    assert 36.0 < lo and 40.0 <= mid <= 45.0 and hi < 47.0, (lo, mid, hi)
    assert 0.5 < rise.max() <= max(mp.rubble_height) + 1e-9
    t = truth_grid(hf, m.resolution, m.max_step, rule=slope_rule(m), min_clearance=m.min_clearance)
    cx = t.origin[0] + (np.arange(t.heights.shape[0]) + 1) * m.resolution
    high = (t.heights < 1.0) & (
        t.heights - (mp.floor_slope * cx[:, None] + mp.quantum) > m.max_step
    )
    assert high.sum() > 50
    reach = reachable_cells(t, s.robot.start[:2], m.robot_radius)
    assert reach.sum() * m.resolution**2 > 40.0 and not np.any(reach & high)
    with pytest.raises(ValueError, match="rubble_slope_deg"):
        mp.rubble_slope_deg = [40.0, 95.0]
        make_terrain(s.terrain)


@pytest.mark.timeout(60)
def test_the_built_in_mines_and_the_basement_are_tracked_scenarios_of_the_stated_size():
    for name, size in (("mine", (60, 40)), ("mine-small", (15, 12)), ("basement", None)):
        s = load_scenario(name)
        assert s.robot.platform == "tracked" and s.localization.source == "lidar"
        if size:
            assert s.terrain.size[0] >= size[0] and s.terrain.size[1] >= size[1]
            assert s.mapping.resolution == pytest.approx(0.15)
    b = load_scenario("basement")
    assert b.mapping.sensor_range == pytest.approx(3.0)
    assert b.terrain.corridor.min_passage == pytest.approx(0.85)
    with pytest.raises(ValueError, match="too small for a mine"):
        s = load_scenario("mine-small")
        s.terrain.size = [3.0, 2.0]
        make_terrain(s.terrain)


def _explore(source: str, time_limit: float | None = None):
    from hexdrake.diagrams.exploration import build_exploration_diagram
    from hexdrake.localization.metrics import MetricsParams, evaluate
    from hexdrake.localization.trajectory import Trajectory
    from hexdrake.runs.exploration import ExplorationRun

    s = load_scenario("mine-small")
    if time_limit:
        s.time_limit_s = time_limit
    exp = build_exploration_diagram(s, source=source)
    result = ExplorationRun(exp).run()
    ate = evaluate(Trajectory(*result.true_trajectory), Trajectory(*result.est_trajectory),
                   MetricsParams(align="none", rpe_delta_t=1.0))  # fmt: skip
    return exp, result.metrics, ate


@pytest.mark.timeout(300)
def test_the_tracked_robot_explores_the_small_mine_under_its_roof():
    exp, m, _ = _explore("truth")
    print({k: m[k] for k in ("status", "coverage", "map_rmse_m", "exploration_time_s")})
    assert m["status"] == "complete" and m["coverage"] >= 0.95
    assert m["falls"] == 0 and m["untraversable_entries"] == 0
    assert m["map_rmse_m"] <= 0.05
    assert exp.station.parts.lidar._ceiling is not None  # the LIDAR casts against the roof


@pytest.mark.timeout(300)
def test_lidar_odometry_holds_the_pose_in_the_small_mine():
    _, m, ate = _explore("lidar", time_limit=90.0)
    print(f"mine-small, 90 s: ATE {ate['ate_t_rmse']:.4f} m, RPE(1 s) {ate['rpe_t_mean']:.4f} m, "
          f"coverage {m['coverage']:.3f}, travelled {m['traversed_distance_m']:.1f} m")  # fmt: skip
    assert m["traversed_distance_m"] > 6.0
    assert ate["ate_t_rmse"] < 0.05 and ate["track_lost"] == 0
    assert m["untraversable_entries"] == 0 and m["falls"] == 0
