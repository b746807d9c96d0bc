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


def _batch(seed=3, shape=(2, 3)):
    """Random unit quaternions of shape (*shape, 4): a batch whose leading axes differ from 4,
    so a function that reduces or stacks along the wrong axis fails."""
    q = np.random.default_rng(seed).normal(size=shape + (4,))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _same_rotation(q, ref):
    np.testing.assert_allclose(np.abs(np.sum(q * ref, axis=-1)), 1.0, atol=1e-12)


@pytest.mark.timeout(30)
def test_hamilton_product_conjugate_and_yaw_against_scipy():
    a, b = _batch(3), _batch(4)
    ab = qt.multiply(a, b)
    ref = (Rotation.from_quat(a.reshape(-1, 4)) * Rotation.from_quat(b.reshape(-1, 4))).as_quat()
    assert ab.shape == (2, 3, 4)
    _same_rotation(ab, ref.reshape(2, 3, 4))
    # by hand: i j = k, j i = -k, and a non-unit product scales by the norms
    i, j = np.array([1.0, 0, 0, 0]), np.array([0, 1.0, 0, 0])
    np.testing.assert_array_equal(qt.multiply(i, j), [0, 0, 1.0, 0])
    np.testing.assert_array_equal(qt.multiply(j, i), [0, 0, -1.0, 0])
    p, r = np.array([1.0, 2.0, 3.0, 4.0]), np.array([-2.0, 0.5, 1.0, 3.0])
    # [p_v, p_w] [r_v, r_w] = [p_w r_v + r_w p_v + p_v x r_v, p_w r_w - p_v . r_v]
    expect = np.r_[4.0 * r[:3] + 3.0 * p[:3] + np.cross(p[:3], r[:3]), 12.0 - p[:3] @ r[:3]]
    np.testing.assert_allclose(qt.multiply(p, r), expect, rtol=1e-15)
    # q * conj(q) is the identity, for every member of the batch
    c = qt.conjugate(a)
    assert c.shape == (2, 3, 4)
    np.testing.assert_allclose(qt.multiply(a, c), np.broadcast_to([0, 0, 0, 1.0], a.shape),
                               atol=1e-15)  # fmt: skip
    np.testing.assert_array_equal(qt.conjugate(p), [-1.0, -2.0, -3.0, 4.0])
    # yaw: the heading of the body x axis, the first angle of scipy's intrinsic ZYX
    yaw = qt.yaw_of(a)
    assert yaw.shape == (2, 3)
    ref_yaw = Rotation.from_quat(a.reshape(-1, 4)).as_euler("ZYX")[:, 0]
    np.testing.assert_allclose(yaw.ravel(), ref_yaw, atol=1e-12)


@pytest.mark.timeout(30)
def test_matrix_and_rotation_vector_conversions_on_a_batch():
    q = _batch(5)
    R = qt.to_rotation_matrix(q)
    assert R.shape == (2, 3, 3, 3)
    np.testing.assert_allclose(R.reshape(-1, 3, 3), Rotation.from_quat(q.reshape(-1, 4)).as_matrix(),
                               atol=1e-12)  # fmt: skip
    np.testing.assert_allclose(qt.to_rotation_matrix(3.0 * q), R, atol=1e-12)  # any scale
    back = qt.from_rotation_matrix(R)
    assert back.shape == (2, 3, 4)
    _same_rotation(back, q)
    assert np.all(back[..., 3] >= 0.0)
    n = qt.normalize(-2.0 * q)  # the batch, scaled and with the sign flipped
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-15)
    np.testing.assert_allclose(n, np.where(q[..., 3:4] < 0, -q, q), atol=1e-15)
    np.testing.assert_array_equal(qt.normalize([0.0, 0.0, 0.0, -2.0]), [0.0, 0.0, 0.0, 1.0])
    v = Rotation.from_quat(q.reshape(-1, 4)).as_rotvec().reshape(2, 3, 3)
    np.testing.assert_allclose(qt.quat_to_rotvec(q), v, atol=1e-12)
    _same_rotation(qt.rotvec_to_quat(v), q)
    # angles below 1 rad and near zero take their own branches
    for angle in (0.5, 1e-3, 1e-13):
        v = np.array([angle, 0.0, 0.0])
        expect = np.array([np.sin(angle / 2), 0.0, 0.0, np.cos(angle / 2)])
        np.testing.assert_allclose(qt.rotvec_to_quat(v), expect, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(qt.quat_to_rotvec(expect), v, rtol=1e-12, atol=1e-300)


@pytest.mark.timeout(30)
def test_propagation_matrix_is_the_exact_exponential_at_any_rate():
    """eq. (20): exp(1/2 Omega dt) = cos(|w| dt/2) I + sin(|w| dt/2)/|w| Omega, also for a step
    of about a radian (where a truncated series is visibly off) and for a rate of 1e-10 rad/s
    (the series branch, exact to round-off)."""
    from scipy.linalg import expm

    for w, dt in (([0.3, -0.5, 0.6], 2.0), ([1e-10, 0.0, 0.0], 0.01), ([0.0, 4e-11, 0.0], 3.0)):
        w = np.asarray(w)
        M = qt.propagation_matrix(w, dt)
        Om = qt.omega_matrix(w)
        np.testing.assert_allclose(M, expm(0.5 * Om * dt), rtol=1e-12, atol=1e-15)
        half = 0.5 * np.linalg.norm(w) * dt
        s = np.sin(half) / np.linalg.norm(w)
        off = Om != 0  # the rate terms, however small, carry sin(|w| dt/2)/|w| exactly
        np.testing.assert_allclose(M[off], s * Om[off], rtol=1e-9)
