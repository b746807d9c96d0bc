"""End to end: the whole exploration diagram, both fidelities, the `hexdrake explore` command
and its files, on built-in and never-seen terrains."""

import json

import numpy as np
import pytest

from hexdrake.cli import main as cli_main
from hexdrake.diagrams.exploration import build_exploration_diagram
from hexdrake.runs.exploration import ExplorationRun, RunOptions
from hexdrake.scenarios import load_scenario

ISSUE_YAML = """\
name: my-terrain
terrain:
  heightfield: heights.npy    # 2-D float array of heights in metres, [i, j] <-> (x, y)
  resolution: 0.025           # metres per sample
  origin: [0.0, 0.0]          # world (x, y) of the corner of sample [0, 0]
robot:
  start: [1.2, 1.2, 0.7]      # x, y, yaw
mapping:
  resolution: 0.075
  max_step: 0.08
  sensor_range: 3.0
time_limit_s: 2400
"""


def real_terrain(tmp_path, size_m=4.0, relief_m=0.2):
    """A real landscape (matplotlib's Jacksboro fault DEM) scaled to a few metres."""
    from matplotlib import cbook

    from hexdrake.terrain.dem import dem_to_heightfield_array

    e = cbook.get_sample_data("jacksboro_fault_dem.npz")["elevation"]
    z = dem_to_heightfield_array(e, size_m, 0.025, relief_m=relief_m)
    np.save(tmp_path / "heights.npy", z)
    (tmp_path / "my-terrain.yaml").write_text(ISSUE_YAML)
    return tmp_path / "my-terrain.yaml"


@pytest.mark.timeout(600)
def test_tiny_kinematic_exploration_completes():
    s = load_scenario("tiny")
    exp = build_exploration_diagram(s, fidelity="kinematic", source="truth")
    result = ExplorationRun(exp).run()
    m = result.metrics
    assert m["status"] == "complete"
    assert m["coverage"] >= 0.95
    assert m["falls"] == 0 and m["untraversable_entries"] == 0
    assert m["map_rmse_m"] <= 0.02
    assert m["traversed_distance_m"] > 0.5
    # The true trajectory starts at the scenario's start pose.
    t, p, _ = result.true_trajectory
    assert np.allclose(p[0, :2], s.robot.start[:2], atol=0.02)
    assert set(m["modules"]) >= {"localization", "mapping", "exploration", "following"}
    assert m["modules"]["mapping"]["rate_hz"] == pytest.approx(5.0, rel=0.05)


@pytest.mark.timeout(600)
def test_slam_back_end_in_the_loop():
    """The default for a drifting source: the mapper's SLAM back end builds submaps and closes
    loops, the map users get the odometry corrected by its pose_correction, metrics.json
    gets `slam`, and the exploration still completes."""
    s = load_scenario("tiny")
    s.localization.loop_closure.min_age = 0.3  # tiny: the whole walk is 1.2 m
    s.localization.loop_closure.submap_distance = 0.5
    exp = build_exploration_diagram(s, fidelity="kinematic", source="tracking")
    assert exp.correction is not None
    assert exp.diagram.HasOutputPort("slam_stats") and exp.diagram.HasOutputPort("elevation_map")
    run = ExplorationRun(exp)
    m = run.run().metrics
    # (the 0.95 coverage gate is the truth-pose test's; a few-mm closure here changes the path
    # enough that the last frontier cells of this 3 x 3 m world come out 0.94-0.97 covered)
    assert m["status"] == "complete" and m["coverage"] >= 0.9
    slam = m["slam"]
    assert slam["submaps"] >= 2 and slam["closures_accepted"] >= 1
    rejected = sum(slam["closures_rejected"].values())
    assert slam["closures_accepted"] + rejected == slam["attempts"]
    assert 0 < slam["kept_megabytes"] < 5 and 0 < slam["mean_update_ms"] <= slam["max_update_ms"]
    st = exp.mapper.slam_state(exp.mapper.GetMyContextFromRoot(run.context))
    C = st.correction()
    assert not np.allclose(C, np.eye(4))
    X = exp.diagram.GetOutputPort("pose_estimate").Eval(run.context)
    X_src = exp.diagram.GetOutputPort("pose_localization").Eval(run.context)
    assert np.allclose(X.GetAsMatrix4(), C @ X_src.GetAsMatrix4(), atol=1e-9)
    # the run's map is the diagram's `elevation_map` port, the mapper's own state
    assert exp.diagram.GetOutputPort("elevation_map").Eval(run.context) is st.map
    # truth needs none
    assert build_exploration_diagram(s, fidelity="kinematic", source="truth").correction is None
    # a user's own mapper class keeps the plain constructor and ports
    from pydrake.systems.framework import LeafSystem

    from hexdrake.systems.elevation_mapper_system import ElevationMapperSystem

    class PlainMapper(LeafSystem):  # the ports of the mapper, not a subclass of it
        def __init__(self, params, camera_info, X_BC, period_s=0.2):
            self.inner = ElevationMapperSystem(params, camera_info, X_BC, period_s=period_s)
            super().__init__()
            for name in ("depth_image", "pose_estimate", "clear_request"):
                self.DeclareAbstractInputPort(name, self.inner.GetInputPort(name).Allocate())
            self.DeclareAbstractOutputPort("map", lambda: self.inner.GetOutputPort("map").Allocate(),
                                           lambda c, o: None)  # fmt: skip

    exp = build_exploration_diagram(s, fidelity="kinematic", mapper_system=PlainMapper)
    assert exp.correction is None


