"""A team exploring (issue 14), end to end at the kinematic fidelity: two robots reach
`complete` with the same merged map; a link cut leaves each robot exploring alone and the maps
merge again when it returns; two robots meeting head on in a corridor pass without contact; the
explorer holds for a teammate in its way (through its ports); `explore --robots` and `bench
multi` on the command line."""

import json

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from hexdrake.diagrams.team import build_team_diagram
from hexdrake.evaluation.exploration import ground_cells
from hexdrake.mapping.layers import CellClass, DenseLayers, MapSnapshot
from hexdrake.runs.exploration import RunOptions
from hexdrake.runs.team import TeamRun
from hexdrake.scenarios import load_scenario, load_scenario_text


def _tiny(source="truth"):
    s = load_scenario("tiny")
    s.localization.source = source
    return s


@pytest.mark.timeout(400)
def test_two_robots_complete_with_the_same_merged_map():
    td = build_team_diagram(_tiny(), 2, fidelity="kinematic")
    run = TeamRun(td, RunOptions(catch_signals=False))
    res = run.run()
    m = res.metrics
    assert m["status"] == "complete"
    assert m["team"]["contacts"] == 0 and m["team"]["falls"] == 0
    assert m["team"]["messages_lost"] == 0 and m["team"]["messages_dropped_cap"] == 0
    a, b = (res.layers[n] for n in run.names)
    known_a, known_b = (run.known_on_truth(x) for x in (a, b))
    assert (known_a ^ known_b).sum() <= 0.01 * (known_a | known_b).sum()
    # heights agree on the ground (a wall's face has no single height: each robot keeps its
    # own view of it): within the 5 mm quantum but for sensor noise
    ground = np.zeros(a.shape, dtype=bool)
    from hexdrake.evaluation.exploration import _overlap

    sa, sb = _overlap(a, run.truth)
    ground[sa] = ground_cells(run.truth, run.reachable)[sb]
    both = np.isfinite(a.elevation) & np.isfinite(b.elevation) & ground
    d = np.abs(a.elevation - b.elevation)[both]
    assert both.sum() > 500
    assert np.mean(d <= 0.005) >= 0.99 and d.max() <= 0.015
    # each robot mapped cells the other did not see itself: the merge gave them to it
    # (but under a's own footprint, mask_radius_m about where it stands: its teammate's view
    # of that is its body)
    own = [run.own_on_truth(n) & run.reachable for n in run.names]
    only_b = own[1] & ~own[0] & run.known_on_truth(b)
    p_a = td.diagram.GetOutputPort(f"{run.names[0]}/pose_estimate").Eval(run.context).translation()
    t = run.truth
    ci = (np.arange(t.heights.shape[0]) + 0.5) * t.resolution + t.origin[0]
    cj = (np.arange(t.heights.shape[1]) + 0.5) * t.resolution + t.origin[1]
    under_a = np.hypot(*np.meshgrid(ci - p_a[0], cj - p_a[1], indexing="ij")) <= (
        td.scenario.multi.mask_radius_m + t.resolution
    )
    only_b &= ~under_a
    assert only_b.sum() > 20 and known_a[only_b].mean() >= 0.99


@pytest.mark.timeout(400)
def test_a_cut_link_leaves_each_robot_alone_and_the_maps_merge_when_it_returns():
    s = _tiny()
    s.multi.link.down = [0.0, 14.0]
    td = build_team_diagram(s, 2, fidelity="kinematic")
    run = TeamRun(td, RunOptions(catch_signals=False))
    sim, ctx = run.simulator, run.context
    sim.Initialize()
    sim.AdvanceTo(13.5)
    mapper = td.robots[0].stages.mapper
    assert mapper.merge_state(mapper.GetMyContextFromRoot(ctx)).cells == 0  # nothing merged
    stats = td.diagram.GetOutputPort("link_stats").Eval(ctx)
    assert stats["total"]["delivered"] == 0 and stats["total"]["lost_down"] > 0
    # robot explored on its own meanwhile
    comms = td.robots[0].comms
    mates = comms.GetOutputPort("teammates").Eval(comms.GetMyContextFromRoot(ctx))
    assert len(mates) == 0  # it hears no teammate
    sim.AdvanceTo(30.0)
    assert mapper.merge_state(mapper.GetMyContextFromRoot(ctx)).cells > 20
    a = run.known_on_truth(run.layers("robot"))
    # what robot2 mapped itself (and kept) reached robot again
    b_own = run.own_on_truth("robot2") & run.known_on_truth(run.layers("robot2")) & run.reachable
    assert b_own.sum() > 100 and a[b_own].mean() >= 0.98


