"""Short dynamic walks (a few simulated seconds): the hexapod really walks in Drake."""

import numpy as np
import pytest

from hexdrake.runs.walk import simulate_walk
from hexdrake.scenarios import load_scenario


@pytest.mark.timeout(300)
def test_walks_forward_on_flat_ground():
    m, station = simulate_walk(load_scenario("flat"), [0.1, 0.0], 4.0)
    assert not m["fell"]
    # 0.5 s ramp, then 0.1 m/s: about 0.375 m if the feet do not slip.
    assert 0.3 < m["forward_m"] < 0.45
    assert abs(m["lateral_drift_m"]) < 0.03
    assert abs(m["yaw_change_rad"]) < 0.05
    assert m["min_body_clearance_m"] > 0.05
    assert station.plant.num_actuators() == 18


@pytest.mark.timeout(300)
def test_turns_in_place():
    m, _ = simulate_walk(load_scenario("flat"), [0.0, 0.3], 4.0)
    assert not m["fell"]
    assert m["yaw_change_rad"] == pytest.approx(0.3 * 3.75, rel=0.2)  # ramp: 0.25 s lost
    assert m["distance_m"] < 0.05


@pytest.mark.timeout(300)
def test_walks_over_blocks_without_falling():
    scenario = load_scenario("blocks")
    assert scenario.terrain.kind == "blocks"
    m, station = simulate_walk(scenario, [0.1, 0.0], 4.0)
    heights = station.terrain.heights
    assert heights.max() - heights.min() >= 0.04  # there really are blocks
    assert not m["fell"]
    assert m["forward_m"] > 0.2
    assert np.isfinite(m["real_time_factor"])


def test_bad_command_is_refused():
    with pytest.raises(ValueError, match="v_cmd"):
        simulate_walk(load_scenario("flat"), [0.1], 1.0)
    with pytest.raises(ValueError, match="duration"):
        simulate_walk(load_scenario("flat"), [0.1, 0.0], 0.0)


def test_walk_metrics_closed_form():
    from hexdrake.locomotion.walk_metrics import WalkSamples, walk_metrics

    t = np.linspace(0.0, 10.0, 101)
    yaw0 = np.pi / 2  # walking along +y
    p = np.column_stack([0.01 * t, 0.1 * t, np.full_like(t, 0.11)])  # 0.1 m/s, drifting right
    yaw = yaw0 + np.linspace(0.0, 4 * np.pi, 101)  # two full turns: unwrapped
    rpy = np.column_stack([np.zeros_like(t), np.zeros_like(t), np.angle(np.exp(1j * yaw))])
    s = WalkSamples(t, p, rpy, np.full_like(t, 0.08), np.zeros(101, dtype=bool))
    m = walk_metrics(s)
    assert m["distance_m"] == pytest.approx(np.hypot(0.1, 1.0))
    assert m["forward_m"] == pytest.approx(1.0)
    assert m["lateral_drift_m"] == pytest.approx(-0.1)  # +x is to the right of +y
    assert m["mean_speed_mps"] == pytest.approx(np.hypot(0.1, 1.0) / 10.0)
    assert m["yaw_change_rad"] == pytest.approx(4 * np.pi)
    assert m["fell"] is False and m["min_body_clearance_m"] == pytest.approx(0.08)
    rpy[50, 1] = np.deg2rad(50.0)  # pitched past 45 deg once
    assert walk_metrics(WalkSamples(t, p, rpy, s.clearance, s.body_contact))["fell"] is True
    contact = np.zeros(101, dtype=bool)
    contact[3] = True  # the belly touched the ground once
    assert walk_metrics(WalkSamples(t, p, s.rpy, s.clearance, contact))["fell"] is True
    with pytest.raises(ValueError, match="p_WB"):
        WalkSamples(t, p[:, :2], rpy, s.clearance, s.body_contact)


def test_station_leaves_the_attitude_input_to_an_estimator():
    from pydrake.systems.framework import DiagramBuilder

    from hexdrake.diagrams.hexapod import add_hexapod_station

    builder = DiagramBuilder()
    station = add_hexapod_station(builder, load_scenario("flat"), true_attitude=False)
    names = {s.get_name() for s in builder.GetSystems()}
    assert "body_attitude" not in names and "servo_angles" in names
    # velocity_command and body_quaternion are the caller's to connect.
    builder.ExportInput(station.gait.GetInputPort("velocity_command"), "velocity_command")
    builder.ExportInput(station.gait.GetInputPort("body_quaternion"), "body_quaternion")
    diagram = builder.Build()
    assert diagram.HasInputPort("velocity_command") and diagram.HasInputPort("body_quaternion")
