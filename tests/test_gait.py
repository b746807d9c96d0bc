import numpy as np
import pytest

from hexdrake.locomotion.gait import (
    GaitState,
    TripodGait,
    ground_point_in_body,
    swing_height,
    unicycle_displacement,
)
from hexdrake.locomotion.geometry import LEG_NAMES, PHANTOMX, TRIPOD_A, TRIPOD_B
from hexdrake.locomotion.kinematics import body_to_leg, leg_ik_unchecked
from hexdrake.locomotion.params import GaitParams

DT = 0.01


def _run(gait, command, seconds, state=None):
    state = state or gait.initial_state()
    states = []
    for _ in range(int(round(seconds / DT))):
        state = gait.step(state, command, DT)
        states.append(state)
    return states


def _idx(names):
    return [LEG_NAMES.index(n) for n in names]


def test_tripods_alternate_and_duty_factor():
    gait = TripodGait(GaitParams())
    phases = np.linspace(0.0, 1.0, 1200, endpoint=False)
    stance = np.array([gait.in_stance(ph) for ph in phases])
    a, b = _idx(TRIPOD_A), _idx(TRIPOD_B)
    # Legs of one tripod move together, the two tripods are in anti-phase.
    assert np.all(stance[:, a] == stance[:, [a[0]]])
    assert np.all(stance[:, b] == stance[:, [b[0]]])
    assert np.all(stance[:, a[0]] != stance[:, b[0]])
    np.testing.assert_allclose(stance.mean(axis=0), 0.5, atol=1e-3)
    slow = TripodGait(GaitParams(duty_factor=0.75))
    stance = np.array([slow.in_stance(ph) for ph in phases])
    np.testing.assert_allclose(stance.mean(axis=0), 0.75, atol=1e-3)
    assert np.all(stance.sum(axis=1) >= 3)  # never fewer than three feet down


def test_foot_heights_and_swing_apex():
    p = GaitParams(step_height=0.05, ramp_time=0.0)
    gait = TripodGait(p)
    states = _run(gait, [0.1, 0.0], 3 * p.cycle_time)
    z = np.array([s.feet_B[:, 2] for s in states])
    stance = np.array([gait.in_stance(s.phase) for s in states])
    np.testing.assert_allclose(z[stance], gait.stance_z, atol=1e-12)
    assert np.all(z[~stance] >= gait.stance_z - 1e-12)
    np.testing.assert_allclose(z.max(axis=0), gait.stance_z + p.step_height, atol=2e-4)
    np.testing.assert_allclose(
        swing_height(np.array([0.0, 0.5, 1.0]), 0.05), [0, 0.05, 0], atol=1e-15
    )
    np.testing.assert_allclose(gait.stance_z, -p.stance_height + PHANTOMX.foot_radius)


def test_unicycle_closed_form():
    np.testing.assert_allclose(unicycle_displacement(0.1, 0.0, 2.0), [0.2, 0.0])
    # Quarter circle of radius v / w.
    d = unicycle_displacement(0.2, np.pi / 2, 1.0)
    np.testing.assert_allclose(d, [0.2 / (np.pi / 2), 0.2 / (np.pi / 2)], atol=1e-12)
    # A ground point seen from a body turning in place rotates the other way.
    p = ground_point_in_body(np.array([1.0, 0.0]), 0.0, np.pi / 2, 1.0)
    np.testing.assert_allclose(p, [0.0, -1.0], atol=1e-12)


@pytest.mark.parametrize("command", [[0.1, 0.0], [0.0, 0.3], [0.08, -0.2]])
def test_stance_feet_stay_fixed_in_the_world(command):
    """Integrate the body with the commanded twist: a stance foot must not move in the world."""
    p = GaitParams(ramp_time=0.0)
    gait = TripodGait(p)
    v, w = command
    state = gait.initial_state()
    x = y = yaw = 0.0
    prev_world, prev_stance = None, None
    for _ in range(int(2 * p.cycle_time / DT)):
        state = gait.step(state, command, DT)
        d = unicycle_displacement(v, w, DT)
        x += np.cos(yaw) * d[0] - np.sin(yaw) * d[1]
        y += np.sin(yaw) * d[0] + np.cos(yaw) * d[1]
        yaw += w * DT
        c, s = np.cos(yaw), np.sin(yaw)
        world = state.feet_B[:, :2] @ np.array([[c, s], [-s, c]]) + [x, y]
        stance = gait.in_stance(state.phase)
        if prev_world is not None:
            both = stance & prev_stance
            np.testing.assert_allclose(world[both], prev_world[both], atol=1e-9)
        prev_world, prev_stance = world, stance


