"""KinematicHexapod through its ports: the body follows the commanded unicycle over the terrain
surface, tilted to the support plane, with the plant's positions for the geometry."""

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator

from hexdrake.diagrams.hexapod import HEXAPOD_SDF
from hexdrake.locomotion.gait import TripodGait
from hexdrake.locomotion.kinematic_walker import KinematicWalker, body_pose_on_terrain
from hexdrake.locomotion.params import GaitParams
from hexdrake.systems.kinematic_hexapod import KinematicHexapod


def make(height_at, start=(0.0, 0.0, 0.0)):
    plant = MultibodyPlant(0.0)
    model = Parser(plant).AddModels(str(HEXAPOD_SDF))[0]
    plant.Finalize()
    body = plant.GetBodyByName("body", model)
    walker = KinematicWalker(TripodGait(GaitParams()), height_at)
    system = KinematicHexapod(walker, plant, model, body, start, 0.02)
    return system, plant, body


def run(system, command, duration):
    ctx = system.CreateDefaultContext()
    system.GetInputPort("velocity_command").FixValue(ctx, np.asarray(command, float))
    sim = Simulator(system, ctx)
    sim.AdvanceTo(duration)
    return ctx


def flat(x, y):
    return np.zeros(np.broadcast(x, y).shape)


def test_walks_forward_at_the_commanded_speed_on_flat_ground():
    system, _, _ = make(flat, start=(1.0, 2.0, np.pi / 2))
    ctx = run(system, [0.1, 0.0], 10.0)
    X = system.GetOutputPort("X_WB_true").Eval(ctx)
    p = X.translation()
    # Facing +y: it moved along y, less what the gait's start ramp costs.
    g = GaitParams()
    t_r = g.ramp_time * 0.1 / g.max_forward_speed
    assert p[0] == pytest.approx(1.0, abs=1e-6)
    assert p[1] - 2.0 == pytest.approx(0.1 * (10.0 - t_r / 2), abs=0.005)
    assert p[2] == pytest.approx(GaitParams().stance_height, abs=1e-9)
    assert X.rotation().ToRollPitchYaw().yaw_angle() == pytest.approx(np.pi / 2, abs=1e-9)


def test_turns_in_place():
    system, _, _ = make(flat)
    ctx = run(system, [0.0, 0.3], 5.0)
    X = system.GetOutputPort("X_WB_true").Eval(ctx)
    assert np.allclose(X.translation()[:2], 0.0, atol=1e-9)
    # The gait ramps the yaw rate at max_yaw_rate / ramp_time: 0.3 rad/s is reached after t_r.
    g = GaitParams()
    t_r = g.ramp_time * 0.3 / g.max_yaw_rate
    assert X.rotation().ToRollPitchYaw().yaw_angle() == pytest.approx(
        0.3 * (5.0 - t_r / 2), abs=0.01
    )


def test_body_tilts_to_the_slope():
    slope = 0.1

    def ramp(x, y):
        return slope * np.asarray(x) + 0.0 * np.asarray(y)

    R, p = body_pose_on_terrain(2.0, 0.0, 0.0, TripodGait().neutral_B[:, :2], ramp, 0.1)
    x_axis = R[:, 0]
    assert np.degrees(np.arctan2(x_axis[2], x_axis[0])) == pytest.approx(
        np.degrees(np.arctan(slope)), abs=1e-6
    )
    assert p[2] == pytest.approx(slope * 2.0 + 0.1, abs=1e-9)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)


def test_q_output_poses_the_plant_like_the_pose_output():
    system, plant, body = make(flat, start=(0.5, -0.5, 0.3))
    ctx = run(system, [0.1, 0.1], 2.0)
    q = system.GetOutputPort("q").Eval(ctx)
    assert q.shape == (plant.num_positions(),)
    pc = plant.CreateDefaultContext()
    plant.SetPositions(pc, q)
    X_plant = plant.EvalBodyPoseInWorld(pc, body)
    X = system.GetOutputPort("X_WB_true").Eval(ctx)
    assert X_plant.IsNearlyEqualTo(X, 1e-9)
