"""The scenario's `faults:` section (issue 16, docs/faults.md): FaultGate through its ports, the
schema, the gates reaching every consumer, and runs that survive each fault with its outcome in
metrics.json; a raising stage ends the run with status error and its outputs. Tiny scenario,
kinematic (the IMU only exists in the dynamic simulation)."""

import json

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource
from pydrake.systems.sensors import ImageDepth32F

from hexdrake.cli import main as cli_main
from hexdrake.localization.trajectory import read_tum
from hexdrake.models import SCENARIO_DIR
from hexdrake.scenarios import ScenarioError, load_scenario_text
from hexdrake.systems.fault_gate import FaultGate

TINY = (SCENARIO_DIR / "tiny.yaml").read_text()


def tiny(faults: str):
    return load_scenario_text(TINY + f"\nfaults: {faults}\n", "tiny+faults", str(SCENARIO_DIR))


def run(scenario, source: str, time_limit_s: float, fidelity: str = "kinematic", progress=None):
    from hexdrake.diagrams.exploration import build_exploration_diagram
    from hexdrake.runs.exploration import ExplorationRun, RunOptions

    exp = build_exploration_diagram(scenario, fidelity=fidelity, source=source)
    r = ExplorationRun(
        exp, RunOptions(time_limit_s=time_limit_s, checkpoint_s=0, catch_signals=False)
    )
    if progress is not None:
        r.options.progress = lambda sample: progress(r, sample)
    return r, r.run()


def by_name(metrics: dict) -> dict:
    return {f["fault"]: f for f in metrics["faults"]}


# -- the gate ---------------------------------------------------------------------------------
@pytest.mark.timeout(60)
def test_gate_replaces_inside_its_window_only():
    img = ImageDepth32F(4, 3)
    img.mutable_data[:] = 1.5
    gate = FaultGate(AbstractValue.Make(img), [1.0, 2.0], "replace", replacement=ImageDepth32F())
    ctx = gate.CreateDefaultContext()
    gate.get_input_port(0).FixValue(ctx, img)
    for t, shape in ((0.0, (3, 4, 1)), (0.999, (3, 4, 1)), (1.0, (0, 0, 1)), (1.999, (0, 0, 1)),
                     (2.0, (3, 4, 1))):  # fmt: skip
        ctx.SetTime(t)
        assert gate.get_output_port(0).Eval(ctx).data.shape == shape, t


@pytest.mark.timeout(60)
def test_gate_holds_the_last_sample_before_its_window():
    """A ramp u = t sampled at 10 Hz: inside [0.35, 0.8) the output is the sample at 0.3; outside
    it is u itself."""
    from pydrake.systems.primitives import Integrator

    b = DiagramBuilder()
    one = b.AddSystem(ConstantVectorSource([1.0]))
    ramp = b.AddSystem(Integrator(1))  # u = t
    b.Connect(one.get_output_port(), ramp.get_input_port())
    gate = b.AddSystem(FaultGate(1, [0.35, 0.8], "hold", hold_period_s=0.1))
    b.Connect(ramp.get_output_port(), gate.get_input_port(0))
    d = b.Build()
    sim = Simulator(d)
    ctx = sim.get_mutable_context()
    gctx = gate.GetMyContextFromRoot(ctx)
    seen = {}
    for t in (0.2, 0.5, 0.79, 0.85, 1.0):
        sim.AdvanceTo(t)
        seen[t] = gate.get_output_port(0).Eval(gctx)[0]
    assert seen[0.2] == pytest.approx(0.2)
    assert seen[0.5] == pytest.approx(0.3) and seen[0.79] == pytest.approx(0.3)
    assert seen[0.85] == pytest.approx(0.85) and seen[1.0] == pytest.approx(1.0)
    # an abstract port holds too
    pose = FaultGate(AbstractValue.Make(RigidTransform()), [0.0, 1.0], "hold", hold_period_s=0.1)
    assert pose.get_output_port(0).Allocate().get_value().IsExactlyIdentity()


