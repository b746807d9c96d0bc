"""Meaningless runs are refused before they start (issue 16): each gets one clear line naming the
value and what is expected, and exit code 2."""

import numpy as np
import pytest

from hexdrake.cli import main as cli_main
from hexdrake.localization.trajectory import TrajectoryFormatError, parse_tum
from hexdrake.scenarios import ScenarioError, load_scenario, load_scenario_text
from hexdrake.terrain.heightfield import Heightfield

FLAT = "name: x\nterrain:\n  kind: flat\n  size: [3.0, 3.0]\n"


def _refused(capsys, argv, *expect) -> str:
    assert cli_main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    for text in expect:
        assert text in err[0], err[0]
    return err[0]


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    "content, expect",
    [
        (b"", ["is empty", "tiny"]),
        (b"\n# only a comment\n", ["is empty"]),
        (bytes(range(256)) * 4, ["not a YAML text file", "binary"]),
        (b"name: x\x00\x01\x02\n", ["NUL bytes"]),
        (b"name: x\ntime_limit_s: .nan\n", ["'time_limit_s'", "got nan", "positive, finite"]),
        (b"name: x\ntime_limit_s: .inf\n", ["'time_limit_s'", "got inf"]),
        (b"name: x\nrobot:\n  start: [1.0, .nan, 0.0]\n", ["'robot.start'", "finite"]),
        (
            b"sensors:\n  mapping_rate_hz: 5.0\n",
            ["'sensors.mapping_rate_hz' was removed", "planning.map_period_s"],
        ),  # fmt: skip
    ],
)
def test_scenario_files_that_mean_nothing(tmp_path, capsys, content, expect):
    path = tmp_path / "s.yaml"
    path.write_bytes(content)
    _refused(capsys, ["explore", "--scenario", str(path), "--quiet"], str(path), *expect)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("command", ["explore", "walk"])
def test_a_start_outside_the_terrain_is_refused_before_the_run(tmp_path, capsys, command):
    path = tmp_path / "s.yaml"
    path.write_text(FLAT + "robot:\n  start: [10.0, 1.0, 0.0]\n")
    argv = [command, "--scenario", str(path)]
    argv += ["--fidelity", "kinematic", "--quiet"] if command == "explore" else ["--duration", "1"]
    _refused(capsys, argv, "robot.start [10.0, 1.0, 0.0]", "outside the terrain", "x 0..3 m")
    # on the terrain but with the legs over its edge: refused too, saying how far in to go
    path.write_text(FLAT + "robot:\n  start: [0.05, 1.5, 0.0]\n")
    _refused(capsys, argv, "footprint", "from the edge")


@pytest.mark.timeout(60)
def test_the_start_check_against_a_hand_made_terrain():
    from hexdrake.diagrams.hexapod import check_start_on_terrain

    hf = Heightfield(np.zeros((40, 20)), 0.1, origin=[-1.0, 2.0])  # x -1..3, y 2..4
    feet = np.array([[0.2, 0.15], [-0.2, -0.15]])
    check_start_on_terrain([1.0, 3.0, 0.0], feet + [1.0, 3.0], hf)  # well inside: fine
    with pytest.raises(ValueError, match="start position is outside"):
        check_start_on_terrain([1.0, 4.5, 0.0], feet + [1.0, 4.5], hf)
    with pytest.raises(ValueError, match="footprint"):
        check_start_on_terrain([1.0, 2.1, 0.0], feet + [1.0, 2.1], hf)  # a foot at y 1.95


