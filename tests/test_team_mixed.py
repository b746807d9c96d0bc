"""A mixed team (issue 14): a tracked robot with its LIDAR and a hexapod with its depth camera in
one diagram. The scenario's robots take their own platform's keys on the team's map lattice; the
tracked robot's LIDAR sees the hexapod as a box at its true pose; a short run in the small mine
moves both and fills the hexapod's map from the tracked robot's tiles; the whole small mine
explored to `complete` (slow)."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from hexdrake.diagrams.platforms.hexapod import TEAM_BOX
from hexdrake.diagrams.team import build_team_diagram, footprint_radius, team_multi
from hexdrake.runs.exploration import RunOptions
from hexdrake.runs.team import TeamRun
from hexdrake.scenarios import ScenarioError, load_scenario, load_scenario_text
from hexdrake.team.robots import robot_scenario, team_robots

MIXED = """
name: mixed
terrain: {kind: flat, size: [8.0, 6.0]}
robot: {platform: tracked, start: [1.5, 3.0, 0.0], tracked: {cruise_speed: 0.4}}
robots:
  - {name: t}
  - {name: h, platform: hexapod, start: [3.0, 3.0, 0.0]}
mapping: {sensor_range: 6.0}
"""


@pytest.mark.timeout(60)
def test_a_mixed_team_s_robots_take_their_own_platform_s_keys_on_one_lattice():
    s = load_scenario_text(MIXED)
    t, h = team_robots(s)
    # an entry takes robot:'s platform, start and tracked where it leaves them out
    assert t.platform == "tracked" and t.start == [1.5, 3.0, 0.0]
    assert t.tracked.cruise_speed == 0.4
    assert h.platform == "hexapod" and h.start == [3.0, 3.0, 0.0]
    st, sh = robot_scenario(s, t, 0), robot_scenario(s, h, 1)
    # the tracked robot: half-width 0.30 + margin 0.05; the file's values are its
    assert st.mapping.robot_radius == pytest.approx(0.35)
    assert st.localization.source == "lidar" and st.mapping.noise_model == "lidar"
    assert st.follower.v_max == 0.4
    # the hexapod: the schema's defaults of the platform keys (no roof on a flat world) ...
    assert sh.mapping.robot_radius == 0.25 and sh.mapping.max_step == 0.08
    assert sh.mapping.noise_model == "d435" and sh.localization.source == "tracking"
    assert sh.follower.v_max == 0.1 and sh.mapping.min_clearance == 0.0
    assert sh.localization.loop_closure.search_radius == 2.0  # the hexapod's, not 1.0
    # ... on the team's lattice (the tracked robot's 15 cm) and with the keys the file gives
    assert sh.mapping.resolution == st.mapping.resolution == 0.15
    assert sh.mapping.sensor_range == 6.0
    # a hexapod under a roof keeps the roof out of its map
    mine = load_scenario("mine-small-mixed")
    hm = robot_scenario(mine, team_robots(mine)[1], 1)
    assert hm.robot.platform == "hexapod"
    assert hm.mapping.min_clearance == 0.30 and hm.mapping.max_height_above_robot == 1.0
    # footprints: the tracked robot's turning circle (hypot(0.425, 0.30)), the hexapod's disc
    assert footprint_radius(s, t) == pytest.approx(np.hypot(0.425, 0.30))
    assert footprint_radius(s, h) == s.multi.footprint_radius_m
    m = team_multi(s, [t, h])
    assert m.footprint_radius_m == pytest.approx(np.hypot(0.425, 0.30))
    assert m.mask_radius_m == pytest.approx(np.hypot(0.425, 0.30) + 0.1)
    tiny = load_scenario("tiny")
    assert team_multi(tiny, team_robots(tiny, 2)) is tiny.multi  # a hexapod team: unchanged


@pytest.mark.timeout(120)
def test_building_a_team_leaves_the_caller_s_scenario_as_it_was():
    s = load_scenario("tiny")
    build_team_diagram(s, 2, source="truth", fidelity="kinematic")
    assert s.localization.source == "tracking"  # the file's, not the build's override
    mixed = load_scenario_text(MIXED)
    build_team_diagram(mixed, source="truth", fidelity="kinematic")
    assert mixed.localization.source == "lidar"


@pytest.mark.timeout(60)
def test_a_robots_entry_with_another_platform_s_key_is_refused():
    bad = MIXED.replace("platform: hexapod,", "platform: hexapod, tracked: {height: 0.5},")
    with pytest.raises(ScenarioError, match=r"robots\[1\]\.tracked' is for the tracked"):
        load_scenario_text(bad)
    # an entry's own tracked section is checked as robot.tracked is
    bad = MIXED.replace("  - {name: t}", "  - {name: t, tracked: {wheels_per_side: 0}}")
    with pytest.raises(ScenarioError, match=r"robots\[0\]\.tracked'"):
        load_scenario_text(bad)
    wide = MIXED.replace("  - {name: t}", "  - {name: t, tracked: {width: 1.0}}")
    with pytest.raises(ScenarioError, match=r"robots\[0\]\.tracked\.width' 1.0 m"):
        load_scenario_text(wide)  # its half-width is more than the file's robot_radius 0.35
    with pytest.raises(ScenarioError, match=r"robots\[1\]\.platform' must be one of"):
        load_scenario_text(MIXED.replace("platform: hexapod,", "platform: wheeled,"))
    with pytest.raises(ValueError, match="none of the team's platforms"):
        build_team_diagram(load_scenario_text(MIXED), source="gnss", fidelity="kinematic")


@pytest.mark.timeout(300)
def test_the_tracked_robot_s_lidar_sees_the_hexapod_as_a_box_at_its_true_pose():
    """The hexapod stands 1.5 m ahead of the LIDAR on a flat floor: the TeammateBoxes output is
    its true pose and TEAM_BOX; the sweep's returns inside that box (its faces, within the range
    noise) are there, and none are without the teammate (a single tracked robot, same place)."""
    s = load_scenario_text(MIXED)
    s.localization.source = "truth"
    td = build_team_diagram(s, fidelity="kinematic")
    sim = Simulator(td.diagram)
    ctx = sim.get_mutable_context()
    sim.Initialize()
    sim.AdvanceTo(1.1)  # one sweep (50 scans a second, a sweep a second)
    t_parts = td.robots[0].station.parts
    boxes = td.diagram.GetSubsystemByName("t/teammate_boxes")
    others = boxes.GetOutputPort("other_robots").Eval(boxes.GetMyContextFromRoot(ctx))
    X_h = td.diagram.GetOutputPort("h/X_WB_true").Eval(ctx).GetAsMatrix4()
    np.testing.assert_allclose(others.X_WB[0], X_h)
    np.testing.assert_allclose(others.p_BO[0], TEAM_BOX[0])
    np.testing.assert_allclose(others.half[0], TEAM_BOX[1])
    sweep = t_parts.deskewer.GetOutputPort("point_cloud").Eval(
        t_parts.deskewer.GetMyContextFromRoot(ctx)
    )
    p = np.asarray(sweep.points_W)
    assert len(p) > 1000
    # in the hexapod's box frame: inside the box grown by 3 cm (the returns on its faces)
    R, c = X_h[:3, :3], X_h[:3, 3] + X_h[:3, :3] @ np.asarray(TEAM_BOX[0])
    q = (p - c) @ R
    on_box = np.all(np.abs(q) <= np.asarray(TEAM_BOX[1]) + 0.03, axis=1)
    above_floor = p[:, 2] > 0.05  # the floor under the box is not the box
    assert (on_box & above_floor).sum() >= 20
    # the same tracked robot alone: nothing stands there
    alone = load_scenario_text(MIXED.replace("  - {name: h, platform: hexapod, start: [3.0, 3.0, "
                                             "0.0]}\n", ""))  # fmt: skip
    alone.localization.source = "truth"
    td1 = build_team_diagram(alone, fidelity="kinematic")
    sim1 = Simulator(td1.diagram)
    sim1.Initialize()
    sim1.AdvanceTo(1.1)
    d1 = td1.robots[0].station.parts.deskewer
    p1 = np.asarray(
        d1.GetOutputPort("point_cloud").Eval(d1.GetMyContextFromRoot(sim1.get_context())).points_W
    )
    q1 = (p1 - c) @ R
    assert (
        np.all(np.abs(q1) <= np.asarray(TEAM_BOX[1]) + 0.03, axis=1) & (p1[:, 2] > 0.05)
    ).sum() == 0


@pytest.mark.timeout(400)
def test_a_mixed_team_explores_the_small_mine_for_a_while_and_shares_its_map():
    """35 s of the small mine's mixed team: both robots move, no contact, each robot's map
    holds cells its teammate sent (the hexapod's filled from the tracked robot's tiles), and the
    metrics name each robot's platform and localization."""
    s = load_scenario("mine-small-mixed")
    td = build_team_diagram(s, fidelity="kinematic")
    run = TeamRun(td, RunOptions(catch_signals=False, time_limit_s=35.0))
    res = run.run()
    m = res.metrics
    assert m["status"] in ("time_limit", "complete"), m.get("error")
    assert m["team"]["contacts"] == 0 and m["team"]["falls"] == 0
    r = m["robots"]
    assert (r["tracked"]["platform"], r["tracked"]["localization"]) == ("tracked", "lidar")
    assert (r["hexapod"]["platform"], r["hexapod"]["localization"]) == ("hexapod", "tracking")
    assert r["tracked"]["distance_m"] > 3.0 and r["hexapod"]["distance_m"] > 0.5
    for robot in td.robots:
        mapper = robot.stages.mapper
        assert mapper.merge_state(mapper.GetMyContextFromRoot(run.context)).cells > 100
    # the hexapod knows more of the mine than it measured itself
    assert r["hexapod"]["coverage"] > r["hexapod"]["own_coverage"] + 0.03


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_mixed_team_explores_the_small_mine_to_completion():
    td = build_team_diagram(load_scenario("mine-small-mixed"), fidelity="kinematic")
    res = TeamRun(td, RunOptions(catch_signals=False)).run()
    m = res.metrics
    assert m["status"] == "complete", m.get("error")
    assert m["team"]["coverage"] >= 0.95
    assert m["team"]["contacts"] == 0 and m["team"]["untraversable_entries"] == 0