@pytest.mark.timeout(30)
def test_gate_refuses_a_meaningless_window():
    with pytest.raises(ValueError, match="0 <= t0 < t1"):
        FaultGate(1, [2.0, 1.0], "replace", replacement=[0.0])
    with pytest.raises(ValueError, match="hold_period_s"):
        FaultGate(1, [0.0, 1.0], "hold")


# -- the schema -------------------------------------------------------------------------------
@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    "faults, expect",
    [
        ("{depth_nan: [5]}", "'faults.depth_nan' must be a window [t0, t1]"),
        ("{vo_lost: [6, 2]}", "'faults.vo_lost' must be a window"),
        ("{imu_stopped: [-1, 2]}", "'faults.imu_stopped' must be a window"),
        ("{tracking_lost: [1, .inf]}", "'faults.tracking_lost' must be a window"),
        ("{depth_no_frames: 3}", "'faults.depth_no_frames' must be a list"),
        ("{stage_raises: {at_s: 3}}", "'faults.stage_raises' needs a stage"),
        ("{stage_raises: {stage: exploration, at_s: .nan}}", "at_s >= 0"),
        ("{camera_on_fire: [1, 2]}", "unknown key 'faults.camera_on_fire'"),
    ],
)
def test_faults_section_is_schema_checked(faults, expect):
    import re

    with pytest.raises(ScenarioError, match=re.escape(expect)):
        tiny(faults)


@pytest.mark.timeout(120)
def test_a_fault_the_diagram_cannot_have_is_refused(tmp_path, capsys):
    from hexdrake.diagrams.exploration import build_exploration_diagram

    with pytest.raises(ValueError, match="no stage named 'follower'.*path_follower"):
        build_exploration_diagram(
            tiny("{stage_raises: {stage: follower, at_s: 1}}"), fidelity="kinematic"
        )
    with pytest.raises(ValueError, match="faults.vo_lost: this run has no visual odometry"):
        build_exploration_diagram(tiny("{vo_lost: [1, 2]}"), fidelity="kinematic", source="truth")
    f = tmp_path / "s.yaml"
    f.write_text(TINY + "\nfaults: {imu_stopped: [1, 2]}\n")
    argv = ["explore", "--scenario", str(f), "--fidelity", "kinematic", "--quiet"]
    assert cli_main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "faults.imu_stopped: this run has no imu" in err[0]


# -- gates between the sensors and every consumer ----------------------------------------------
@pytest.mark.timeout(120)
def test_depth_and_vo_gates_reach_every_consumer():
    """With visual odometry the depth camera feeds the odometry and the mapper: both see the
    empty (no frame) and the all-NaN image in their windows, the real one outside; the odometry
    sees black colour images while it is to lose track."""
    from hexdrake.diagrams.exploration import build_exploration_diagram

    s = tiny("{depth_no_frames: [1, 2], depth_nan: [3, 4], vo_lost: [5, 6]}")
    exp = build_exploration_diagram(s, fidelity="kinematic", source="vo")
    recs = {f["fault"]: f for f in exp.faults}
    assert sorted(recs["depth_no_frames"]["systems"]) == ["elevation_mapper", "visual_odometry"]
    assert recs["vo_lost"]["systems"] == ["visual_odometry"]
    d = exp.diagram
    ctx = d.CreateDefaultContext()
    vo = d.GetSubsystemByName("visual_odometry")
    ports = {
        "mapper": exp.mapper.GetInputPort("depth_image"),
        "vo": vo.GetInputPort("depth_image"),
    }
    H, W = s.sensors.rgbd_height, s.sensors.rgbd_width
    for t, kind in ((0.5, "real"), (1.5, "none"), (3.5, "nan"), (4.5, "real")):
        ctx.SetTime(t)
        for name, port in ports.items():
            z = port.Eval(port.get_system().GetMyContextFromRoot(ctx)).data[..., 0]
            if kind == "none":
                assert z.size == 0, (t, name)
            else:
                assert z.shape == (H, W), (t, name)
                assert np.isnan(z).all() == (kind == "nan"), (t, name)
                if kind == "real":
                    assert np.isfinite(z).mean() > 0.5
    color = vo.GetInputPort("color_image")
    for t, black in ((4.9, False), (5.5, True), (6.0, False)):
        ctx.SetTime(t)
        rgb = color.Eval(vo.GetMyContextFromRoot(ctx)).data[..., :3]
        assert (rgb.max() == 0) == black, t