def _corridor_scenario(tmp_path):
    """A straight corridor 2 m wide (the narrowest whose frontier clusters the map keeps,
    docs/exploration.md) and 6 m long inside 0.3 m walls; two robots 2 m apart face each
    other in it."""
    res = 0.025
    h = np.zeros((int(6.6 / res), int(2.6 / res)))
    w = round(0.3 / res)
    h[:, :w] = h[:, -w:] = h[:w, :] = h[-w:, :] = 0.5
    np.save(tmp_path / "corridor.npy", h)
    text = f"""
name: head-on
terrain:
  heightfield: {tmp_path / "corridor.npy"}
  resolution: {res}
  border_wall: 0.0
robots:
  - {{name: east, start: [2.3, 1.3, 0.0]}}
  - {{name: west, start: [4.3, 1.3, 3.14159]}}
multi:
  coordination: none
mapping:
  resolution: 0.075
  max_step: 0.08
  sensor_range: 2.5
localization:
  source: truth
time_limit_s: 300
"""
    return load_scenario_text(text, base_dir=str(tmp_path))


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_two_robots_meeting_head_on_in_a_corridor_give_way_and_pass(tmp_path):
    """The corridor explored, each robot is sent to the other's end: head on. west (listed
    second) steps aside and holds, east passes, then west goes on; no contact."""
    from hexdrake.planning.exploration import OperatorRequest

    td = build_team_diagram(_corridor_scenario(tmp_path), None, fidelity="kinematic")
    run = TeamRun(td, RunOptions(catch_signals=False))
    sim, ctx, d = run.simulator, run.context, td.diagram
    sim.Initialize()
    for n in td.names:
        d.GetInputPort(f"{n}/operator_command").FixValue(ctx, ())
    t = 0.0
    while t < 60.0 and not all(d.GetOutputPort(f"{n}/done").Eval(ctx)[0] for n in td.names):
        t += 5.0
        sim.AdvanceTo(t)
    assert run.team_coverage() >= 0.9
    goals = {"east": (5.8, 1.3), "west": (0.8, 1.3)}
    for n, g in goals.items():
        d.GetInputPort(f"{n}/operator_command").FixValue(
            ctx, (OperatorRequest(1, "goal", g, True),)
        )
    status = {}
    while t < 250.0:
        t += 5.0
        sim.AdvanceTo(t)
        status = {n: d.GetOutputPort(f"{n}/exploration_status").Eval(ctx) for n in td.names}
        if all(s["operator_result"] != "following" for s in status.values()):
            break
    assert {n: s["operator_result"] for n, s in status.items()} == {"east": "reached",
                                                                   "west": "reached"}  # fmt: skip
    assert run.contacts == 0 and run.min_separation >= 2 * td.scenario.multi.footprint_radius_m
    assert status["west"]["holds"] > 0  # west gave way (the Context's count)
    p = {n: d.GetOutputPort(f"{n}/X_WB_true").Eval(ctx).translation()[0] for n in td.names}
    assert p["east"] > 5.5 and p["west"] < 1.1  # they passed each other


def _open_snapshot():
    shape = (80, 40)
    cls = np.full(shape, CellClass.TRAVERSABLE, dtype=np.uint8)
    cls[70:, :] = CellClass.FRONTIER
    cls[72:, :] = CellClass.UNKNOWN
    elev = np.where(cls == CellClass.UNKNOWN, np.nan, 0.0)
    var = np.where(cls == CellClass.UNKNOWN, np.inf, 1e-4)
    L = DenseLayers(elev, var, cls, np.zeros(shape), np.zeros(2), 0.075)
    return MapSnapshot(L, np.array([[5.3, 1.5]]), 0.0)


