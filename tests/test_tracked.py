"""The tracked platform (issue 12): the model's dimensions and mass, the skid-steer drive, the
kinematic fidelity moving it by the command, and its LIDAR sweep reaching the map input."""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hexdrake.locomotion.skid_steer import (
    KinematicTracked,
    TrackedParams,
    TrackedState,
    body_twist,
    track_speeds,
    wheel_speeds,
)
from hexdrake.scenarios import load_scenario_text

ROOT = Path(__file__).resolve().parent.parent
FLAT = """
name: flat-tracked
terrain: {kind: flat, size: [8.0, 8.0]}
robot: {platform: tracked, start: [2.0, 4.0, 0.0]}
mapping: {sensor_range: 6.0}
"""


@pytest.mark.timeout(60)
def test_the_model_has_the_stated_size_and_mass():
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    from hexdrake.models import TRACKED_SDF

    plant = MultibodyPlant(0.0)
    Parser(plant).AddModels(str(TRACKED_SDF))
    plant.Finalize()
    p = TrackedParams()
    assert plant.CalcTotalMass(plant.CreateDefaultContext()) == pytest.approx(p.mass)
    assert 20 <= p.mass <= 40 and p.width == 0.6 and 0.8 <= p.length <= 0.9
    # 7 floating-base positions, the LIDAR servo, five road wheels a side
    assert plant.num_positions() == 7 + 1 + 2 * p.wheels_per_side
    out = subprocess.run([sys.executable, str(ROOT / "models" / "make_tracked.py")],
                         capture_output=True, text=True, cwd="/tmp")  # fmt: skip
    assert out.returncode == 0, out.stderr
    # the committed SDF is the generator's output (the run above rewrote it identically)
    diff = subprocess.run(["git", "diff", "--quiet", "--", "hexdrake/models/tracked.sdf"],
                          cwd=ROOT)  # fmt: skip
    assert diff.returncode == 0


@pytest.mark.timeout(30)
def test_skid_steer_track_and_wheel_speeds():
    p = TrackedParams()
    B = p.gauge
    left, right = track_speeds([0.4, 0.5], p)
    assert (left, right) == pytest.approx((0.4 - 0.25 * B, 0.4 + 0.25 * B))
    assert body_twist(left, right, p) == pytest.approx((0.4, 0.5))
    # a track over its top speed scales both: the curvature w / v is kept
    left, right = track_speeds([2.0, 1.0], p)
    assert max(abs(left), abs(right)) == pytest.approx(p.max_track_speed)
    v, w = body_twist(left, right, p)
    assert w / v == pytest.approx(0.5)
    ws = wheel_speeds([0.0, 1.0], p)  # in place: tracks opposite
    assert ws[: p.wheels_per_side] == pytest.approx(-0.5 * B / p.wheel_radius)
    assert ws[p.wheels_per_side :] == pytest.approx(0.5 * B / p.wheel_radius)
    assert track_speeds([math.nan, 0.0], p) == (0.0, 0.0)


@pytest.mark.timeout(30)
def test_kinematic_motion_on_a_ramp_tilts_the_body_with_the_ground():
    p = TrackedParams()
    slope = math.radians(15.0)
    robot = KinematicTracked(p, lambda x, y: np.tan(slope) * np.asarray(x))
    s = TrackedState(1.0, 0.0, 0.0)
    for _ in range(100):  # 2 s at 0.5 m/s
        s = robot.step(s, [0.5, 0.0], 0.02)
    assert s.x == pytest.approx(2.0)
    R, pos = robot.body_pose(s)
    assert math.degrees(math.atan2(R[2, 0], R[0, 0])) == pytest.approx(15.0)
    # the axle line sits a wheel radius above the ground along the ground's normal
    ground = np.tan(slope) * pos[0]
    assert (pos[2] - ground) * math.cos(slope) == pytest.approx(p.wheel_radius)


def _run(text: str, cmd, seconds: float):
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from hexdrake.diagrams.platforms import add_station

    s = load_scenario_text(text)
    builder = DiagramBuilder()
    station = add_station(builder, s, "kinematic", "truth")
    src = builder.AddSystem(ConstantVectorSource(np.asarray(cmd, dtype=float)))
    builder.Connect(src.get_output_port(), station.velocity_command)
    builder.ExportOutput(station.X_WB_true, "X")
    builder.ExportOutput(station.map_input, "cloud")
    d = builder.Build()
    sim = Simulator(d)
    sim.AdvanceTo(seconds)
    ctx = sim.get_context()
    return station, d.GetOutputPort("X").Eval(ctx), d.GetOutputPort("cloud").Eval(ctx)


