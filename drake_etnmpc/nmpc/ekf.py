"""The payload's extended Kalman filter as kernels (numba's nopython subset; docs/robust.md).

Estimate ``x = [p, q, v, Ω, F_d, M_d]`` (19): the rigid-body state (DESIGN.md 1) and a force
(world, N) and moment (body, N m) disturbance on the payload. Error state (18)
``δ = [δp, δθ, δv, δΩ, δF, δM]`` with the attitude error in the body frame,
``q = q̂ ⊗ Exp(δθ)``. Model, under the cable wrench ``u = [F (world), M (body)]`` held over a step:

    ṗ = v,  q̇ = ½ q ⊗ [0, Ω],  v̇ = (F + F_d)/m − g e3,  Ω̇ = J⁻¹(M + M_d − Ω × JΩ),
    Ḟ_d = w_F,  Ṁ_d = w_M   (random walks),

with white noise on the accelerations (what the cable layer does not deliver exactly) and on the
disturbance rates. One step ``dt``: the translation exactly (constant acceleration), the rotation by
the midpoint rule, ``Ω_½ = Ω + ½ dt Ω̇(Ω)``, ``Ω⁺ = Ω + dt Ω̇(Ω_½)``, ``q⁺ = q ⊗ Exp(dt Ω_½)``;
:func:`transition` is that map's exact Jacobian in the error coordinates. Measurements: the full
state or the pose ``[p, q]``; the residual of the attitude is ``Log(q̂⁻¹ ⊗ q_m)``.

The functions run as Python (the reference) or compiled (:mod:`drake_etnmpc.core.compiled`;
:class:`PayloadEkf` ``compiled=True``, what the estimator runs at the measurement rate).
"""
from __future__ import annotations

import math

import numpy as np

from drake_etnmpc.core.compiled import compile_kernel

__all__ = ["ESTIMATE_SIZE", "ERROR_SIZE", "DISTURBANCE_SIZE", "PayloadEkf", "box_plus", "box_minus",
           "so3_right_jacobian", "propagate", "transition", "predict", "correct"]

ESTIMATE_SIZE = 19
ERROR_SIZE = 18
DISTURBANCE_SIZE = 6


@compile_kernel
def _put(out, start, v):
    """``out[start:start + len(v)] = v``, element by element: numba compiles a slice assignment
    with its shape-mismatch message (string formatting), which made these kernels' compilation
    about twice as long."""
    for i in range(v.shape[0]):
        out[start + i] = v[i]


@compile_kernel
def _put_block(A, r, c, B):
    """``A[r:r + rows, c:c + cols] = B``, element by element (see :func:`_put`)."""
    for i in range(B.shape[0]):
        for j in range(B.shape[1]):
            A[r + i, c + j] = B[i, j]


@compile_kernel
def _hat(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


@compile_kernel
def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@compile_kernel
def _qmul(p, q):
    return np.array([p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3],
                     p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2],
                     p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1],
                     p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0]])


@compile_kernel
def _qexp(v):
    """The unit quaternion of the rotation vector ``v``."""
    th = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    k = math.sin(0.5 * th) / th if th > 1e-12 else 0.5 - th * th / 48.0
    return np.array([math.cos(0.5 * th), k * v[0], k * v[1], k * v[2]])


