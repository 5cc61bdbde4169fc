"""Rotation and quaternion helpers against independent definitions."""
import numpy as np
import pytest

from drake_etnmpc.core import rotations as rot


def random_quats(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_hat_vee_and_cross():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(2, 10, 3))
    assert np.allclose(rot.hat(a) @ b[..., None], np.cross(a, b)[..., None])
    assert np.allclose(rot.cross(a, b), np.cross(a, b))
    assert np.allclose(rot.vee(rot.hat(a)), a)


def test_quat_to_rot_matches_drake():
    from pydrake.common.eigen_geometry import Quaternion

    for q in random_quats(20):
        R_drake = Quaternion(q).rotation()
        assert np.allclose(rot.quat_to_rot(q), R_drake, atol=1e-12)
        q2 = rot.rot_to_quat(R_drake)
        assert np.allclose(q2, q if q[0] >= 0 else -q, atol=1e-12)


def test_quat_multiply_composes_rotations():
    p, q = random_quats(2, seed=3)
    assert np.allclose(rot.quat_to_rot(rot.quat_multiply(p, q)), rot.quat_to_rot(p) @ rot.quat_to_rot(q))


def test_quat_derivative_is_body_rate():
    # R(q(t)) with q̇ = ½ q ⊗ [0, Ω] satisfies Ṙ = R hat(Ω).
    q = random_quats(1, seed=4)[0]
    w = np.array([0.3, -1.2, 0.7])
    qd = rot.quat_derivative(q, w)
    h = 1e-6
    Rdot = (rot.quat_to_rot(q + h * qd) - rot.quat_to_rot(q - h * qd)) / (2 * h)
    assert np.allclose(Rdot, rot.quat_to_rot(q) @ rot.hat(w), atol=1e-7)


def test_axis_angle_log_exp_round_trip():
    rng = np.random.default_rng(5)
    for _ in range(20):
        v = rng.normal(size=3)
        v *= rng.uniform(0, np.pi - 1e-3) / np.linalg.norm(v)
        R = rot.exp_so3(v)
        assert np.allclose(rot.log_so3(R), v, atol=1e-9)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.allclose(rot.exp_so3(np.zeros(3)), np.eye(3))


@pytest.mark.parametrize("angle", [0.01, 0.5, 2.0])
def test_error_vectors(angle):
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    qd = random_quats(1, seed=6)[0]
    q = rot.quat_multiply(qd, rot.quat_from_axis_angle(angle * axis))
    # Exact: twice the error vector is the rotation vector of R_desᵀ R, also for -q.
    assert np.allclose(2 * rot.quat_error_vector(q, qd, exact=True), angle * axis, atol=1e-10)
    assert np.allclose(2 * rot.quat_error_vector(-q, qd, exact=True), angle * axis, atol=1e-10)
    # Lee's e_R = sin(θ) u.
    e = rot.so3_error(rot.quat_to_rot(q), rot.quat_to_rot(qd))
    assert np.allclose(e, np.sin(angle) * axis, atol=1e-10)