def test_stride_length_matches_command():
    p = GaitParams(ramp_time=0.0)
    gait = TripodGait(p)
    states = _run(gait, [0.1, 0.0], 2 * p.cycle_time)
    x = np.array([s.feet_B[:, 0] for s in states[len(states) // 2 :]])
    stride = x.max(axis=0) - x.min(axis=0)
    np.testing.assert_allclose(stride, 0.1 * p.duty_factor * p.cycle_time, atol=1e-3)


def test_smooth_start_and_stop_in_place():
    p = GaitParams()
    gait = TripodGait(p)
    states = _run(gait, [0.1, 0.0], 3.0)
    v = np.array([s.command[0] for s in states])
    rate = p.max_forward_speed / p.ramp_time
    assert np.all(np.diff(v) <= rate * DT + 1e-12)
    assert v[0] < 0.1 and v[-1] == pytest.approx(0.1)
    states = _run(gait, [0.0, 0.0], 3.0, states[-1])
    last = states[-1]
    assert not last.walking
    np.testing.assert_allclose(last.feet_B, gait.neutral_B, atol=p.stop_tolerance)
    # Standing still: further steps change nothing.
    again = gait.step(last, [0.0, 0.0], DT)
    np.testing.assert_allclose(again.to_vector(), last.to_vector())


def test_turning_in_place_rotates_feet_about_the_centre():
    p = GaitParams(ramp_time=0.0)
    gait = TripodGait(p)
    states = _run(gait, [0.0, 0.3], 2 * p.cycle_time)
    for s in states:
        stance = gait.in_stance(s.phase)
        r = np.linalg.norm(s.feet_B[stance, :2], axis=1)
        np.testing.assert_allclose(r, np.linalg.norm(gait.neutral_B[stance, :2], axis=1))


@pytest.mark.parametrize("command", [[0.1, 0.0], [0.0, 0.3], [0.12, 0.0], [0.0, -0.5]])
def test_joint_speeds_within_servo_speed(command):
    """Nominal and full single-axis commands stay within the AX-12A's 59 rpm."""
    p = GaitParams()
    gait = TripodGait(p)
    states = _run(gait, command, 3.0)
    q = np.array([gait.joint_targets(s) for s in states])
    assert np.abs(np.diff(q, axis=0)).max() / DT < PHANTOMX.servo_speed


def test_feet_stay_reachable_at_full_command():
    p = GaitParams()
    gait = TripodGait(p)
    for command in ([p.max_forward_speed, p.max_yaw_rate], [-p.max_forward_speed, -p.max_yaw_rate]):
        for s in _run(gait, command, 3.0):
            _, ok = leg_ik_unchecked(body_to_leg(s.feet_B))
            assert ok.all()
        q = np.array([gait.joint_targets(s) for s in _run(gait, command, 3.0)])
        assert np.all(q >= PHANTOMX.lower_limits - 1e-9)
        assert np.all(q <= PHANTOMX.upper_limits + 1e-9)


def test_state_vector_round_trip_and_bad_input():
    gait = TripodGait(GaitParams())
    s = _run(gait, [0.1, 0.1], 0.7)[-1]
    back = GaitState.from_vector(s.to_vector())
    np.testing.assert_allclose(back.to_vector(), s.to_vector())
    with pytest.raises(ValueError, match="finite"):
        gait.step(s, [np.nan, 0.0], DT)
    with pytest.raises(ValueError, match="duty_factor"):
        TripodGait(GaitParams(duty_factor=0.3))
    with pytest.raises(ValueError, match="out of reach"):
        TripodGait(GaitParams(stance_width=0.5))
    # Commands are clipped to the gait's range.
    np.testing.assert_allclose(gait.clip_command([1.0, -5.0]), [0.12, -0.5])


def test_stub_reflex_raises_a_blocked_swing_foot():
    p = GaitParams(ramp_time=0.0)
    gait = TripodGait(p)
    s = gait.initial_state()
    for _ in range(int(0.35 * p.cycle_time / DT)):  # tripod B mid-swing
        s = gait.step(s, [0.1, 0.0], DT)
    swing = ~gait.in_stance(s.phase)
    measured = s.feet_B.copy()
    measured[swing, 0] -= 0.03  # held back by a block's side
    free = gait.step(s, [0.1, 0.0], DT, feet_measured_B=s.feet_B)
    stubbed = gait.step(s, [0.1, 0.0], DT, feet_measured_B=measured)
    assert np.all(stubbed.stub[swing] == 1.0) and np.all(stubbed.stub[~swing] == 0.0)
    assert np.all(free.stub == 0.0)
    lift = stubbed.feet_B[swing, 2] - free.feet_B[swing, 2]
    profile = swing_height(gait.swing_sigma(free.phase)[swing], 1.0, p.swing_rise_fraction)
    np.testing.assert_allclose(lift, p.stub_lift * profile, atol=1e-12)
    # The reflex ends with the swing.
    for _ in range(int(0.5 * p.cycle_time / DT)):
        stubbed = gait.step(stubbed, [0.1, 0.0], DT)
    assert np.all(stubbed.stub[gait.in_stance(stubbed.phase)] == 0.0)
