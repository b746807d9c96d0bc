import pytest

from hexdrake.scenarios import ScenarioError, builtin_scenarios, load_scenario, load_scenario_text


def test_builtin_scenarios_load():
    names = builtin_scenarios()
    assert "flat" in names
    for name in names:
        s = load_scenario(name)
        assert s.name == name


def test_defaults_fill_missing_sections():
    s = load_scenario_text("name: x\n")
    assert s.mapping.resolution == pytest.approx(0.075)
    assert s.planning.max_expansions == 20000


@pytest.mark.parametrize(
    "text, needle",
    [
        ("robot:\n  strat: [1, 2, 3]\n", "robot.strat"),
        ("mapping:\n  max_step: big\n", "mapping.max_step"),
        ("mappign:\n  max_step: 0.1\n", "mappign"),
        ("planning:\n  max_expansions: 1.5\n", "planning.max_expansions"),
        ("robot:\n  start: [1, 2]\n", "robot.start"),
        ("simulation:\n  fidelity: fast\n", "simulation.fidelity"),
        ("terrain: {kind: flat\n", "not valid YAML"),
        ("mapping:\n  conflict_gate: -1\n", "conflict_gate"),
        ("mapping:\n  resolution: 0\n", "resolution"),
    ],
)
def test_bad_scenario_names_key_and_file(text, needle):
    with pytest.raises(ScenarioError) as e:
        load_scenario_text(text, source="bad.yaml")
    assert needle in str(e.value)
    assert "bad.yaml" in str(e.value)


def test_a_folder_named_like_a_builtin_does_not_hide_it(tmp_path, monkeypatch):
    (tmp_path / "flat").mkdir()  # e.g. a previous run's --out folder
    monkeypatch.chdir(tmp_path)
    assert load_scenario("flat").name == "flat"


def test_unknown_builtin_name():
    with pytest.raises(ScenarioError, match="no scenario named"):
        load_scenario("no-such-scenario")


def test_heightfield_relative_to_file(tmp_path):
    import numpy as np

    np.save(tmp_path / "heights.npy", np.zeros((4, 4)))
    (tmp_path / "s.yaml").write_text("terrain:\n  heightfield: heights.npy\n")
    s = load_scenario(str(tmp_path / "s.yaml"))
    assert s.terrain.heightfield == "heights.npy"
    (tmp_path / "t.yaml").write_text("terrain:\n  heightfield: missing.npy\n")
    with pytest.raises(ScenarioError, match="missing.npy"):
        load_scenario(str(tmp_path / "t.yaml"))


def test_exponent_floats_without_a_dot_load():
    s = load_scenario_text("mapping:\n  variance_growth: 1e-4\n")
    assert s.mapping.variance_growth == pytest.approx(1e-4)


def _alias_bomb(levels: int, fan: int) -> str:
    """A "billion laughs" under the one key `name`: level k repeats level k - 1 `fan` times."""
    names = "abcdefghijklmnop"
    s = "name:\n- &a [lol,lol]\n"
    for k in range(1, levels):
        s += f"- &{names[k]} [" + ",".join([f"*{names[k - 1]}"] * fan) + "]\n"
    return s


@pytest.mark.timeout(20)
def test_an_alias_bomb_is_refused_before_it_expands():
    text = _alias_bomb(10, 9)  # 398 bytes; 2 * 9^9 = 775 M strings once expanded
    assert len(text) < 400
    with pytest.raises(ScenarioError, match="aliases") as e:
        load_scenario_text(text, source="bomb.yaml")
    assert "bomb.yaml" in str(e.value) and "100000 nodes" in str(e.value)
    assert len(str(e.value)) < 300


@pytest.mark.timeout(20)
def test_an_error_message_quotes_a_bounded_part_of_the_value():
    text = _alias_bomb(5, 10)  # 22222 strings: below the alias bound, but of the wrong type
    with pytest.raises(ScenarioError, match="'name' must be a string") as e:
        load_scenario_text(text, source="big.yaml")
    assert len(str(e.value)) < 200 and "..." in str(e.value)
    long = "x" * 100_000
    with pytest.raises(ScenarioError, match="simulation.fidelity") as e:
        load_scenario_text(f"simulation:\n  fidelity: {long}\n", source="long.yaml")
    assert len(str(e.value)) < 300