def _explorer_at(snapshot, xy, teammates=(), multi=None):
    """A TeamExplorationSystem on a fixed map at xy: (system, context, simulator)."""
    from hexdrake.planning.params import PlannerParams
    from hexdrake.systems.team_exploration_system import TeamExplorationSystem

    ex = TeamExplorationSystem(PlannerParams(), multi=multi)
    ctx = ex.CreateDefaultContext()
    for name, v in (("map", snapshot), ("pose_estimate", RigidTransform([xy[0], xy[1], 0.0])),
                    ("teammates", np.asarray(teammates, float).reshape(-1, 4)), ("claims", np.zeros((0, 2))),
                    ("higher", np.zeros((0, 3)))):  # fmt: skip
        ex.GetInputPort(name).FixValue(ctx, v)
    return ex, ctx, Simulator(ex, ctx)


@pytest.mark.timeout(120)
def test_the_explorer_keeps_clear_of_a_moving_teammate_in_its_way():
    ex, ctx, sim = _explorer_at(_open_snapshot(), (1.0, 1.5))
    sim.AdvanceTo(0.1)  # no teammate: a path to the frontier
    path = ex.GetOutputPort("path").Eval(ctx)
    assert len(path) >= 2 and np.linalg.norm(path[-1] - [5.3, 1.5]) < 0.1
    # a teammate of higher priority (going somewhere) 0.8 m ahead on that path: the robot
    # steps aside (across the line to the teammate, 0.3-0.9 m) or holds
    ex.GetInputPort("higher").FixValue(ctx, np.array([[1.8, 1.5, 0.1]]))
    ex.GetInputPort("teammates").FixValue(ctx, np.array([[1.8, 1.5, 0.1, 1.0]]))
    sim.AdvanceTo(0.3)
    # steps aside or holds, or plans around it: never through its footprint
    out = ex.GetOutputPort("path").Eval(ctx)
    if len(out) >= 2:
        dense = np.vstack([np.linspace(a, b, 20) for a, b in zip(out[:-1], out[1:], strict=True)])
        assert np.min(np.linalg.norm(dense - [1.8, 1.5], axis=1)) >= 0.5
    # it moved on (3 m away): go on, from the path's vertex nearest the robot
    ex.GetInputPort("higher").FixValue(ctx, np.array([[1.0, 4.5, 0.1]]))
    ex.GetInputPort("teammates").FixValue(ctx, np.array([[1.0, 4.5, 0.1, 1.0]]))
    sim.AdvanceTo(0.5)
    after = ex.GetOutputPort("path").Eval(ctx)
    assert len(after) >= 2 and np.linalg.norm(after[-1] - [5.3, 1.5]) < 0.1


def _corridor_snapshot():
    """A 6 x 3 m map: a 1.2 m corridor along x (y 0.9-2.1) between walls, unknown beyond
    both ends, one waypoint at each (x 0.3 and 5.3)."""
    shape = (80, 40)
    cls = np.full(shape, CellClass.UNTRAVERSABLE, dtype=np.uint8)
    cls[:, 12:28] = CellClass.TRAVERSABLE
    cls[:4, 12:28] = CellClass.UNKNOWN
    cls[4, 12:28] = CellClass.FRONTIER
    cls[70, 12:28] = CellClass.FRONTIER
    cls[71:, 12:28] = CellClass.UNKNOWN
    elev = np.where(cls == CellClass.UNKNOWN, np.nan, np.where(cls == CellClass.UNTRAVERSABLE,
                                                              1.0, 0.0))  # fmt: skip
    var = np.where(cls == CellClass.UNKNOWN, np.inf, 1e-4)
    L = DenseLayers(elev, var, cls, np.zeros(shape), np.zeros(2), 0.075)
    return MapSnapshot(L, np.array([[0.3, 1.5], [5.3, 1.5]]), 0.0)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("coordination", ["claims", "none"])