@pytest.mark.timeout(120)
def test_kinematic_station_moves_by_the_command_and_its_sweep_lands_on_the_floor():
    exact = FLAT.replace(
        "start: [2.0, 4.0, 0.0]",
        "start: [2.0, 4.0, 0.0], tracked: {lidar: {range_sigma: 0.0, systematic_error: 0.0}}",
    )
    station, X, cloud = _run(exact, [0.5, 0.25], 2.0)
    assert station.platform == "tracked" and station.map_input_name == "point_cloud"
    # 100 steps of 20 ms: yaw 0.5 rad along an arc of radius 2 m from (2, 4, 0)
    yaw = 0.5
    assert X.translation()[:2] == pytest.approx([2.0 + 2.0 * math.sin(yaw),
                                                 4.0 + 2.0 * (1 - math.cos(yaw))], abs=1e-6)  # fmt: skip
    assert math.atan2(X.rotation().matrix()[1, 0], X.rotation().matrix()[0, 0]) == pytest.approx(
        yaw
    )
    # the latest sweep (scans 50-99, taken while turning) lies on the flat floor z = 0 or the
    # border wall; deskewed with the truth its floor points are exact
    pts = cloud.points_W
    assert cloud.stamp == pytest.approx(1.98) and len(pts) > 5000
    low = pts[:, 2] < 0.3  # not the terrain's border wall
    assert low.mean() > 0.5
    assert np.abs(pts[low, 2]) == pytest.approx(0.0, abs=1e-6)  # noise off: exactly the floor
    assert np.linalg.norm(pts[:, :2] - X.translation()[:2], axis=1).max() <= 6.0 + 0.5
    assert station.parts.lidar.params.scans_per_sweep() == 50


@pytest.mark.timeout(60)
def test_the_dynamic_tracked_robot_needs_a_discrete_plant_and_a_start_on_the_terrain():
    from pydrake.systems.framework import DiagramBuilder

    from hexdrake.diagrams.platforms import add_station

    s = load_scenario_text(FLAT + "simulation: {time_step: 0.0}\n")
    with pytest.raises(ValueError, match="time_step must be positive, got 0"):
        add_station(DiagramBuilder(), s, "dynamic", "truth")
    s = load_scenario_text(FLAT.replace("[2.0, 4.0, 0.0]", "[9.0, 4.0, 0.0]"))
    with pytest.raises(ValueError, match=r"robot.start \[9.0, 4.0, 0.0\] is outside the terrain"):
        add_station(DiagramBuilder(), s, "kinematic", "truth")


@pytest.mark.timeout(300)
def test_tracked_kinematic_exploration_of_the_small_corridor_completes():
    from hexdrake.diagrams.exploration import build_exploration_diagram
    from hexdrake.runs.exploration import ExplorationRun
    from hexdrake.scenarios import load_scenario
    from hexdrake.systems.elevation_mapper_system import ElevationMapperSystem
    from hexdrake.systems.exploration_system import ExplorationSystem
    from hexdrake.systems.path_follower_system import PathFollowerSystem

    s = load_scenario("corridor-tracked-small")
    exp = build_exploration_diagram(s)
    # the stages are the hexapod's classes; only the plant, the sensor and the map input differ
    assert isinstance(exp.mapper, ElevationMapperSystem)
    assert isinstance(exp.explorer, ExplorationSystem)
    assert isinstance(exp.follower, PathFollowerSystem)
    assert exp.source == "lidar"  # the tracked platform's default source
    result = ExplorationRun(exp).run()
    m = result.metrics
    assert m["status"] == "complete" and m["coverage"] >= 0.95
    assert m["falls"] == 0 and m["untraversable_entries"] == 0
    assert m["map_rmse_m"] <= 0.05
    assert m["traversed_distance_m"] > 4.0
    assert exp.station.parts.deskewer.empty_sweeps == 0
    lidar = m["lidar"]  # metrics.json: the ray casting's and the registration's cost per sweep
    assert lidar["sweeps"] >= int(m["exploration_time_s"]) - 1 and lidar["empty_sweeps"] == 0
    # every sweep registered; one may be discarded by the fusion's gate (with the keyframed
    # local map, one of 33-35 on this corridor at 8cbf245's code)
    assert lidar["registered"] + lidar["discarded"] == lidar["sweeps"] and lidar["discarded"] <= 1
    assert lidar["cast_ms_per_sweep_mean"] > 0
    from hexdrake.localization.metrics import MetricsParams, evaluate
    from hexdrake.localization.trajectory import Trajectory

    ate = evaluate(Trajectory(*result.true_trajectory), Trajectory(*result.est_trajectory),
                   MetricsParams(align="none"))  # fmt: skip
    print(f"lidar odometry on the small corridor: ATE {ate['ate_t_rmse']:.4f} m")
    assert ate["ate_t_rmse"] < 0.05 and ate["track_lost"] == 0


