import numpy as np
import pytest

from hexdrake.locomotion.geometry import LEG_NAMES, PHANTOMX, joint_names
from hexdrake.locomotion.kinematics import (
    UnreachableError,
    body_fk,
    body_ik,
    body_to_leg,
    leg_fk,
    leg_ik,
    leg_ik_unchecked,
    leg_to_body,
)

G = PHANTOMX


def _random_knee_up(n, rng):
    """Joint samples within limits, knee up (the branch leg_ik returns), foot outboard of the
    coxa axis (a foot folded behind it is the same point as another coxa angle)."""
    out = np.empty((0, 3))
    while len(out) < n:
        q1 = rng.uniform(*G.coxa_limits, n)
        q2 = rng.uniform(*G.femur_limits, n)
        q3 = rng.uniform(G.tibia_limits[0], -0.05, n)
        q = np.stack([q1, q2, q3], axis=-1)
        r = G.coxa_length + G.femur_length * np.cos(q2) + G.tibia_length * np.cos(q2 + q3)
        out = np.concatenate([out, q[r > 0.01]])
    return out[:n]


def test_fk_closed_form_cases():
    l1, l2, l3 = G.coxa_length, G.femur_length, G.tibia_length
    np.testing.assert_allclose(leg_fk([0, 0, 0]), [l1 + l2 + l3, 0, 0], atol=1e-12)
    # Femur horizontal, tibia straight down.
    np.testing.assert_allclose(leg_fk([0, 0, -np.pi / 2]), [l1 + l2, 0, -l3], atol=1e-12)
    # Coxa turned 90 deg: the leg points along +y_L.
    np.testing.assert_allclose(leg_fk([np.pi / 2, 0, 0]), [0, l1 + l2 + l3, 0], atol=1e-12)
    # Femur raised 90 deg, tibia bent back to horizontal.
    np.testing.assert_allclose(leg_fk([0, np.pi / 2, -np.pi / 2]), [l1 + l3, 0, l2], atol=1e-12)


def test_ik_fk_round_trip_over_workspace():
    rng = np.random.default_rng(0)
    q = _random_knee_up(5000, rng)
    p = leg_fk(q)
    q_back, ok = leg_ik_unchecked(p)
    assert ok.mean() > 0.99  # all but a sliver right at the limits
    np.testing.assert_allclose(q_back[ok], q[ok], atol=1e-7)
    np.testing.assert_allclose(leg_fk(q_back[ok]), p[ok], atol=1e-9)


def test_ik_refuses_unreachable_targets():
    reach = G.coxa_length + G.femur_length + G.tibia_length
    with pytest.raises(UnreachableError, match="outside the leg's workspace"):
        leg_ik([reach + 0.01, 0.0, 0.0])
    with pytest.raises(UnreachableError):
        leg_ik([G.coxa_length + 0.001, 0.0, 0.0])  # closer than |tibia - femur| to the femur
    with pytest.raises(UnreachableError):
        leg_ik([0.0, 0.0, -0.1])  # on the coxa axis
    with pytest.raises(UnreachableError):
        leg_ik([-0.15, 0.0, -0.08])  # behind the mount: coxa beyond its limit
    _, ok = leg_ik_unchecked(np.array([[reach + 0.01, 0, 0], [0.13, 0.0, -0.09]]))
    assert ok.tolist() == [False, True]


def test_ik_shape_errors_are_clear():
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 3\)"):
        leg_ik([0.1, 0.0])
    with pytest.raises(ValueError, match=r"shape \(18,\)"):
        body_fk(np.zeros(17))


def test_body_frames_round_trip_and_symmetry():
    rng = np.random.default_rng(1)
    q = _random_knee_up(6, rng).reshape(-1)
    p_B = body_fk(q)
    np.testing.assert_allclose(body_ik(p_B), q, atol=1e-7)
    np.testing.assert_allclose(leg_to_body(body_to_leg(p_B)), p_B, atol=1e-12)
    # Zero angles: mirror-symmetric feet, left legs at +y, right legs at -y.
    p0 = body_fk(np.zeros(18))
    left = [LEG_NAMES.index(n) for n in ("lf", "lm", "lr")]
    right = [LEG_NAMES.index(n) for n in ("rf", "rm", "rr")]
    np.testing.assert_allclose(p0[left] * [1, -1, 1], p0[right], atol=1e-12)
    assert np.all(p0[left, 1] > 0)


def test_joint_names_and_limits():
    names = joint_names()
    assert len(names) == 18 and names[:3] == ["lf_coxa", "lf_femur", "lf_tibia"]
    assert np.all(G.lower_limits < G.upper_limits)
    # Inside the AX-12A's 300 deg travel.
    assert np.all(G.upper_limits - G.lower_limits <= np.deg2rad(300.0) + 1e-9)