def test_a_waypoint_behind_a_standing_teammate_is_kept_out_for_a_while_not_for_good(
    coordination,
):
    """The east end (nearer) lies beyond a teammate standing in the corridor (no goal: done or
    choosing): the robot takes the west end, and the east one is out for a while with that
    reason (so a gap that opens and closes beside the teammate on the map does not turn the
    robot to and fro), never for good however often it fails so."""
    from hexdrake.planning.goals import Blacklist
    from hexdrake.systems.team_exploration_system import STANDING_IN_THE_WAY
    from hexdrake.team.params import MultiConfig

    multi = MultiConfig(coordination=coordination)
    ex, ctx, sim = _explorer_at(_corridor_snapshot(), (3.2, 1.5), multi=multi)
    sim.AdvanceTo(0.1)  # alone: the nearer end
    assert np.linalg.norm(ex.GetOutputPort("path").Eval(ctx)[-1] - [5.3, 1.5]) < 0.1
    # a teammate standing (last column 0: no goal) at x 4.2: the east end only through it
    ex.GetInputPort("teammates").FixValue(ctx, np.array([[4.2, 1.5, 0.1, 0.0]]))
    sim.AdvanceTo(0.6)
    st = ex.exploration_state(ctx)
    assert st.goal is not None and np.linalg.norm(st.goal - [0.3, 1.5]) < 0.1
    out = [e for e in st.blacklist.entries if np.linalg.norm(e.p_W - [5.3, 1.5]) < 0.1]
    assert len(out) == 1 and out[0].reason == STANDING_IN_THE_WAY
    assert np.isfinite(out[0].expires)

    def blacklisted_east(teammates):
        ex2, c, sim2 = _explorer_at(_corridor_snapshot(), (3.2, 1.5), teammates, multi)
        sim2.AdvanceTo(0.6)
        return [e.reason for e in ex2.exploration_state(c).blacklist.entries
                if np.linalg.norm(e.p_W - [5.3, 1.5]) < 0.1]  # fmt: skip

    # a third robot going somewhere elsewhere (west, behind this one) changes nothing; the
    # same robot going in the way is one that clears it: not kept out
    assert blacklisted_east([[4.2, 1.5, 0.1, 0.0], [0.8, 1.5, 0.1, 1.0]]) == [STANDING_IN_THE_WAY]
    assert blacklisted_east([[4.2, 1.5, 0.1, 1.0]]) == []
    # never for good, and not counted against the waypoint: two such, then one real failure
    bl = Blacklist(radius=0.3, expiry_s=10.0, max_failures=2)
    for k in range(5):
        e = bl.add([5.3, 1.5], STANDING_IN_THE_WAY, now=100.0 * k)
    assert e.failures == 0 and e.expires == 410.0
    assert not bl.mask(np.array([[5.3, 1.5]]), 1e9, permanent_only=True).any()
    e = bl.add([5.3, 1.5], "no progress", now=500.0)
    assert e.failures == 1 and e.expires == 510.0
    e = bl.add([5.3, 1.5], STANDING_IN_THE_WAY, now=505.0)
    assert e.failures == 1 and e.expires == 515.0
    e = bl.add([5.3, 1.5], "unreachable", now=600.0)
    assert e.failures == 2 and e.expires == np.inf  # the second real one: out for good


@pytest.mark.timeout(300)
def test_explore_robots_on_the_command_line(tmp_path, capsys):
    from hexdrake.cli import main

    out = tmp_path / "team"
    code = main(["explore", "--scenario", "tiny", "--robots", "2", "--localization", "truth",
                 "--time-limit", "20", "--quiet", "--json", "--out", str(out)])  # fmt: skip
    assert code == 0
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(m["robots"]) == {"robot", "robot2"}
    for key in ("coverage", "time_to_95_s", "distance_m", "overlap_fraction", "mean_kbps",
                "peak_kbps", "messages_lost", "contacts", "falls", "untraversable_entries",
                "map_rmse_mean_m", "map_rmse_worst_m"):  # fmt: skip
        assert key in m["team"], key
    # the team can have known 95 % no sooner than the bound: 0 here, tiny's 95 % lies within
    # the sensor's range of the starts (the corridor's, tests/test_evaluation.py)
    bound, t95 = m["team"]["time_to_95_bound_s"], m["team"]["time_to_95_s"]
    assert bound == 0.0 and (t95 is None or t95 >= bound)
    assert m["team"]["mean_kbps"] <= 100.0 and m["team"]["peak_kbps"] <= 100.0 + 32.0
    for f in ("metrics.json", "map.png", "coverage.csv", "robots/robot2/metrics.json",
              "robots/robot/map.npz", "robots/robot2/trajectory_true.tum"):  # fmt: skip
        assert (out / f).is_file(), f
    # the Meshcat recording (the README and docs/multi.md promise it): one self-contained page
    # with the scene and its animation (a page without the recording is the viewer alone)
    page = (out / "replay.html").read_text()
    assert page.startswith("<!DOCTYPE html>") and "meshcat" in page
    assert len(page) > 1_000_000
    assert main(["explore", "--scenario", "tiny", "--robots", "9", "--quiet"]) == 2
    # a source none of the team's platforms has (the hexapods have no LIDAR)
    assert main(["explore", "--scenario", "tiny", "--robots", "2", "--localization", "lidar",
                 "--quiet"]) == 2  # fmt: skip
    assert "none of the team's platforms" in capsys.readouterr().err


