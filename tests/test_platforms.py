"""robot.platform (issue 12): the scenario key, the platform's defaults and its refusals, and the
exploration builder asking the platform for its station."""

import pytest

from hexdrake.scenarios import ScenarioError, load_scenario_text


@pytest.mark.timeout(30)
def test_hexapod_is_the_default_platform():
    s = load_scenario_text("name: x\n")
    assert s.robot.platform == "hexapod"
    assert s.mapping.robot_radius == 0.25 and s.localization.source == "tracking"


@pytest.mark.timeout(30)
def test_an_unknown_platform_fails_naming_the_key():
    with pytest.raises(ScenarioError, match=r"'robot.platform'.*hexapod, tracked.*'wheeled'"):
        load_scenario_text("robot:\n  platform: wheeled\n", "s.yaml")


@pytest.mark.timeout(30)
@pytest.mark.parametrize(
    "text, key",
    [
        ("robot:\n  platform: tracked\n  gait:\n    step_height: 0.03\n", "robot.gait"),
        ("robot:\n  tracked:\n    mass: 25.0\n", "robot.tracked"),
    ],
)
def test_another_platforms_key_is_refused(text, key):
    with pytest.raises(ScenarioError, match=f"'{key}' is for the .* platform only"):
        load_scenario_text(text, "s.yaml")


@pytest.mark.timeout(30)
def test_tracked_defaults_footprint_and_resolution():
    s = load_scenario_text("robot:\n  platform: tracked\n")
    t = s.robot.tracked
    # footprint: half of 0.60 m + 0.05 m margin; the turn-in-place circle the half-diagonal
    assert s.mapping.robot_radius == pytest.approx(0.35)
    assert t.turning_radius() == pytest.approx((0.425**2 + 0.30**2) ** 0.5)
    assert s.mapping.resolution == 0.15 and s.localization.source == "lidar"
    assert (s.follower.v_max, s.follower.w_max) == (0.5, 0.8)
    assert (s.mapping.max_step, s.mapping.max_slope_deg) == (0.10, 30.0)
    assert s.simulation.time_step == 0.008  # its contact step (the hexapod's is 2 ms)
    assert load_scenario_text("robot: {platform: hexapod}\n").simulation.time_step == 0.002
    # the follower's carrot and the planner's view points (the hexapod's: off, the thesis's)
    assert (s.follower.lookahead, s.planning.observe_radius) == (0.3, 1.5)
    h = load_scenario_text("robot: {platform: hexapod}\n")
    assert (h.follower.lookahead, h.planning.observe_radius) == (0.0, 0.0)
    # the orientation EKF's gyro-bias prior: its IMU's (the hexapod keeps the fusion's)
    assert s.localization.fusion.gyro_bias_sigma == 1e-4
    assert h.localization.fusion.gyro_bias_sigma == 0.002
    s2 = load_scenario_text("robot:\n  platform: tracked\nlocalization:\n"
                            "  fusion: {gyro_bias_sigma: 0.001}\n")  # fmt: skip
    assert s2.localization.fusion.gyro_bias_sigma == 0.001
    s3 = load_scenario_text("robot:\n  platform: tracked\nsensors:\n"
                            "  imu: {gyro_bias_initial: 0.005}\n")  # fmt: skip
    assert s3.localization.fusion.gyro_bias_sigma == 0.005  # an IMU with a turn-on bias
    with pytest.raises(ScenarioError, match="gyro_bias_sigma must be a finite number > 0"):
        load_scenario_text("robot:\n  platform: tracked\n  tracked: {gyro_bias_sigma: 0}\n")
    # the tilt one gravity correction sees: the tracked robot's averaged samples weigh more
    assert s.localization.fusion.gravity_sigma == 0.025 and s.robot.tracked.odometry.gravity_average
    assert h.localization.fusion.gravity_sigma == 0.05
    s4 = load_scenario_text("robot:\n  platform: tracked\nlocalization:\n"
                            "  fusion: {gravity_sigma: 0.07}\n")  # fmt: skip
    assert s4.localization.fusion.gravity_sigma == 0.07  # what the file says wins
    with pytest.raises(ScenarioError, match="gravity_sigma must be a finite number > 0"):
        load_scenario_text("robot:\n  platform: tracked\n  tracked: {gravity_sigma: 0}\n")
    # what the file says wins
    s = load_scenario_text("robot:\n  platform: tracked\nmapping:\n  robot_radius: 0.4\n"
                           "simulation: {time_step: 0.001}\nfollower: {lookahead: 0.0}\n"
                           "planning: {observe_radius: 0.5}\n")  # fmt: skip
    assert s.mapping.robot_radius == 0.4 and s.simulation.time_step == 0.001
    assert (s.follower.lookahead, s.planning.observe_radius) == (0.0, 0.5)
    s = load_scenario_text("robot:\n  platform: tracked\n  tracked: {follow_lookahead: 0.5}\n")
    assert s.follower.lookahead == 0.5
    with pytest.raises(ScenarioError, match="observe_radius must be a finite number >= 0"):
        load_scenario_text("robot:\n  platform: tracked\n  tracked: {observe_radius: -1.0}\n")
    with pytest.raises(ScenarioError, match="lookahead must be finite"):
        load_scenario_text("follower: {lookahead: .inf}\n")


@pytest.mark.timeout(30)
def test_tracked_refuses_a_footprint_below_its_half_width_and_hexapod_sources():
    with pytest.raises(ScenarioError, match="half-width 0.3"):
        load_scenario_text("robot:\n  platform: tracked\nmapping:\n  robot_radius: 0.2\n")
    with pytest.raises(ScenarioError, match="'localization.source'.*tracked.*'vo'"):
        load_scenario_text("robot:\n  platform: tracked\nlocalization:\n  source: vo\n")
    with pytest.raises(ScenarioError, match="wheels_per_side"):
        load_scenario_text("robot:\n  platform: tracked\n  tracked:\n    wheels_per_side: 1\n")


@pytest.mark.timeout(60)
def test_hexapod_only_builders_refuse_a_tracked_scenario(tmp_path):
    from hexdrake.cli import main
    from hexdrake.diagrams.hexapod import build_walk

    s = load_scenario_text("robot:\n  platform: tracked\n")
    with pytest.raises(ValueError, match="builds the hexapod.*robot.platform is tracked"):
        build_walk(s, [0.1, 0.0])
    assert main(["diagram", "--walk", "--scenario", "corridor-tracked-small",
                 "--out", str(tmp_path / "d.svg")]) == 2  # fmt: skip
    assert main(["explore", "--scenario", "corridor-tracked-small", "--localization", "vo",
                 "--out", str(tmp_path / "run")]) == 2  # fmt: skip


@pytest.mark.timeout(30)
def test_the_tracked_platform_keeps_its_closure_search_unless_told():
    """The hexapod's closure search and matching window (2 m, 12 m); the tracked platform's the
    ones it was measured with (1 m, 6 m), and a scenario's own values win over either."""
    hexa = load_scenario_text("name: x\n").localization.loop_closure
    assert (hexa.search_radius, hexa.match_window) == (2.0, 12.0)
    tr = load_scenario_text("robot:\n  platform: tracked\n").localization.loop_closure
    assert (tr.search_radius, tr.match_window) == (1.0, 6.0)
    own = load_scenario_text(
        "robot:\n  platform: tracked\nlocalization:\n  loop_closure:\n    search_radius: 2.5\n"
    ).localization.loop_closure
    assert (own.search_radius, own.match_window) == (2.5, 6.0)
