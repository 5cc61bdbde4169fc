"""Rotations, quaternion rates and cross products of many bodies, each one matrix product.

The cable plant's numpy derivative costs the count of its small numpy calls, not their
arithmetic (DESIGN.md section 6), so it computes these with constant tensors instead of the
per-item helpers of :mod:`drake_etnmpc.core.rotations` they are built from and tested against.
"""
from __future__ import annotations

import numpy as np

from drake_etnmpc.core.rotations import hat, quat_derivative

__all__ = ["einsum", "HAT", "rotations", "quat_rates", "cross_rows"]

try:  # np.einsum without optimize calls exactly this; skipping its Python wrapper saves ~0.3 µs a call
    from numpy._core.multiarray import c_einsum as einsum
except ImportError:  # pragma: no cover - other numpy layouts
    einsum = np.einsum


def _levi_civita() -> np.ndarray:
    eps = np.zeros((3, 3, 3))
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        eps[i, j, k] = 1.0
        eps[i, k, j] = -1.0
    return eps


def _homogeneous_rot(q: np.ndarray) -> np.ndarray:
    # (w² − v·v) I + 2 v vᵀ + 2 w hat(v): equals quat_to_rot(q) for unit q.
    w, v = q[0], q[1:]
    return (w * w - v @ v) * np.eye(3) + 2.0 * np.outer(v, v) + 2.0 * w * hat(v)


def _quadratic_form(fn, n_in: int) -> np.ndarray:
    # Symmetric C (n_in*n_in, n_out) with fn(q) = (q_a q_b) flattened @ C, by polarisation.
    eye = np.eye(n_in)
    out = np.zeros((n_in, n_in, fn(eye[0]).size))
    for a in range(n_in):
        for b in range(n_in):
            out[a, b] = 0.5 * (fn(eye[a] + eye[b]) - fn(eye[a]) - fn(eye[b])).ravel()
    return out.reshape(n_in * n_in, -1)


_EPS = _levi_civita()
#: ``(a_i b_j)`` flattened (9) @ _CROSS = a × b.
_CROSS = _EPS.reshape(9, 3)
#: a (3) @ HAT = hat(a) flattened row-major (9).
HAT = _EPS.transpose(1, 0, 2).reshape(3, 9)
#: (q_a q_b) flattened (16) @ _QROT = R(q) flattened (9), for unit q.
_QROT = _quadratic_form(_homogeneous_rot, 4)
#: (q_a Ω_c) flattened (12) @ _QDOT = ½ q ⊗ [0, Ω] (bilinear).
_QDOT = np.stack([quat_derivative(np.eye(4)[a], np.eye(3)[c]) for a in range(4) for c in range(3)])


def rotations(qn: np.ndarray) -> np.ndarray:
    """Rotation matrices (k, 3, 3) of unit quaternions (k, 4); same as quat_to_rot."""
    return ((qn[:, :, None] * qn[:, None, :]).reshape(-1, 16) @ _QROT).reshape(-1, 3, 3)


def quat_rates(qn: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``½ q ⊗ [0, Ω]`` for (k, 4) and (k, 3); same as quat_derivative."""
    return (qn[:, :, None] * w[:, None, :]).reshape(-1, 12) @ _QDOT


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise ``a × b`` of (k, 3) arrays; same as rotations.cross."""
    return (a[:, :, None] * b[:, None, :]).reshape(-1, 9) @ _CROSS
