"""Scan-to-map registration (hexdrake.localization.map_registration) on ray-cast clouds of known
terrains: a scan placed with a known pose error must be shifted back by that error, flat ground
must not move the pose sideways, and a straight step only across itself."""

import numpy as np
import pytest

from hexdrake.localization.map_registration import (
    DriftCorrection,
    RegistrationResult,
    register_scan,
)
from hexdrake.localization.params import MapRegistrationParams
from hexdrake.mapping import ElevationMap, MapParams
from hexdrake.mapping.synthetic import camera_rotation, depth_cloud

PITCH = np.radians(14.6)  # the hexapod's RGB-D pitch (docs/robot.md)


def blocks(x, y):
    """Bumps and 12 cm blocks whose edges do not fall on the 7.5 cm map lattice."""
    x, y = np.asarray(x), np.asarray(y)
    waves = 0.03 * np.sin(6.1 * x + 0.3) * np.cos(5.3 * y)
    on = ((np.floor((x - 0.031) / 0.45) + 2 * np.floor((y + 0.017) / 0.45)) % 3) == 0
    return waves + 0.12 * on


def flat(x, y):
    return np.zeros(np.broadcast(np.asarray(x), np.asarray(y)).shape)


STEP_DIR = np.array([np.cos(0.35), np.sin(0.35)])  # the step's edge runs along this


def step(x, y):
    """A straight 15 cm step at 20 deg to the lattice (an edge along a lattice row is seen only
    in whole cells: its cells flip all at once)."""
    across = -np.asarray(x) * STEP_DIR[1] + np.asarray(y) * STEP_DIR[0]
    return np.where(across > 0.52, 0.15, 0.0)


def build_map(height, views):
    m = ElevationMap(MapParams())
    for x, y, yaw in views:
        p_WC = np.array([x, y, 0.35])
        R = camera_rotation(yaw, PITCH)
        m.insert(depth_cloud(p_WC, R, 60_000, height), p_WC, R_WC=R, robot_position_W=p_WC)
    m.process([views[0][0], views[0][1]])
    return m.dense(-3.0, -4.0, 6.0, 4.0)


def scan(height, robot, yaw, error=(0.0, 0.0, 0.0, 0.0)):
    """The cloud of a camera on the robot, placed in the world with the pose error
    (dyaw about the robot, dx, dy, dz) that a drifting odometry would add."""
    p_WC = np.array([robot[0], robot[1], 0.35])
    pts = depth_cloud(p_WC, camera_rotation(yaw, PITCH), 60_000, height)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    th, dx, dy, dz = error
    c, s = np.cos(th), np.sin(th)
    q = pts.copy()
    q[:, :2] = (pts[:, :2] - robot) @ np.array([[c, -s], [s, c]]).T + robot + [dx, dy]
    q[:, 2] += dz
    sensor = np.r_[robot + [dx, dy], 0.35 + dz]
    return q, sensor, np.r_[robot + [dx, dy], 0.25 + dz]


def register(layers, q, sensor, robot, **kw):
    params = MapRegistrationParams(**kw)
    return register_scan(
        q, sensor, robot, layers.elevation, layers.variance, layers.origin, layers.resolution,
        params,
    )  # fmt: skip


@pytest.fixture(scope="module")
def blocks_map():
    return build_map(blocks, [(0.0, 0.0, 0.0), (0.5, 0.2, 0.3), (1.0, -0.2, -0.3)])


def test_no_error_no_shift(blocks_map):
    q, sensor, robot = scan(blocks, np.array([1.0, 0.1]), 0.1)
    r = register(blocks_map, q, sensor, robot)
    assert r.ok
    assert np.hypot(*r.shift[1:]) < 0.015
    assert abs(r.shift[0]) < 0.005
    assert abs(r.dz) < 0.005


def shifted(q, robot, shift):
    """Points moved by a registration shift (dyaw about the robot, then dx, dy)."""
    c, s = np.cos(shift[0]), np.sin(shift[0])
    out = q.copy()
    out[:, :2] = (q[:, :2] - robot[:2]) @ np.array([[c, -s], [s, c]]).T + robot[:2] + shift[1:]
    return out


@pytest.mark.parametrize(
    "error",
    [(0.0, 0.06, -0.04, 0.02), (0.0, -0.12, 0.09, 0.0), (0.015, -0.05, 0.03, -0.01)],
)
def test_known_pose_error_is_undone(blocks_map, error):
    truth, _, _ = scan(blocks, np.array([1.0, 0.1]), 0.1)
    q, sensor, robot = scan(blocks, np.array([1.0, 0.1]), 0.1, error)
    r = register(blocks_map, q, sensor, robot)
    assert r.ok and r.cost < r.cost_zero
    # The scan moved by the measured shift lies where the true scan does. (A small yaw and a
    # sideways shift look alike through a 87 deg camera, so the test is on the points.)
    before = np.sqrt(np.mean(np.sum((q[:, :2] - truth[:, :2]) ** 2, axis=1)))
    after = np.sqrt(np.mean(np.sum((shifted(q, robot, r.shift)[:, :2] - truth[:, :2]) ** 2, 1)))
    assert before > 0.05
    assert after < min(0.5 * before, 0.035)  # cells are 7.5 cm: a few cm is the floor
    assert r.dz == pytest.approx(error[3], abs=0.004)


