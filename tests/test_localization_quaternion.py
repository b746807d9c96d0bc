"""Quaternion conventions and propagation (ERRATA items 1 and 2)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hexdrake.localization import quaternion as qt


def test_drake_convention_helpers_match_drake():
    from pydrake.common.eigen_geometry import Quaternion
    from pydrake.math import RotationMatrix

    q_xyzw = qt.normalize([0.1, -0.4, 0.3, 0.8])
    q_wxyz = qt.xyzw_to_wxyz(q_xyzw)
    R_drake = RotationMatrix(Quaternion(q_wxyz)).matrix()
    np.testing.assert_allclose(qt.to_rotation_matrix(q_xyzw), R_drake, atol=1e-12)
    np.testing.assert_allclose(qt.wxyz_to_xyzw(q_wxyz), q_xyzw)
    np.testing.assert_allclose(Rotation.from_quat(q_xyzw).as_matrix(), R_drake, atol=1e-12)
    back = qt.from_rotation_matrix(R_drake)
    np.testing.assert_allclose(back, q_xyzw, atol=1e-12)


@pytest.mark.parametrize("w", [[0.0, 0.0, 0.7], [0.3, -0.2, 0.5], [2.0, 1.0, -3.0]])
def test_constant_rate_turns_by_exactly_w_T(w):
    w = np.asarray(w)
    q = np.array([0.0, 0.0, 0.0, 1.0])
    dt, n = 0.005, 400  # T = 2 s at 200 Hz
    for _ in range(n):
        q = qt.propagate(q, w, dt)
    T = dt * n
    angle = np.linalg.norm(w) * T
    expect = Rotation.from_rotvec(w * T).as_quat()
    np.testing.assert_allclose(np.abs(np.dot(q, expect)), 1.0, atol=1e-12)
    a = angle % (2 * np.pi)
    assert float(qt.rotation_angle(q)) == pytest.approx(min(a, 2 * np.pi - a), abs=1e-9)


def test_body_rate_composes_on_the_right():
    q0 = qt.normalize([0.2, 0.1, -0.5, 0.8])
    w, dt = np.array([0.4, -0.1, 0.9]), 0.3
    ref = (Rotation.from_quat(q0) * Rotation.from_rotvec(w * dt)).as_quat()
    np.testing.assert_allclose(np.abs(np.dot(qt.propagate(q0, w, dt), ref)), 1.0, atol=1e-12)


def test_first_order_thesis_step_is_only_approximate():
    w, dt = np.array([0.0, 0.0, 2.0]), 0.05
    q = np.array([0.0, 0.0, 0.0, 1.0])
    exact = qt.propagation_matrix(w, dt) @ q
    first = (np.eye(4) + 0.5 * qt.omega_matrix(w) * dt) @ q
    first /= np.linalg.norm(first)
    assert float(qt.rotation_angle(exact)) == pytest.approx(0.1, abs=1e-14)
    err = abs(float(qt.rotation_angle(first)) - 0.1)
    assert 1e-5 < err < 1e-3  # 2 atan(|w| dt / 2) instead of |w| dt


def test_rotvec_round_trip_and_errors():
    v = np.array([0.3, -1.2, 0.4])
    np.testing.assert_allclose(qt.quat_to_rotvec(qt.rotvec_to_quat(v)), v, atol=1e-12)
    with pytest.raises(ValueError, match="4 components"):
        qt.normalize([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="zero norm"):
        qt.normalize([0.0, 0.0, 0.0, 0.0])