# -- runs that survive each fault --------------------------------------------------------------
@pytest.mark.timeout(300)
def test_run_survives_a_lost_tracking_camera_and_a_depth_camera_without_frames_or_depth():
    """Tracking camera lost over [3, 7): the estimate freezes and the localization declares itself
    lost 0.1 s later (lost_after_s), so the follower brakes: the body moves only what the
    detection and the braking take (0.1 m/s for 0.1 s, then at most 0.1 m/s over the braking),
    the estimate's error at the window's end is that distance, and the robot walks on once the
    camera is back (before this stop it drove on the frozen pose: 5-6 cm in the window). Depth camera
    without frames over [8, 10) and all NaN over [11, 13): the map does not grow in either
    window, and grows again after."""
    s = tiny("{tracking_lost: [3, 7], depth_no_frames: [8, 10], depth_nan: [11, 13]}")
    events = []

    def explorer_event(r, sample):  # every 2 s: what the explorer did last
        status = r.exp.diagram.GetOutputPort("exploration_status").Eval(r.context)
        events.append((sample["sim_time_s"], status["event"]))

    r, result = run(s, "tracking", 16.0, progress=explorer_event)
    m = result.metrics
    # lost from 0.1 s after t0 (lost_after_s) until the camera is back at t1; the explorer
    # holds meanwhile (its clocks stopped), and only then
    assert m["localization_lost_s"] == pytest.approx(3.9, abs=0.02)
    held = [t for t, e in events if e == "held: localization lost"]
    assert held and all(3.1 < t <= 7.0 + 0.2 for t in held), events  # + the update at t1
    assert m["status"] == "time_limit" and "error" not in m
    f = by_name(m)
    assert set(f) == {"tracking_lost", "depth_no_frames", "depth_nan"}
    t, p, _ = result.true_trajectory
    lost = f["tracking_lost"]
    assert lost["window"] == [3.0, 7.0] and lost["active_s"] == 4.0 and lost["reached"] == "whole"
    k0, k1 = np.searchsorted(t, 3.0), np.searchsorted(t, 7.0) - 1  # t0 and the last sample < t1
    moved = float(np.linalg.norm(p[k1] - p[k0]))
    assert moved < 0.03  # it stopped
    assert float(np.linalg.norm(p[-1] - p[k1])) > 0.1  # and walks on once the camera is back
    err = lost["position_error_m"]
    assert err["t0"] < 0.02 and err["end"] < 0.03
    assert err["t1"] == pytest.approx(moved, abs=0.03)  # frozen at the pose of t0
    for name in ("depth_no_frames", "depth_nan"):
        area = f[name]["explored_area_m2"]
        assert area["t1"] == area["t0"], name
        assert f[name]["systems"] == ["elevation_mapper"]
    assert f["depth_no_frames"]["explored_area_m2"]["t0"] > lost["explored_area_m2"]["t0"]
    assert f["depth_nan"]["explored_area_m2"]["end"] > f["depth_nan"]["explored_area_m2"]["t1"]
    assert json.dumps(m)


@pytest.mark.timeout(300)
def test_a_long_localization_loss_is_not_being_stuck():
    """The tracking camera lost for 17 s with the run's stuck timeout at 8 s: the robot stands
    while the explorer holds, and the run does not end as stuck; it walks on afterwards."""
    from hexdrake.diagrams.exploration import build_exploration_diagram
    from hexdrake.runs.exploration import ExplorationRun, RunOptions

    exp = build_exploration_diagram(tiny("{tracking_lost: [3, 20]}"), fidelity="kinematic",
                                    source="tracking")  # fmt: skip
    opts = RunOptions(time_limit_s=26.0, checkpoint_s=0, catch_signals=False, stuck_timeout_s=8.0)
    result = ExplorationRun(exp, opts).run()
    m = result.metrics
    assert m["status"] in ("time_limit", "complete"), m["status"]
    assert m["localization_lost_s"] == pytest.approx(16.9, abs=0.05)
    t, p, _ = result.true_trajectory
    k0, k1 = np.searchsorted(t, 3.2), np.searchsorted(t, 20.0) - 1
    assert float(np.linalg.norm(p[k1] - p[k0])) < 0.01  # it stood
    assert float(np.linalg.norm(p[-1] - p[k1])) > 0.1  # and walked on