@pytest.mark.timeout(400)
def test_a_dynamic_team_of_hexapods_completes_the_tiny_world_on_one_contact_plant():
    """Two walking hexapods in one discrete contact plant (both model instances, stepped
    together): the tiny world explored to `complete`, no fall, no contact, both walked."""
    s = load_scenario("tiny")
    td = build_team_diagram(s, 2, fidelity="dynamic")
    plant = td.robots[0].station.parts.plant
    assert plant is td.robots[1].station.parts.plant
    assert plant.time_step() == s.simulation.time_step > 0
    assert plant.num_model_instances() >= 4  # world, default, and the two robots
    res = TeamRun(td, RunOptions(catch_signals=False)).run()
    m = res.metrics
    assert m["status"] == "complete", m.get("error")
    assert m["fidelity"] == "dynamic"
    assert m["team"]["falls"] == 0 and m["team"]["contacts"] == 0
    assert all(r["distance_m"] > 0.05 for r in m["robots"].values())


@pytest.mark.timeout(300)
def test_a_mixed_dynamic_team_steps_on_the_hexapod_s_contact_step():
    """A tracked robot and a hexapod on one contact plant: its step is the smaller of the two
    platforms' (the hexapod's 2 ms, not the tracked robot's 8 ms); 2 s of simulation drive the
    tracked robot's wheels and keep both upright."""
    s = load_scenario_text(MIXED)
    s.localization.source = "truth"
    assert s.simulation.time_step == 0.008  # the tracked robot's, the file's platform
    td = build_team_diagram(s, fidelity="dynamic")
    plant = td.robots[0].station.parts.plant
    assert plant.time_step() == 0.002
    assert s.simulation.time_step == 0.008  # the caller's scenario is left as it was
    # the two robots' bodies collide with each other (only a robot's own links are filtered)
    sg = td.scene_graph
    inspector = sg.model_inspector()
    geoms = [plant.GetCollisionGeometriesForBody(r.station.parts.body) for r in td.robots]
    assert geoms[0] and geoms[1]
    assert not inspector.CollisionFiltered(geoms[0][0], geoms[1][0])
    sim = Simulator(td.diagram)
    sim.Initialize()
    ctx = sim.get_context()
    start = RigidTransform(td.diagram.GetOutputPort("t/X_WB_true").Eval(ctx))  # a copy
    sim.AdvanceTo(2.0)
    for n in ("t", "h"):
        X = td.diagram.GetOutputPort(f"{n}/X_WB_true").Eval(ctx)
        rpy = X.rotation().ToRollPitchYaw().vector()
        assert max(abs(rpy[0]), abs(rpy[1])) < 0.2, n
    # the tracked robot's wheels turned it (its first goal is off its heading)
    X = td.diagram.GetOutputPort("t/X_WB_true").Eval(ctx)
    turned = abs((X.rotation().inverse() @ start.rotation()).ToAngleAxis().angle())
    moved = np.linalg.norm(X.translation()[:2] - start.translation()[:2])
    assert turned > 0.03 or moved > 0.05


@pytest.mark.timeout(60)
def test_a_mixed_team_s_scenario_as_run_loads_again_and_a_lone_hexapod_under_a_roof():
    from hexdrake.scenarios import scenario_as_run_yaml

    s = load_scenario("mine-small-mixed")
    again = load_scenario_text(scenario_as_run_yaml(s, "kinematic", "lidar"))
    assert again.robots == s.robots and again.mapping == s.mapping
    # a single hexapod in a mine keeps its roof out of the map (HEXAPOD_ROOF), without one
    # it has no clearance layer
    mine = "terrain: {kind: mine, size: [15.0, 12.0]}\nrobot: {start: [1.5, 6.0, 0.0]}\n"
    h = load_scenario_text(mine)
    assert (h.mapping.min_clearance, h.mapping.max_height_above_robot) == (0.30, 1.0)
    given = load_scenario_text(mine + "mapping: {min_clearance: 0.5}\n")
    assert given.mapping.min_clearance == 0.5 and given.mapping.max_height_above_robot == 1.0
    flat = load_scenario_text("terrain: {kind: flat}\n")
    assert (flat.mapping.min_clearance, flat.mapping.max_height_above_robot) == (0.0, 0.0)