@pytest.mark.timeout(30)
def test_bench_multi_summary_keys_and_speedup():
    from hexdrake.commands.bench_multi import summarize

    runs = {}
    for seed in (1, 2):
        runs[(1, seed)] = {"time_to_95_s": 100.0 + seed, "distance_m": 10.0, "overlap_fraction": 0,
                           "mean_kbps": 20.0, "contacts": 0, "falls": 0}  # fmt: skip
        runs[(2, seed)] = {"time_to_95_s": 50.0 + seed, "distance_m": 12.0,
                           "overlap_fraction": 0.3, "mean_kbps": 30.0, "contacts": 0,
                           "falls": 0, "time_to_95_bound_s": 20.0 + seed}  # fmt: skip
    out = summarize("yard-small", [1, 2], [1, 2], runs)
    assert set(out) == {"scenario", "seeds", "teams"} and set(out["teams"]) == {"1", "2"}
    assert set(out["teams"]["2"]) == {"time_to_95_s", "time_to_95_bound_s", "distance_m",
                                      "overlap_fraction", "mean_kbps", "contacts", "falls",
                                      "speedup"}  # fmt: skip
    assert out["teams"]["2"]["time_to_95_bound_s"] == pytest.approx(21.5)
    assert out["teams"]["1"]["time_to_95_bound_s"] is None  # runs written before the key
    assert out["teams"]["2"]["speedup"] == pytest.approx(101.5 / 51.5, abs=1e-4)
    assert out["teams"]["1"]["speedup"] == 1.0
    runs[(2, 2)]["time_to_95_s"] = None  # a run that never reached 95 %
    assert summarize("x", [1, 2], [2], runs)["teams"]["2"]["speedup"] is None


@pytest.mark.timeout(30)
def test_bench_multi_baseline_file(tmp_path, capsys):
    from hexdrake.cli import main
    from hexdrake.commands.bench_multi import read_baseline, summarize

    f = tmp_path / "one.txt"
    f.write_text('table\n{"scenario": "yard-small", "seeds": [1, 2], "teams": {"1": '
                 '{"time_to_95_s": 120.0, "speedup": 1.0}}}\n')  # fmt: skip
    assert read_baseline(f, "yard-small", [1, 2]) == 120.0  # no fidelity: a kinematic one
    with pytest.raises(ValueError, match="kinematic fidelity, not dynamic"):
        read_baseline(f, "yard-small", [1, 2], "dynamic")
    with pytest.raises(ValueError, match="not 'yard' seeds"):
        read_baseline(f, "yard", [1, 2])
    with pytest.raises(ValueError, match="No such file"):
        read_baseline(tmp_path / "missing.txt", "yard-small", [1, 2])
    (tmp_path / "table.txt").write_text("robots t95\n")
    with pytest.raises(ValueError, match="no bench multi JSON"):
        read_baseline(tmp_path / "table.txt", "yard-small", [1, 2])
    runs = {(3, s): {"time_to_95_s": 40.0 + 20 * s, "distance_m": 1.0, "overlap_fraction": 0,
                     "mean_kbps": 1.0, "contacts": 0, "falls": 0} for s in (1, 2)}  # fmt: skip
    out = summarize("yard-small", [1, 2], [3], runs, base=120.0)
    assert out["teams"]["3"]["speedup"] == pytest.approx(120.0 / 70.0, abs=1e-4)
    # one robot and a baseline file for it: refused, naming both
    assert main(["bench", "multi", "--scenario", "yard-small", "--robots", "1,3", "--seeds",
                 "1,2", "--baseline", str(f)]) == 2  # fmt: skip
    assert "leave 1 out of --robots" in capsys.readouterr().err
    assert main(["bench", "multi", "--scenario", "yard", "--robots", "3", "--seeds", "1,2",
                 "--baseline", str(f)]) == 2  # fmt: skip
    assert "not 'yard' seeds" in capsys.readouterr().err