def test_flat_ground_corrects_height_only():
    layers = build_map(flat, [(0.0, 0.0, 0.0), (0.4, 0.0, 0.0)])
    q, sensor, robot = scan(flat, np.array([0.6, 0.0]), 0.0, (0.0, 0.08, 0.05, 0.03))
    r = register(layers, q, sensor, robot)
    assert r.ok
    assert np.allclose(r.shift, 0.0)
    assert np.all(np.diag(r.covariance) > 1.0)  # no information sideways
    assert r.dz == pytest.approx(0.03, abs=0.003)


def test_straight_step_fixes_only_the_across_direction():
    layers = build_map(step, [(0.0, 0.0, 0.6), (0.5, 0.0, 0.8)])
    normal = np.array([-STEP_DIR[1], STEP_DIR[0]])
    err = 0.06 * STEP_DIR - 0.05 * normal  # 6 cm along the edge, 5 cm across it
    q, sensor, robot = scan(step, np.array([0.6, 0.2]), 0.9, (0.0, *err, 0.0))
    r = register(layers, q, sensor, robot)
    assert r.ok
    assert r.shift[1:] @ normal == pytest.approx(0.05, abs=0.02)  # across the step: undone
    assert abs(r.shift[1:] @ STEP_DIR) < 0.02  # along it nothing is known: no spurious shift
    ev, V = np.linalg.eigh(r.covariance[1:, 1:])
    assert ev[-1] > 1.0 and abs(V[:, -1] @ STEP_DIR) > 0.9  # the unconstrained direction


def test_bad_inputs_are_named(blocks_map):
    L = blocks_map
    p = MapRegistrationParams()
    with pytest.raises(ValueError, match="points_W"):
        register_scan(np.zeros((4, 2)), np.zeros(3), np.zeros(3), L.elevation, L.variance,
                      L.origin, L.resolution, p)  # fmt: skip
    with pytest.raises(ValueError, match="variance"):
        register_scan(np.zeros((4, 3)), np.zeros(3), np.zeros(3), L.elevation,
                      L.variance[:-1], L.origin, L.resolution, p)  # fmt: skip
    nan = np.full((10, 3), np.nan)
    r = register_scan(nan, np.zeros(3), np.zeros(3), L.elevation, L.variance, L.origin,
                      L.resolution, p)  # fmt: skip
    assert not r.ok and "empty" in r.reason
    far = np.array([[50.0, 50.0, 0.0]] * 300) + np.random.default_rng(0).normal(0, 1, (300, 3))
    r = register_scan(far, np.array([50.0, 50, 0.35]), np.array([50.0, 50, 0.25]), L.elevation,
                      L.variance, L.origin, L.resolution, p)  # fmt: skip
    assert not r.ok and "overlap" in r.reason


def test_drift_correction_composes_about_the_robot():
    p = MapRegistrationParams(max_gain=1.0)
    c = DriftCorrection(p)
    c.predict([0.0, 0.0, 0.0])
    c.predict([4.0, 0.0, 0.0])  # 4 m travelled: the correction's uncertainty has grown
    assert c.P[1, 1] == pytest.approx(4 * p.drift_xy**2)
    c.P = np.diag([0.1**2, 0.5**2, 0.5**2])  # much drift: the shift below is plausible
    tiny = np.diag([1e-10, 1e-10, 1e-10])
    shift = np.array([0.1, 0.2, -0.3])
    c.update(RegistrationResult(True, shift, tiny, 0.0, 500, 0.0, 0.0), [4.0, 0.0, 0.0])
    # a point at the pivot moves by the shift only; a point 1 m ahead also swings by the yaw
    p0, _ = c.apply([4.0, 0.0, 0.0], np.eye(3))
    p1, R1 = c.apply([5.0, 0.0, 0.0], np.eye(3))
    assert p0[:2] == pytest.approx([4.2, -0.3], abs=1e-6)
    assert p1[:2] == pytest.approx([4.2 + np.cos(0.1), -0.3 + np.sin(0.1)], abs=1e-6)
    assert np.arctan2(R1[1, 0], R1[0, 0]) == pytest.approx(0.1, abs=1e-6)
    assert c.P[1, 1] < 1e-8  # a sharp measurement leaves little uncertainty


def test_implausible_shift_is_gated():
    p = MapRegistrationParams()
    c = DriftCorrection(p)
    c.P = np.diag([0.01**2, 0.02**2, 0.02**2])  # 2 cm of drift so far
    sharp = np.diag([1e-6, 1e-4, 1e-4])
    c.update(RegistrationResult(True, np.array([0.0, 0.2, 0.0]), sharp, 0.0, 500, 0, 0), [0, 0])
    assert np.allclose(c.t, 0.0) and c.rejected == 1  # 20 cm is a false match
    c.update(RegistrationResult(True, np.array([0.0, 0.02, 0.0]), sharp, 0.0, 500, 0, 0), [0, 0])
    assert c.t[0] > 0.005 and c.rejected == 1  # 2 cm is not


def test_gain_is_capped_and_unknown_directions_ignored():
    p = MapRegistrationParams(max_gain=0.5)
    c = DriftCorrection(p)
    c.P = np.diag([1.0, 1.0, 1.0])
    cov = np.diag([1e6, 1e-6, 1e6])  # only x is measured
    c.update(RegistrationResult(True, np.array([0.0, 0.1, 0.0]), cov, 0.0, 500, 0, 0), [0, 0])
    assert c.t[:2] == pytest.approx([0.05, 0.0], abs=1e-6)  # half of it, and nothing in y
    assert c.P[2, 2] == pytest.approx(1.0, rel=1e-3)