@pytest.mark.timeout(300)
def test_run_survives_the_visual_odometry_losing_track_and_relocalizes():
    """Black frames over [3, 6): the odometry itself declares the track lost (its vo_lost
    output), the estimate is held, and after the window it relocalizes on its keyframes. The
    robot walks on meanwhile: only a source that stops delivering stops it (a lost visual
    odometry facing a featureless view could not relocalize standing still)."""
    lost_seen = []

    def watch(r, sample):
        vo = r.exp.diagram.GetSubsystemByName("visual_odometry")
        t = r.context.get_time()
        state = vo.GetOutputPort("vo_lost").Eval(vo.GetMyContextFromRoot(r.context))[0]
        lost_seen.append((t, state))

    s = tiny("{vo_lost: [3, 6]}")
    r, result = run(s, "vo", 10.0, progress=watch)
    m = result.metrics
    assert m["status"] == "time_limit" and "error" not in m
    f = by_name(m)["vo_lost"]
    assert any(v > 0.5 for t, v in lost_seen if 3.0 < t < 6.0), lost_seen
    assert all(v < 0.5 for t, v in lost_seen if t < 3.0 or t > 7.0), lost_seen
    assert f["position_error_m"]["end"] < 0.03
    assert f["walked_in_window_m"] > 0.05


@pytest.mark.timeout(300)
def test_fused_localization_survives_the_imu_stopping():
    """Dynamic (the IMU exists only there), visual odometry + IMU. Over [2, 5) the IMU's stamp
    freezes: the fused filter takes no sample (its last IMU stamp stays before 2 s) and coasts on
    the odometry; after the window it takes samples again. The run ends without an error."""
    stamps = []

    def watch(r, sample):
        loc = r.exp.localization
        x = loc.GetMyContextFromRoot(r.context).get_discrete_state(0).get_value()
        stamps.append((r.context.get_time(), float(x[47])))

    s = tiny("{imu_stopped: [2, 5]}")
    r, result = run(s, "vo_fused", 7.0, fidelity="dynamic", progress=watch)
    m = result.metrics
    assert m["status"] == "time_limit" and m["falls"] == 0 and "error" not in m
    f = by_name(m)["imu_stopped"]
    assert f["systems"] == ["localization_vo_fused"] and f["reached"] == "whole"
    inside = [st for t, st in stamps if 2.5 < t < 5.0]
    assert inside and all(1.98 <= st < 2.0 for st in inside), stamps
    assert stamps[-1][1] == pytest.approx(7.0, abs=0.01)
    assert f["position_error_m"]["end"] < 0.05


@pytest.mark.timeout(300)
def test_a_stage_raising_on_schedule_ends_the_run_with_status_error_and_outputs(tmp_path):
    f = tmp_path / "raise.yaml"
    f.write_text(TINY + "\nfaults: {stage_raises: {stage: path_follower, at_s: 4}}\n")
    out = tmp_path / "out"
    argv = ["explore", "--scenario", str(f), "--fidelity", "kinematic", "--localization",
            "truth", "--out", str(out), "--quiet", "--checkpoint-s", "0"]  # fmt: skip
    assert cli_main(argv) == 1
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "error"
    assert m["error"].startswith("InjectedFault: faults.stage_raises: stage path_follower")
    assert "Traceback" in m["traceback"] and "InjectedFault" in m["traceback"]
    assert m["exploration_time_s"] == pytest.approx(4.0, abs=0.01)
    assert by_name(m)["stage_raises"] == {
        "fault": "stage_raises", "what": "a stage raises an exception", "at_s": 4.0,
        "systems": ["path_follower"], "raised": True,
    }  # fmt: skip
    true = read_tum(out / "trajectory_true.tum")
    assert len(true) >= 80 and true.t[-1] <= 4.0 + 1e-9
    for name in ("map.npz", "map.png", "trajectory_est.tum", "report.html"):
        assert (out / name).exists(), name