def test_aliases_within_the_bound_still_load():
    s = load_scenario_text(
        "terrain:\n  size: &side [4.0, 3.0]\n  corridor:\n    obstacle_size: *side\n"
    )
    assert s.terrain.size == [4.0, 3.0] and s.terrain.corridor.obstacle_size == [4.0, 3.0]


def test_a_key_given_twice_is_refused_not_silently_replaced():
    # two `mapping:` blocks: a YAML loader keeps the second and drops the resolution
    text = "name: x\nmapping: {resolution: 0.1}\ntime_limit_s: 5\nmapping: {max_step: 0.05}\n"
    with pytest.raises(ScenarioError, match=r"d.yaml: mapping is given twice \(lines 2 and 4\)"):
        load_scenario_text(text, source="d.yaml")
    with pytest.raises(ScenarioError, match=r"terrain\.size is given twice"):
        load_scenario_text("terrain:\n  size: [4, 3]\n  size: [5, 3]\n", source="d.yaml")
    with pytest.raises(ScenarioError, match=r"robots\[1\]\.name is given twice"):
        load_scenario_text("robots:\n  - {name: a}\n  - {name: b, name: c}\n", source="d.yaml")
    # the same key in two different mappings is not a duplicate; merged, it loads
    s = load_scenario_text("name: x\nmapping: {resolution: 0.1, max_step: 0.05}\n")
    assert s.mapping.resolution == pytest.approx(0.1) and s.mapping.max_step == pytest.approx(0.05)


def test_a_yaml_syntax_error_names_the_file_not_the_parser_s_string():
    with pytest.raises(ScenarioError, match="bad.yaml: not valid YAML") as e:
        load_scenario_text("name: x\nmapping: [1\n", source="bad.yaml")
    assert "<unicode string>" not in str(e.value) and "in bad.yaml, line" in str(e.value)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", ["tiny", "corridor-tracked-small"])
def test_a_runs_scenario_yaml_loads_again_on_either_platform(name):
    """The scenario.yaml a run writes carries only its own platform's robot.* key (the loader
    refuses the other one), so it loads again as the same platform."""
    from hexdrake.scenarios import load_scenario_text, scenario_as_run_yaml

    s = load_scenario(name)
    again = load_scenario_text(scenario_as_run_yaml(s, "kinematic", "truth"), source=name)
    assert again.robot.platform == s.robot.platform


def test_seed_reseeds_every_sensor_s_noise_the_tracked_robot_s_too():
    from hexdrake.scenarios import apply_seed
    from hexdrake.team.robots import robot_scenario

    s = load_scenario("mine-small")
    before = (s.robot.tracked.lidar.seed, s.robot.tracked.odometry.seed)
    apply_seed(s, 2)
    seeds = [
        s.sensors.imu.seed,
        s.sensors.gnss.seed,
        s.sensors.tracking.seed,
        s.sensors.reference.seed,
        s.robot.tracked.lidar.seed,
        s.robot.tracked.odometry.seed,
    ]
    assert seeds == [2000, 2001, 2002, 2003, 2004, 2005] and seeds[4:] != list(before)
    apply_seed(s, 3)  # another seed, other noise for all of them
    assert s.robot.tracked.lidar.seed == 3004 and s.robot.tracked.odometry.seed == 3005
    # a team: each robot its own noise, the LIDAR and the tracks included
    t = load_scenario("mine-small-mixed")
    apply_seed(t, 1)
    first, second = (robot_scenario(t, r, k) for k, r in enumerate(t.robots))
    assert first.robot.tracked.lidar.seed == 1004 and second.robot.tracked.lidar.seed == 1104
    assert second.robot.tracked.odometry.seed == 1105 and second.sensors.imu.seed == 1100