@compile_kernel
def _qlog(q):
    """The rotation vector of a unit quaternion (sign-invariant, ``|θ| ≤ π``)."""
    s = -1.0 if q[0] < 0.0 else 1.0
    n = math.sqrt(q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    k = 2.0 * s if n < 1e-12 else 2.0 * math.atan2(n, s * q[0]) * s / n
    return np.array([k * q[1], k * q[2], k * q[3]])


@compile_kernel
def _rot(q):
    """``R(q)`` of a unit quaternion ``[w, x, y, z]`` (body to world)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return np.array([[1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
                     [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
                     [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)]])


@compile_kernel
def so3_right_jacobian(phi):
    """Right Jacobian of SO(3): ``Exp(φ + δ) ≈ Exp(φ) Exp(J_r(φ) δ)``."""
    th2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    Phi = _hat(phi)
    Phi2 = Phi @ Phi
    if th2 < 1e-10:
        return np.eye(3) - 0.5 * Phi + Phi2 / 6.0
    th = math.sqrt(th2)
    return np.eye(3) - (1.0 - math.cos(th)) / th2 * Phi + (th - math.sin(th)) / (th2 * th) * Phi2


@compile_kernel
def box_plus(x, d):
    """``x ⊞ δ``: the estimate (19,) moved by the error state (18,)."""
    out = np.empty(ESTIMATE_SIZE)
    _put(out, 0, x[0:3] + d[0:3])
    q = _qmul(x[3:7], _qexp(d[3:6]))
    _put(out, 3, q / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]))
    _put(out, 7, x[7:] + d[6:])
    return out


@compile_kernel
def box_minus(y, x):
    """``y ⊟ x``: the error (``min(len) - 1`` entries) from ``x`` to ``y``, estimates (19,) or
    rigid-body states (13,)."""
    n = min(y.shape[0], x.shape[0]) - 1
    out = np.empty(n)
    _put(out, 0, y[0:3] - x[0:3])
    xc = np.array([x[3], -x[4], -x[5], -x[6]])
    _put(out, 3, _qlog(_qmul(xc, y[3:7])))
    _put(out, 6, y[7:n + 1] - x[7:n + 1])
    return out


@compile_kernel
def _omega_dot(w, moment, J, Jinv):
    return Jinv @ (moment - _cross(w, J @ w))


@compile_kernel
def _omega_jac(w, J, Jinv):
    """``∂Ω̇/∂Ω = J⁻¹(hat(JΩ) − hat(Ω) J)``."""
    return Jinv @ (_hat(J @ w) - _hat(w) @ J)


@compile_kernel
def propagate(x, u, dt, mass, gravity, J, Jinv):
    """The estimate (19,) after ``dt`` seconds under the held wrench ``u`` (6,)."""
    out = x.copy()
    if dt <= 0.0:
        return out
    a = (u[0:3] + x[13:16]) / mass
    a[2] -= gravity
    _put(out, 0, x[0:3] + dt * x[7:10] + (0.5 * dt * dt) * a)
    _put(out, 7, x[7:10] + dt * a)
    moment = u[3:6] + x[16:19]
    w = x[10:13]
    w_mid = w + 0.5 * dt * _omega_dot(w, moment, J, Jinv)
    _put(out, 10, w + dt * _omega_dot(w_mid, moment, J, Jinv))
    q = _qmul(x[3:7], _qexp(dt * w_mid))
    _put(out, 3, q / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]))
    return out


@compile_kernel
def transition(x, u, dt, mass, J, Jinv):
    """``Φ`` (18, 18): the Jacobian of :func:`propagate` in the error coordinates."""
    Phi = np.eye(ERROR_SIZE)
    for i in range(3):
        Phi[i, 6 + i] = dt
        Phi[i, 12 + i] = 0.5 * dt * dt / mass
        Phi[6 + i, 12 + i] = dt / mass
    moment = u[3:6] + x[16:19]
    w = x[10:13]
    w_mid = w + 0.5 * dt * _omega_dot(w, moment, J, Jinv)
    A1 = _omega_jac(w_mid, J, Jinv)
    dmid_dw = np.eye(3) + 0.5 * dt * _omega_jac(w, J, Jinv)
    dmid_dM = 0.5 * dt * Jinv
    _put_block(Phi, 9, 9, np.eye(3) + dt * (A1 @ dmid_dw))
    _put_block(Phi, 9, 15, dt * Jinv + dt * (A1 @ dmid_dM))
    phi = dt * w_mid
    Jr = so3_right_jacobian(phi)
    _put_block(Phi, 3, 3, _rot(_qexp(phi)).T)
    _put_block(Phi, 3, 9, dt * (Jr @ dmid_dw))
    _put_block(Phi, 3, 15, dt * (Jr @ dmid_dM))
    return Phi


@compile_kernel
def _gain(S, PHt):
    """``K = PHt S⁻¹`` for the SPD innovation covariance ``S`` (n, n) by Cholesky ``S = L Lᵀ``
    (numba's ``np.linalg.solve`` took 10 s of the correction's 13 s compilation)."""
    n = S.shape[0]
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            s = S[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = math.sqrt(s) if i == j else s / L[j, j]
    m = PHt.shape[0]
    K = np.empty((m, n))
    y = np.empty(n)
    for r in range(m):  # row r of K: L Lᵀ K[r]ᵀ = PHt[r]ᵀ
        for i in range(n):
            s = PHt[r, i]
            for k in range(i):
                s -= L[i, k] * y[k]
            y[i] = s / L[i, i]
        for i in range(n - 1, -1, -1):
            s = y[i]
            for k in range(i + 1, n):
                s -= L[k, i] * K[r, k]
            K[r, i] = s / L[i, i]
    return K


def _predict(x, P, u, dt, mass, gravity, J, Jinv, D):
    """``(x⁺, P⁺)`` after ``dt``: :func:`propagate` and ``P⁺ = Φ P Φᵀ + Q_d`` with the
    trapezoidal ``Q_d = ½ (Φ D Φᵀ + D) dt`` of the noise densities ``D`` (18, 18)."""
    if dt <= 0.0:
        return x.copy(), P.copy()
    Phi = transition(x, u, dt, mass, J, Jinv)
    Pn = Phi @ P @ Phi.T + (0.5 * dt) * (Phi @ D @ Phi.T + D)
    return propagate(x, u, dt, mass, gravity, J, Jinv), 0.5 * (Pn + Pn.T)


def _correct(x, P, z, R_std, n_rows):
    """``(x⁺, P⁺, r)``: the update with the first ``n_rows`` (12: full state, 6: pose) rows of the
    residual ``z ⊟ x`` (measurement ``z`` (13,) of noise standard deviations ``R_std`` (12,)).

    ``H`` selects those rows of the error state; Joseph form; the attitude error is injected into
    ``q`` and the covariance reset to the new attitude (``G = I − ½ hat(δθ)``)."""
    r = box_minus(z, x[:13])[:n_rows]
    R = np.diag(R_std[:n_rows] ** 2)
    PHt = P[:, :n_rows].copy()
    S = PHt[:n_rows, :] + R
    K = _gain(S, PHt)
    d = K @ r
    IKH = np.eye(ERROR_SIZE)
    for i in range(ERROR_SIZE):  # IKH[:, :n_rows] -= K
        for j in range(n_rows):
            IKH[i, j] -= K[i, j]
    Pn = IKH @ P @ IKH.T + K @ R @ K.T
    G = np.eye(ERROR_SIZE)
    H = 0.5 * _hat(d[3:6])
    for i in range(3):  # G[3:6, 3:6] -= H
        for j in range(3):
            G[3 + i, 3 + j] -= H[i, j]
    Pn = G @ Pn @ G.T
    return box_plus(x, d), 0.5 * (Pn + Pn.T), r


predict = _predict
correct = _correct
_predict_compiled = compile_kernel(_predict)
_correct_compiled = compile_kernel(_correct)


def _c(a) -> np.ndarray:
    """A writable C-contiguous float copy: the one array type the kernels are compiled for."""
    return np.array(a, dtype=float, order="C")


class PayloadEkf:
    """The filter's model (payload mass and inertia, gravity, noise densities) and its steps.

    Args:
        mass: payload mass (kg).
        inertia: (3, 3) body inertia (kg m²).
        gravity: m/s².
        noise_density: (12,) √PSD per axis of the acceleration (world, m/s²/√Hz), angular
            acceleration (body, rad/s²/√Hz), force rate (world, N/s/√Hz) and moment rate (body,
            N m/s/√Hz) white noises.
        compiled: run the steps compiled (numba) or as the Python source (whose helpers stay
            compiled; with ``NUMBA_DISABLE_JIT=1`` in the environment everything is Python, which
            ``tests/unit/test_robust_estimator.py`` compares the compiled steps against).
    """

    def __init__(self, mass: float, inertia, gravity: float, noise_density, *, compiled: bool = True):
        self.mass = float(mass)
        self.inertia = np.ascontiguousarray(inertia, dtype=float)
        self.inertia_inv = np.linalg.inv(self.inertia)
        self.gravity = float(gravity)
        q = np.asarray(noise_density, dtype=float).ravel()
        if q.shape != (12,) or not np.all(q > 0.0):
            raise ValueError(f"noise_density: {q.size} values, 12 positive expected")
        d = np.zeros(ERROR_SIZE)
        d[6:] = q * q  # rows of v, Ω, F_d, M_d
        self.noise = np.diag(d)
        self._predict = _predict_compiled if compiled else _predict
        self._correct = _correct_compiled if compiled else _correct
        if compiled:  # compiled (or loaded from numba's cache) now, not in the first update
            x = np.zeros(ESTIMATE_SIZE)
            x[3] = 1.0
            self.correct(*self.predict(x, np.eye(ERROR_SIZE), np.zeros(6), 1e-3), x[:13], np.ones(12), False)

    def propagate(self, x, u, dt: float) -> np.ndarray:
        return propagate(_c(x), _c(u), float(dt), self.mass, self.gravity, self.inertia, self.inertia_inv)

    def transition(self, x, u, dt: float) -> np.ndarray:
        return transition(_c(x), _c(u), float(dt), self.mass, self.inertia, self.inertia_inv)

    def predict(self, x, P, u, dt: float):
        """``(x⁺, P⁺)`` after ``dt`` seconds under the held wrench ``u`` (:func:`predict`)."""
        return self._predict(_c(x), _c(P), _c(u), float(dt), self.mass, self.gravity, self.inertia,
                             self.inertia_inv, self.noise)

    def correct(self, x, P, z, R_std, pose_only: bool):
        """``(x⁺, P⁺, r)``: the update with measurement ``z`` (13,; pose only: p and q) of noise
        standard deviations ``R_std`` (12,) (:func:`correct`)."""
        return self._correct(_c(x), _c(P), _c(z), _c(R_std), 6 if pose_only else 12)