def _run_dynamic(cmd, seconds: float):
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from hexdrake.diagrams.platforms import add_station

    s = load_scenario_text(FLAT)  # the platform's own contact step
    builder = DiagramBuilder()
    station = add_station(builder, s, "dynamic", "truth")
    src = builder.AddSystem(ConstantVectorSource(np.asarray(cmd, dtype=float)))
    builder.Connect(src.get_output_port(), station.velocity_command)
    builder.ExportOutput(station.X_WB_true, "X")
    d = builder.Build()
    sim = Simulator(d)
    ctx = sim.get_mutable_context()
    plant = station.parts.plant
    poses, odom = [], []
    for k in range(1, int(seconds / 0.1) + 1):
        sim.AdvanceTo(0.1 * k)
        X = d.GetOutputPort("X").Eval(ctx)
        R = X.rotation().matrix()
        poses.append([*X.translation(), math.atan2(R[1, 0], R[0, 0])])
        v = plant.GetVelocities(plant.GetMyContextFromRoot(ctx))
        odom.append(v[7:])  # after the floating base (6) and the LIDAR servo
    return station, np.array(poses), np.array(odom)


@pytest.mark.timeout(180)
def test_dynamic_tracks_drive_straight_at_the_commanded_speed():
    station, poses, wheels = _run_dynamic([0.4, 0.0], 3.0)
    p = station.parts.plant
    assert p.num_actuators() == 11  # ten wheel motors and the LIDAR servo
    # after spin-up (1 s) the body moves at the command within 5 %, straight and level
    speed = (poses[-1, 0] - poses[9, 0]) / 2.0
    assert speed == pytest.approx(0.4, rel=0.05)
    assert abs(poses[-1, 1] - 4.0) < 0.01 and abs(poses[-1, 3]) < 0.01
    assert poses[-1, 2] == pytest.approx(TrackedParams().wheel_radius, abs=0.01)
    # the wheel-speed controller holds every wheel at v / r
    assert wheels[-1] == pytest.approx(0.4 / TrackedParams().wheel_radius, rel=0.03)


@pytest.mark.timeout(180)
def test_dynamic_turn_in_place_skids_so_the_track_odometry_drifts():
    from hexdrake.locomotion.skid_steer import track_odometry

    p = TrackedParams()
    _, poses, wheels = _run_dynamic([0.0, 0.5], 3.0)
    true_rate = (poses[-1, 3] - poses[9, 3]) / 2.0
    odom_rate = np.mean([track_odometry(w, p)[1] for w in wheels[10:]])
    print(f"turn in place: true {true_rate:.3f} rad/s, track odometry {odom_rate:.3f} rad/s")
    assert np.linalg.norm(poses[-1, :2] - [2.0, 4.0]) < 0.05  # it turns on the spot
    assert 0.1 < true_rate < 0.5  # it turns, slower than commanded: the tracks skid
    assert odom_rate > 1.2 * true_rate  # and the no-slip odometry over-reports the turn


def _climb(tmp_path, terrain: str, start_x: float, seconds: float):
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from hexdrake.diagrams.platforms import add_station

    s = load_scenario_text(
        f"terrain: {terrain}\nrobot: {{platform: tracked, start: [{start_x}, 1.5, 0.0]}}\n",
        base_dir=str(tmp_path),  # the platform's own contact step
    )  # fmt: skip
    builder = DiagramBuilder()
    station = add_station(builder, s, "dynamic", "truth")
    src = builder.AddSystem(ConstantVectorSource(np.array([0.3, 0.0])))
    builder.Connect(src.get_output_port(), station.velocity_command)
    builder.ExportOutput(station.X_WB_true, "X")
    d = builder.Build()
    sim = Simulator(d)
    sim.AdvanceTo(seconds)
    return d.GetOutputPort("X").Eval(sim.get_context()).translation(), s


@pytest.mark.timeout(300)
@pytest.mark.parametrize("step, climbs", [(0.10, True), (0.25, False)])
def test_dynamic_robot_climbs_the_stated_step_and_stops_at_a_higher_one(tmp_path, step, climbs):
    h = np.zeros((240, 120))
    h[120:, :] = step  # a step across the way at x = 3 m
    np.save(tmp_path / "step.npy", h)
    p, s = _climb(tmp_path, "{heightfield: step.npy, resolution: 0.025}", 2.0, 6.0)
    r, half = TrackedParams().wheel_radius, TrackedParams().wheel_x()[0]
    assert s.mapping.max_step == 0.10  # the platform's g_max: the step it is tested to climb
    on_top = p[0] - half > 3.0 and p[2] == pytest.approx(step + r, abs=0.015)
    assert on_top == climbs, p


@pytest.mark.timeout(300)
def test_dynamic_robot_climbs_the_stated_slope(tmp_path):
    p, s = _climb(tmp_path, "{kind: ramp, size: [8.0, 3.0], ramp: {slope_deg: 30.0, "
                  "approach: 1.0, height: 1.0}}", 0.5, 10.0)  # fmt: skip
    # up the 1 m rise of the 30 deg ramp onto the plateau
    assert s.mapping.max_slope_deg == 30.0
    assert p[2] == pytest.approx(1.0 + TrackedParams().wheel_radius, abs=0.015)
