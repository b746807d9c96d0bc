"""Short dynamic walks (a few simulated seconds): the hexapod really walks in Drake."""

import numpy as np
import pytest

from hexdrake.diagrams.hexapod import simulate_walk
from hexdrake.scenarios import load_scenario


def test_walks_forward_on_flat_ground():
    m, station = simulate_walk(load_scenario("flat"), [0.1, 0.0], 4.0)
    assert not m["fell"]
    # 0.5 s ramp, then 0.1 m/s: about 0.375 m if the feet do not slip.
    assert 0.3 < m["forward_m"] < 0.45
    assert abs(m["lateral_drift_m"]) < 0.03
    assert abs(m["yaw_change_rad"]) < 0.05
    assert m["min_body_clearance_m"] > 0.05
    assert station.plant.num_actuators() == 18


def test_turns_in_place():
    m, _ = simulate_walk(load_scenario("flat"), [0.0, 0.3], 4.0)
    assert not m["fell"]
    assert m["yaw_change_rad"] == pytest.approx(0.3 * 3.75, rel=0.2)  # ramp: 0.25 s lost
    assert m["distance_m"] < 0.05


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
