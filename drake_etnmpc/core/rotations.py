"""Rotation and quaternion helpers, the one place for them (numpy only).

Conventions (DESIGN.md section 1):

* A rotation matrix ``R`` maps body coordinates to world coordinates.
* Quaternions are unit ``[w, x, y, z]`` (Drake's order); ``R(q)`` is the usual
  Hamilton rotation, so ``quat_to_rot(q) @ v_body = v_world``.
* Angular velocity ``Omega`` is expressed in the body frame, hence
  ``q_dot = 0.5 * q ⊗ [0, Omega]``.
* ``hat(a) @ b == a × b`` and ``vee(hat(a)) == a``.

Every function accepts a single item or a batch stacked along leading axes
(``(..., 3)``, ``(..., 4)``, ``(..., 3, 3)``) and is written with a handful of
numpy calls, because in the plant's hot path the count of numpy calls, not the
arithmetic, is what costs time (DESIGN.md section 6).
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "hat",
    "vee",
    "cross",
    "quat_to_rot",
    "rot_to_quat",
    "quat_multiply",
    "quat_conjugate",
    "quat_derivative",
    "quat_normalize",
    "quat_from_axis_angle",
    "quat_from_yaw",
    "so3_error",
    "log_so3",
    "exp_so3",
    "quat_error_vector",
]


def hat(a: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix of ``a`` (..., 3) so that ``hat(a) @ b == a × b``."""
    a = np.asarray(a, dtype=float)
    out = np.zeros(a.shape[:-1] + (3, 3))
    out[..., 0, 1] = -a[..., 2]
    out[..., 0, 2] = a[..., 1]
    out[..., 1, 0] = a[..., 2]
    out[..., 1, 2] = -a[..., 0]
    out[..., 2, 0] = -a[..., 1]
    out[..., 2, 1] = a[..., 0]
    return out


def vee(S: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat`: the vector of a skew-symmetric (..., 3, 3)."""
    S = np.asarray(S, dtype=float)
    return np.stack([S[..., 2, 1], S[..., 0, 2], S[..., 1, 0]], axis=-1)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a × b`` for (..., 3) arrays; faster than ``np.cross`` on small inputs."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) of quaternion(s) ``q`` (..., 4) ``[w, x, y, z]``.

    The quaternion is normalised first, so a slightly non-unit integrator state
    still gives an orthonormal matrix.
    """
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (yy + zz)
    R[..., 0, 1] = 2 * (xy - wz)
    R[..., 0, 2] = 2 * (xz + wy)
    R[..., 1, 0] = 2 * (xy + wz)
    R[..., 1, 1] = 1 - 2 * (xx + zz)
    R[..., 1, 2] = 2 * (yz - wx)
    R[..., 2, 0] = 2 * (xz - wy)
    R[..., 2, 1] = 2 * (yz + wx)
    R[..., 2, 2] = 1 - 2 * (xx + yy)
    return R


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[w, x, y, z]`` with ``w >= 0`` of a rotation matrix (single).

    Shepperd's method (numerically safe for every rotation).
    """
    R = np.asarray(R, dtype=float)
    if R.ndim > 2:
        return np.stack([rot_to_quat(Ri) for Ri in R.reshape(-1, 3, 3)]).reshape(R.shape[:-2] + (4,))
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q`` for (..., 4) arrays."""
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion)."""
    return np.asarray(q, dtype=float) * np.array([1.0, -1.0, -1.0, -1.0])


def quat_derivative(q: np.ndarray, omega_body: np.ndarray) -> np.ndarray:
    """``q̇ = ½ q ⊗ [0, Ω]`` with Ω in the body frame; (..., 4) and (..., 3)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    a, b, c = omega_body[..., 0], omega_body[..., 1], omega_body[..., 2]
    return 0.5 * np.stack(
        [
            -x * a - y * b - z * c,
            w * a + y * c - z * b,
            w * b - x * c + z * a,
            w * c + x * b - y * a,
        ],
        axis=-1,
    )


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s)."""
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_from_axis_angle(axis_angle: np.ndarray) -> np.ndarray:
    """Quaternion of the rotation vector ``θ u`` (..., 3)."""
    v = np.asarray(axis_angle, dtype=float)
    th = np.linalg.norm(v, axis=-1, keepdims=True)
    half = 0.5 * th
    # sin(θ/2)/θ with its limit 1/2 at θ = 0.
    k = np.where(th > 1e-12, np.sin(half) / np.where(th > 1e-12, th, 1.0), 0.5 - th**2 / 48.0)
    return np.concatenate([np.cos(half), k * v], axis=-1)


def quat_from_yaw(yaw: float) -> np.ndarray:
    """Quaternion of a rotation by ``yaw`` about world z."""
    return np.array([np.cos(0.5 * yaw), 0.0, 0.0, np.sin(0.5 * yaw)])


def so3_error(R: np.ndarray, R_des: np.ndarray) -> np.ndarray:
    """Lee's attitude error ``e_R = ½ (R_desᵀ R − Rᵀ R_des)^∨`` (body frame)."""
    Rt = np.swapaxes(R, -1, -2)
    Rdt = np.swapaxes(R_des, -1, -2)
    return 0.5 * vee(Rdt @ R - Rt @ R_des)


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector ``θ u`` of a rotation matrix (single), ``|θ| <= π``."""
    return 2.0 * quat_error_vector(rot_to_quat(R), np.array([1.0, 0.0, 0.0, 0.0]), exact=True)


def exp_so3(v: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``v`` (..., 3)."""
    return quat_to_rot(quat_from_axis_angle(v))


def quat_error_vector(q: np.ndarray, q_des: np.ndarray, exact: bool = False) -> np.ndarray:
    """Attitude error of ``q`` relative to ``q_des`` as a body-frame 3-vector.

    With ``q_e = q_des⁻¹ ⊗ q`` (sign chosen so that ``w >= 0``) this returns the
    vector part of ``q_e`` (``≈ θ/2 u`` for small angles), or with ``exact`` the
    half rotation angle times the axis (so that ``2 *`` it is ``log(R_desᵀ R)``).
    """
    qe = quat_multiply(quat_conjugate(q_des), np.asarray(q, dtype=float))
    sign = np.where(qe[..., :1] < 0, -1.0, 1.0)
    qe = qe * sign
    v = qe[..., 1:]
    if not exact:
        return v
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    half = np.arctan2(s, qe[..., :1])
    k = np.where(s > 1e-12, half / np.where(s > 1e-12, s, 1.0), 1.0)
    return k * v
