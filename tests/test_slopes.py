"""The robot on slopes (issue 16): the dynamic hexapod walks across a 12 deg ramp, refuses a
30 deg one (the map's slope filter before it steps on it; the tilt guard if it is driven there
anyway) and never falls."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from hexdrake.scenarios import load_scenario_text


def ramp_scenario(slope_deg: float, height: float = 0.5, extra: str = "") -> object:
    return load_scenario_text(
        f"""name: ramp{slope_deg:g}
terrain:
  kind: ramp
  size: [6.0, 3.0]
  ramp: {{slope_deg: {slope_deg}, approach: 1.5, height: {height}}}
robot:
  start: [0.75, 1.5, 0.0]
simulation:
  time_step: 0.004
time_limit_s: 400
{extra}"""
    )


def drive_up_the_ramp(slope_deg: float, duration: float, tilt_stop_deg: float = 25.0):
    """The follower driven along a fixed path straight up the ramp (no map), truth pose."""
    from hexdrake.diagrams.hexapod import add_hexapod_station
    from hexdrake.planning.params import FollowerParams
    from hexdrake.systems.path_follower_system import PathFollowerSystem
    from hexdrake.systems.reference_localization import TruePose

    s = ramp_scenario(slope_deg, height=1.0)
    builder = DiagramBuilder()
    station = add_hexapod_station(builder, s)
    true_pose = builder.AddSystem(TruePose(station.body.index()))
    builder.Connect(station.plant.get_body_poses_output_port(), true_pose.get_input_port(0))
    follower = builder.AddSystem(PathFollowerSystem(FollowerParams(tilt_stop_deg=tilt_stop_deg)))
    path = np.array([[0.75, 1.5], [4.5, 1.5]])
    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(path)))
    builder.Connect(source.get_output_port(), follower.GetInputPort("path"))
    builder.Connect(true_pose.get_output_port(0), follower.GetInputPort("pose_estimate"))
    builder.Connect(
        follower.GetOutputPort("velocity_command"), station.gait.GetInputPort("velocity_command")
    )
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    pctx = station.plant.GetMyContextFromRoot(ctx)
    rows = []
    for t in np.arange(0.25, duration + 1e-9, 0.25):
        sim.AdvanceTo(t)
        X = station.plant.EvalBodyPoseInWorld(pctx, station.body)
        rpy = RollPitchYaw(X.rotation()).vector()
        rows.append((t, *X.translation(), *rpy))
    guard = follower.tilt_guard(follower.GetMyContextFromRoot(ctx))
    return np.array(rows), guard


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_tilt_guard_stops_the_robot_driven_up_a_30_deg_ramp_and_backs_it_off():
    rows, guard = drive_up_the_ramp(30.0, 40.0)
    tilt = np.rad2deg(np.max(np.abs(rows[:, 4:6]), axis=1))
    assert guard.events >= 1 and len(guard.alarm) == 4  # it refused the goal and holds
    assert tilt.max() < 45.0  # never fell
    x_alarm = guard.alarm[0]
    assert 1.4 < x_alarm < 2.0  # at the ramp's foot (1.5 m)
    assert rows[-1, 1] < x_alarm - 0.2  # and backed off down the way it came
    assert tilt[-1] < 10.0  # standing level on the approach again


def explore(scenario, fidelity="dynamic"):
    from hexdrake.diagrams.exploration import build_exploration_diagram
    from hexdrake.runs.exploration import ExplorationRun

    result = ExplorationRun(
        build_exploration_diagram(scenario, fidelity=fidelity, source="truth")
    ).run()
    return result.metrics, result.true_trajectory[1]


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("slope_deg", [12.0, 30.0])
def test_the_dynamic_robot_walks_across_a_12_deg_slope_and_refuses_a_30_deg_one(slope_deg):
    """12 deg, not the issue's 15: turning in place on 13.75 deg rocks the body by 30 deg and
    on 15 deg threw it over in an exploration (docs/robot.md), so the map refuses 15 deg."""
    s = ramp_scenario(slope_deg)
    m, p = explore(s)
    foot = s.terrain.ramp.approach
    plateau = foot + s.terrain.ramp.height / np.tan(np.radians(slope_deg))
    assert m["status"] == "complete" and m["falls"] == 0 and m["untraversable_entries"] == 0
    # (the 30 deg world's reachable area is the 1.9 m^2 approach; the patch the robot stood on
    # at the start, 0.26 m^2 its camera never saw, is a seventh of it)
    assert m["coverage"] >= (0.9 if slope_deg < 20 else 0.8)
    if slope_deg < 20:  # up the ramp, most of the way: the plateau is seen from there
        assert p[:, 0].max() > foot + 0.5 * (plateau - foot)
    else:
        assert p[:, 0].max() < foot + 0.1  # never set foot on it: the map refused it


def dem_scenario(tmp_path, relief_m: float = 0.2) -> object:
    """A terrain of real slopes: matplotlib's Jacksboro fault DEM scaled to 5 x 5 m with
    `relief_m` of relief (up to 24 deg at the footprint's scale; 9 % of what eq. (24) alone
    calls reachable is steeper than the gait holds), closed by a 15 cm border wall; the start on
    a level patch."""
    from matplotlib import cbook

    from hexdrake.terrain.dem import dem_to_heightfield_array

    e = cbook.get_sample_data("jacksboro_fault_dem.npz")["elevation"]
    z = dem_to_heightfield_array(e, 5.0, 0.025, relief_m=relief_m)
    n = 6
    z[:n, :] = z[-n:, :] = z[:, :n] = z[:, -n:] = z.max() + 0.5
    np.save(tmp_path / "heights.npy", z)
    (tmp_path / "dem.yaml").write_text(
        """name: dem-slopes
terrain:
  heightfield: heights.npy
  resolution: 0.025
robot:
  start: [0.6, 1.8, 0.0]
simulation:
  time_step: 0.004
time_limit_s: 1200
"""
    )
    from hexdrake.scenarios import load_scenario

    return load_scenario(str(tmp_path / "dem.yaml"))


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_a_dem_terrain_with_real_slopes_explores_to_completion_without_falling(tmp_path):
    from hexdrake.evaluation.exploration import reachable_cells, truth_grid

    s = dem_scenario(tmp_path)
    m, p = explore(s)
    assert m["status"] == "complete" and m["falls"] == 0
    assert m["untraversable_entries"] == 0 and m["coverage"] >= 0.9
    # eq. (24) alone would have sent it onto slopes the gait does not hold
    from hexdrake.terrain.generators import make_terrain

    t24 = truth_grid(make_terrain(s.terrain, s.base_dir), 0.075, 0.08)
    r24 = reachable_cells(t24, s.robot.start[:2], 0.25)
    assert r24.sum() * 0.075**2 > 1.15 * m["reachable_area_m2"]
