import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from hexdrake.locomotion.gait import TripodGait
from hexdrake.locomotion.geometry import LEG_NAMES
from hexdrake.locomotion.params import GaitParams
from hexdrake.systems.gait_controller import GaitController


def _sim(controller, command, quaternion=None):
    simulator = Simulator(controller)
    context = simulator.get_mutable_context()
    controller.GetInputPort("velocity_command").FixValue(context, np.asarray(command, float))
    if quaternion is not None:
        controller.GetInputPort("body_quaternion").FixValue(context, np.asarray(quaternion, float))
    simulator.Initialize()
    return simulator, context


def test_ports_and_standing_output():
    controller = GaitController(GaitParams())
    assert controller.GetInputPort("velocity_command").size() == 2
    assert controller.GetOutputPort("desired_state").size() == 36
    context = controller.CreateDefaultContext()
    controller.GetInputPort("velocity_command").FixValue(context, [0.0, 0.0])
    x = controller.GetOutputPort("desired_state").Eval(context)
    gait = TripodGait(GaitParams())
    np.testing.assert_allclose(x[:18], gait.joint_targets(gait.initial_state()))
    np.testing.assert_allclose(x[18:], 0.0)
    feet = controller.GetOutputPort("foot_targets_B").Eval(context).reshape(6, 3)
    np.testing.assert_allclose(feet, gait.neutral_B)
    # Phase 0: tripod A (lf, rm, lr) stands, tripod B is about to lift.
    stance = controller.GetOutputPort("stance").Eval(context)
    assert stance.tolist() == [1.0, 0.0, 1.0, 0.0, 1.0, 0.0]


def test_output_follows_the_pure_gait_open_loop():
    p = GaitParams()
    controller = GaitController(p)
    simulator, context = _sim(controller, [0.1, 0.05])
    t_end = 1.0
    simulator.AdvanceTo(t_end)
    # The periodic update ran at t = 0, 0.01, ..., 0.99 (the one at t_end comes with the next
    # step).
    gait = TripodGait(p)
    s = gait.initial_state()
    q_prev = gait.joint_targets(s)
    n = int(round(t_end / p.control_period))
    for _ in range(n):
        q_prev = gait.joint_targets(s)
        s = gait.step(s, [0.1, 0.05], p.control_period)
    q = gait.joint_targets(s)
    x = controller.GetOutputPort("desired_state").Eval(context)
    np.testing.assert_allclose(x[:18], q, atol=1e-12)
    np.testing.assert_allclose(x[18:], (q - q_prev) / p.control_period, atol=1e-9)
    stance = controller.GetOutputPort("stance").Eval(context)
    assert stance.sum() == 3  # tripod with duty factor 0.5: three feet down
    phase = controller.GetOutputPort("gait_phase").Eval(context)[0]
    assert phase == pytest.approx(np.mod(n * p.control_period / p.cycle_time, 1.0))


def test_levelling_lowers_the_front_feet_when_the_nose_dips():
    controller = GaitController(GaitParams(heading_gain=0.0))
    pitch = 0.1  # nose down
    q_WB = [np.cos(pitch / 2), 0.0, np.sin(pitch / 2), 0.0]
    simulator, context = _sim(controller, [0.0, 0.0], q_WB)
    simulator.AdvanceTo(0.5)
    feet = controller.GetOutputPort("foot_targets_B").Eval(context).reshape(6, 3)
    front = [LEG_NAMES.index("lf"), LEG_NAMES.index("rf")]
    rear = [LEG_NAMES.index("lr"), LEG_NAMES.index("rr")]
    assert np.all(feet[front, 2] < feet[rear, 2] - 0.01)  # front legs extend


def test_heading_hold_turns_back_to_the_reference():
    p = GaitParams(level_gain=0.0, ramp_time=0.0, heading_gain=1.0)
    gait = TripodGait(p)
    dt = p.control_period
    s = gait.step(gait.initial_state(), [0.0, 0.1], dt, np.zeros(3))  # reference: yaw 0
    assert s.yaw_ref_valid and s.yaw_ref == pytest.approx(0.1 * dt)
    # The body has turned 0.2 rad further than commanded: the driver turns back at
    # w = 0.1 + 1.0 * (0.1 dt - 0.2) rad/s, so ground-fixed stance feet turn by -w dt.
    nxt = gait.step(s, [0.0, 0.1], dt, np.array([0.0, 0.0, 0.2]))
    w = 0.1 + (0.1 * dt - 0.2)
    both = gait.in_stance(s.phase) & gait.in_stance(nxt.phase)
    turn = np.arctan2(nxt.feet_B[both, 1], nxt.feet_B[both, 0]) - np.arctan2(
        s.feet_B[both, 1], s.feet_B[both, 0]
    )
    np.testing.assert_allclose(turn, -w * dt, atol=1e-12)
    # The controller system wires the same loop from its body_quaternion input.
    controller = GaitController(p)
    simulator, context = _sim(controller, [0.1, 0.0], [1.0, 0.0, 0.0, 0.0])
    simulator.AdvanceTo(0.3)
    assert np.all(np.isfinite(controller.GetOutputPort("desired_state").Eval(context)))


def test_bad_command_is_refused():
    controller = GaitController(GaitParams())
    simulator, context = _sim(controller, [np.nan, 0.0])
    with pytest.raises(ValueError, match="finite"):
        simulator.AdvanceTo(0.05)