@pytest.mark.timeout(120)
def test_a_start_on_an_obstacle_is_refused_before_the_run(tmp_path, capsys):
    """A 0.3 m box 0.4 m across on a flat floor: a start on it, or with the box's edge under the
    robot's footprint (robot_radius 0.25 m), is refused with one line naming the start and the
    step; 0.5 m off the box, it is not (checked directly: the run itself is not started)."""
    from hexdrake.evaluation.exploration import check_start_clear, truth_grid

    z = np.zeros((60, 60))
    z[20:28, 20:28] = 0.3  # x, y 1.0..1.4 m at 5 cm
    np.save(tmp_path / "h.npy", z)
    for start in ("[1.2, 1.2, 0.0]", "[1.55, 1.2, 0.0]"):
        (tmp_path / "s.yaml").write_text(
            "name: x\nterrain:\n  heightfield: h.npy\n  resolution: 0.05\n"
            f"robot:\n  start: {start}\n"
        )
        _refused(capsys, ["explore", "--scenario", str(tmp_path / "s.yaml"), "--quiet",
                          "--fidelity", "kinematic"], "robot.start (", "on an obstacle",
                 "more than max_step 0.08 m", "..0.30 m")  # fmt: skip
    truth = truth_grid(Heightfield(z, 0.05), 0.075, 0.08)
    check_start_clear(truth, [1.95, 1.2], 0.25, 0.08)  # 0.55 m off the box's edge: fine
    with pytest.raises(ValueError, match="on an obstacle"):
        check_start_clear(truth, [1.6, 1.2], 0.25, 0.08)  # the edge 0.2 m away, under it
    # untraversable cells that are no rise (bounds, a low roof) are not an obstacle: the same
    # flat floor with every cell near the start marked untraversable passes
    flat = truth_grid(Heightfield(np.zeros((60, 60)), 0.05), 0.075, 0.08)
    flat.traversable[:20, :] = False
    check_start_clear(flat, [1.0, 1.2], 0.25, 0.08)


@pytest.mark.timeout(60)
def test_heights_beyond_ten_kilometres_are_refused(tmp_path, capsys):
    z = np.zeros((60, 60))
    z[7, 9] = 1e30
    np.save(tmp_path / "h.npy", z)
    (tmp_path / "s.yaml").write_text(
        "name: x\nterrain:\n  heightfield: h.npy\n  resolution: 0.05\n"
        "robot:\n  start: [1.5, 1.5, 0.0]\n"
    )
    _refused(capsys, ["explore", "--scenario", str(tmp_path / "s.yaml"), "--quiet",
                      "--fidelity", "kinematic"], "h.npy", "sample (7, 9) is 1e+30 m")  # fmt: skip
    with pytest.raises(ValueError, match=r"within \+-10000 m"):
        Heightfield(np.full((3, 3), -2e4), 0.1)
    Heightfield(np.full((3, 3), 8848.0), 0.1)  # Everest is fine


@pytest.mark.timeout(60)
def test_trajectories_far_beyond_any_frame_are_refused(tmp_path, capsys):
    with pytest.raises(TrajectoryFormatError, match=r"f.tum:2: position 0 1e\+308 0 m"):
        parse_tum("0 0 0 0 0 0 0 1\n1 0 1e308 0 0 0 0 1\n", "f.tum")
    parse_tum("0 6378137 0 0 0 0 0 1\n", "f.tum")  # an Earth-centred position is fine
    ok, far = tmp_path / "ok.tum", tmp_path / "far.tum"
    ok.write_text("0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n")
    far.write_text("0 1e308 0 0 0 0 0 1\n1 1e308 0 0 0 0 0 1\n")
    _refused(capsys, ["evaluate-trajectory", str(ok), str(far)], "far.tum:1", "1e+308")


@pytest.mark.timeout(60)
@pytest.mark.parametrize("flag", ["--rpe-delta-t", "--max-dt"])
@pytest.mark.parametrize("value", ["-1", "nan", "inf"])
def test_meaningless_metric_flags(tmp_path, capsys, flag, value):
    ok = tmp_path / "ok.tum"
    ok.write_text("0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n")
    _refused(capsys, ["evaluate-trajectory", str(ok), str(ok), flag, value],
             flag, f"got {float(value)}", ">= 0")  # fmt: skip


@pytest.mark.timeout(60)
def test_scenario_library_errors_name_the_value():
    with pytest.raises(ScenarioError, match="is empty"):
        load_scenario_text("", source="e.yaml")
    assert load_scenario_text("{}").name == "unnamed"  # asking for every default is fine
    with pytest.raises(ScenarioError, match="got -3"):
        load_scenario_text("time_limit_s: -3\n")
    assert load_scenario("tiny").time_limit_s > 0