@pytest.mark.timeout(300)
def test_each_robots_lost_localization_is_timed_in_its_metrics():
    """The tracking camera loses track over [3, 7) s (the scenario's `faults:`, for every
    robot): each robot's metrics hold the 3.9 s its localization read lost (from 0.1 s after
    the window opens, lost_after_s, until the camera is back), through the team diagram's
    `<robot>/localization_lost` ports."""
    s = _tiny("tracking")
    s.faults.tracking_lost = [3.0, 7.0]
    td = build_team_diagram(s, 2, fidelity="kinematic")
    run = TeamRun(td, RunOptions(catch_signals=False, time_limit_s=10.0, checkpoint_s=0.0))
    m = run.run().metrics
    for name in run.names:
        assert m["robots"][name]["localization_lost_s"] == pytest.approx(3.9, abs=0.02), name
    (f,) = m["faults"]
    assert f["fault"] == "tracking_lost" and f["window"] == [3.0, 7.0]
    assert {x.split("/")[0] for x in f["systems"]} == set(run.names)  # every robot's consumers


@pytest.mark.timeout(60)
def test_an_operator_goal_behind_a_moving_teammate_waits_instead_of_failing():
    """A 1 m passage with a teammate standing in it: the operator's goal beyond is out of
    reach only through the teammate's footprint. Going somewhere, the teammate will clear the
    way: the robot waits, the goal kept; standing (done), it will not: unreachable."""
    from hexdrake.planning import ExplorationMode, OperatorRequest
    from hexdrake.planning.params import PlannerParams
    from hexdrake.systems.team_exploration_system import TeamExplorer
    from hexdrake.team.params import MultiConfig

    res = 0.075
    cls = np.full((100, 100), CellClass.UNTRAVERSABLE, dtype=np.uint8)
    cls[:, 14:27] = CellClass.TRAVERSABLE  # x along the passage, about 1 m wide
    z = np.zeros(cls.shape)
    snap = MapSnapshot(DenseLayers(z, z, cls, z.copy(), np.zeros(2), res), np.zeros((0, 2)), 0.0)
    p, goal = np.array([0.5, 1.5]), (6.8, 1.5)
    req = (OperatorRequest(1, "goal", goal),)
    for going, want in ((True, "following"), (False, "unreachable")):
        ex = TeamExplorer(PlannerParams(), MultiConfig())
        ex.teammates = np.array([[3.5, 1.5]])
        ex.going = np.array([going])
        s = ex.step(ex.initial_state(), snap, p, 0.0, operator=req)
        assert s.operator_result.startswith(want), (going, s.operator_result, s.event)
        if going:
            assert s.mode == ExplorationMode.OPERATOR_GOAL and np.allclose(s.operator_goal, goal)
            assert "teammate in the way" in s.event and len(s.path) == 0
            # still there after progress_timeout_s of waiting: unreachable after all
            t = 0.0
            while s.operator_goal is not None and t < 2 * PlannerParams().progress_timeout_s:
                t += 0.2
                s = ex.step(s, snap, p, t, operator=req)
            assert s.operator_result.startswith("unreachable") and t >= 30.0, (t, s.event)
            # again, and the teammate leaves: planned through at once
            req2 = (OperatorRequest(2, "goal", goal),)
            s = ex.step(s, snap, p, t + 0.2, operator=req2)
            assert s.operator_result == "following" and len(s.path) == 0
            ex.teammates = np.array([[3.5, 5.0]])
            s = ex.step(s, snap, p, t + 0.4, operator=req2)
            assert s.operator_result == "following" and len(s.path) >= 2
            assert np.linalg.norm(s.path[-1] - goal) < 0.1
    # a standing teammate blocks the passage while another, going somewhere, is far off: the
    # standing one will not clear the way: unreachable, no wait
    ex = TeamExplorer(PlannerParams(), MultiConfig())
    ex.teammates = np.array([[3.5, 1.5], [0.5, 6.5]])
    ex.going = np.array([False, True])
    s = ex.step(ex.initial_state(), snap, p, 0.0, operator=req)
    assert s.operator_result.startswith("unreachable"), s.event