def test_removed_map_registration_key_says_what_replaced_it():
    from hexdrake.scenarios import ScenarioError, load_scenario_text

    with pytest.raises(ScenarioError, match="localization.map_registration.*loop_closure"):
        load_scenario_text("localization:\n  map_registration:\n    enabled: true\n")


@pytest.mark.timeout(600)
def test_dynamic_fidelity_runs_the_whole_diagram():
    """A few simulated seconds of the contact simulation with every stage in the loop."""
    s = load_scenario("tiny")
    exp = build_exploration_diagram(s)  # dynamic, tracking camera: the defaults
    assert exp.fidelity == "dynamic" and exp.source == "tracking"
    run = ExplorationRun(exp, RunOptions(time_limit_s=4.0))
    m = run.run().metrics
    assert m["status"] == "time_limit" and m["falls"] == 0
    snap = exp.diagram.GetOutputPort("map").Eval(run.context)
    assert snap.time == pytest.approx(4.0, abs=0.21)
    assert m["explored_area_m2"] > 2.0
    cmd = exp.diagram.GetOutputPort("velocity_command").Eval(run.context)
    assert cmd.shape == (2,) and np.all(np.isfinite(cmd))


@pytest.mark.timeout(600)
def test_cli_explore_on_the_issue_heightfield_writes_every_file(tmp_path, capsys):
    yaml_path = real_terrain(tmp_path)
    out = tmp_path / "out"
    code = cli_main(
        ["explore", "--scenario", str(yaml_path), "--fidelity", "kinematic", "--out", str(out),
         "--json", "--quiet", "--time-limit", "15"]
    )  # fmt: skip
    assert code == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    metrics = json.loads(last)
    for key in (
        "status", "exploration_time_s", "traversed_distance_m", "explored_area_m2", "coverage",
        "map_rmse_m", "misclassified_fraction", "untraversable_entries", "falls", "wall_time_s",
        "real_time_factor", "modules",
    ):  # fmt: skip
        assert key in metrics, key
    assert metrics["status"] in ("complete", "time_limit")
    assert json.loads((out / "metrics.json").read_text()) == metrics
    from hexdrake.mapping import ElevationMap

    saved = ElevationMap.load(out / "map.npz")  # the map file format of the "Save map" button
    L = saved.dense_all()
    assert saved.params.resolution == 0.075 and L.elevation.shape == L.cell_class.shape
    assert np.allclose(L.origin / 0.075, np.round(L.origin / 0.075))
    known = np.count_nonzero(L.cell_class)
    assert known * 0.075**2 == pytest.approx(metrics["explored_area_m2"], abs=0.01)
    from matplotlib import image

    assert image.imread(out / "map.png").ndim == 3
    from hexdrake.localization.trajectory import read_tum

    true = read_tum(out / "trajectory_true.tum")
    est = read_tum(out / "trajectory_est.tum")
    assert len(true) > 100 and len(est) > 100
    assert np.allclose(true.p[0, :2], [1.2, 1.2], atol=0.02)
    html = (out / "replay.html").read_text()
    assert "<html" in html.lower() and "meshcat" in html.lower()
    assert (out / "diagram.svg").exists() or (out / "diagram.dot").exists()


def test_cli_explore_broken_scenario_fails_clearly(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("terrain:\n  heigthfield: heights.npy\n")
    assert cli_main(["explore", "--scenario", str(bad), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "terrain.heigthfield" in err and "bad.yaml" in err


@pytest.mark.slow
@pytest.mark.timeout(2400)
def test_never_seen_real_terrain_explores_to_completion(tmp_path):
    s = load_scenario(str(real_terrain(tmp_path, size_m=5.0)))
    m = ExplorationRun(build_exploration_diagram(s, fidelity="kinematic")).run().metrics
    assert m["status"] == "complete" and m["coverage"] >= 0.9


@pytest.mark.timeout(1200)
def test_chimney_small_dynamic_explores_to_completion():
    """The README's first command, in the default run: the contact simulation, the tracking
    camera and the SLAM back end explore the chimney patch until no reachable frontier is left
    (about 3 simulated minutes, 1-2 minutes of wall time)."""
    m = ExplorationRun(build_exploration_diagram(load_scenario("chimney-small"))).run().metrics
    assert m["status"] == "complete" and m["coverage"] >= 0.95
    assert m["falls"] == 0 and m["untraversable_entries"] == 0


@pytest.mark.slow
@pytest.mark.timeout(2400)
@pytest.mark.parametrize("name", ["corridor-small", "yard-small"])
def test_small_scenarios_dynamic(name):
    m = ExplorationRun(build_exploration_diagram(load_scenario(name))).run().metrics
    assert m["status"] == "complete" and m["coverage"] >= 0.95
    assert m["falls"] == 0 and m["untraversable_entries"] == 0
