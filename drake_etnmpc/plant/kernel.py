"""Compiled fast path of the cable plant's derivative (numba): every case but a negative tension.

:meth:`~drake_etnmpc.plant.cable_plant.CableSuspendedPayloadPlant._dynamics` is a short sequence of
batched numpy calls whose cost is their count, not arithmetic (DESIGN.md section 6).
:func:`taut_dynamics` computes the same equations with scalar loops, compiled
(:mod:`drake_etnmpc.core.compiled`; figures in ``docs/tuning.md``). It covers the
cases where the taut cables' unconstrained solve ``G t = b`` (a Cholesky solve of their
block of the SPD ``G``; slack cables carry nothing) has no negative tension: all cables
pulling, and some slack while the rest pull (a falling or lost quadrotor). Where a tension
would be negative (a cable about to go slack, the exact LCP's pivoting) it returns False
and the plant takes the numpy path, so the numpy code stays the reference:
``tests/unit/test_cable_plant.py`` checks that both agree to rounding.

The equations, per body ``k`` (0 the payload, ``1 + i`` quadrotor ``i``) and cable ``i``
(``R_k`` the rotation of the normalised quaternion, ``ω`` the payload's body angular
velocity, ``r_i`` its attachment point, ``l_i`` the cable length)::

    α_k   = J_k⁻¹ (M_k − Ω_k × J_k Ω_k)                      free angular accelerations
    ρ_i   = R_L r_i,  d_i = x_i − x_L − ρ_i,  n_i = d_i / |d_i|
    ḋ_i   = v_i − v_L − (R_L Ω_L) × ρ_i,  ṡ_i = n_i·ḋ_i,  e_i = |d_i| − l_i
    a_L   = F_ext / m_L + g,  a_i = f_i / m_q R_i e_3 + g,  f_i = clip(thrust_i)
    â_i   = a_L + (hat(R_L α_L) + hat(R_L Ω_L)²) ρ_i         attachment acceleration
    b_i   = n_i·(a_i − â_i) + (|ḋ_i|² − ṡ_i²)/|d_i| + k_d ṡ_i + k_p e_i
    Jc_i  = [n_i, r_i × R_Lᵀ n_i],  JM = Jc M6⁻¹,  G = JM Jcᵀ + I / m_q
    t     = G⁻¹ b,  [a_L,cables; α_L,cables] = JMᵀ t

and the state derivative as in ``_dynamics``. :func:`length_errors` is the witness
function's cable length errors, :func:`mode_margin` the witness value from them,
:func:`state_mode_margin` both in one call (what the plant's witness runs);
:func:`normalise_quaternions` the bodies' unit quaternions of the plant's state outputs;
:func:`cable_wrench_on_payload` the cables' wrench of given tensions (the robust variant's
``CableWrenchSensor``).
"""
from __future__ import annotations

import numpy as np

from drake_etnmpc.core.compiled import compile_inline, compile_kernel
from drake_etnmpc.core.state import RIGID_BODY_STATE_SIZE

__all__ = ["taut_dynamics", "length_errors", "mode_margin", "state_mode_margin", "normalise_quaternions",
           "cable_wrench_on_payload"]


@compile_inline
def _unit_rotation(q, qn, R):
    """Write the normalised quaternion ``q`` (4, wxyz) into ``qn`` and its rotation into ``R``
    (3, 3); return ``|q|²``. ``R = (w² − v·v) I + 2 v vᵀ + 2 w hat(v)`` of the unit quaternion,
    as the plant's numpy ``_rotations``."""
    w, a, b, c = q[0], q[1], q[2], q[3]
    s2 = w * w + a * a + b * b + c * c
    inv = 1.0 / np.sqrt(s2)
    w, a, b, c = w * inv, a * inv, b * inv, c * inv
    qn[0], qn[1], qn[2], qn[3] = w, a, b, c
    d0 = w * w - a * a - b * b - c * c
    R[0, 0] = d0 + 2.0 * a * a
    R[0, 1] = 2.0 * (a * b - w * c)
    R[0, 2] = 2.0 * (a * c + w * b)
    R[1, 0] = 2.0 * (a * b + w * c)
    R[1, 1] = d0 + 2.0 * b * b
    R[1, 2] = 2.0 * (b * c - w * a)
    R[2, 0] = 2.0 * (a * c - w * b)
    R[2, 1] = 2.0 * (b * c + w * a)
    R[2, 2] = d0 + 2.0 * c * c
    return s2


@compile_kernel
def taut_dynamics(x, U, wrench, mL, J_all, Jinv_all, Minv6, r, l, g, mq, fmin, fmax, kd, kp,
                   quat_gain, taut_band, missed_stretch, flags, xdot, tension, thrust):
    """Fill ``xdot`` (13 (N+1)), ``tension`` (N), ``thrust`` (N) and return True, or return
    False (outputs unspecified) when a tension of the taut cables' solve would be negative.

    A cable is taut, as in the numpy path, when its flag is set and it is at most ``taut_band``
    short, or when it is stretched beyond ``missed_stretch``; a slack cable carries no tension."""
    n = U.shape[0]
    K = n + 1
    S = x.reshape(K, RIGID_BODY_STATE_SIZE)
    out = xdot.reshape(K, RIGID_BODY_STATE_SIZE)
    R = np.empty((K, 3, 3))
    qn = np.empty((K, 4))
    nq2 = np.empty(K)
    alpha = np.empty((K, 3))
    for k in range(K):
        nq2[k] = _unit_rotation(S[k, 3:7], qn[k], R[k])
        # Free angular acceleration J⁻¹ (M − Ω × J Ω).
        W0, W1, W2 = S[k, 10], S[k, 11], S[k, 12]
        h0 = J_all[k, 0, 0] * W0 + J_all[k, 0, 1] * W1 + J_all[k, 0, 2] * W2
        h1 = J_all[k, 1, 0] * W0 + J_all[k, 1, 1] * W1 + J_all[k, 1, 2] * W2
        h2 = J_all[k, 2, 0] * W0 + J_all[k, 2, 1] * W1 + J_all[k, 2, 2] * W2
        if k == 0:
            M0, M1, M2 = wrench[3], wrench[4], wrench[5]
        else:
            M0, M1, M2 = U[k - 1, 1], U[k - 1, 2], U[k - 1, 3]
        g0 = M0 - (W1 * h2 - W2 * h1)
        g1 = M1 - (W2 * h0 - W0 * h2)
        g2 = M2 - (W0 * h1 - W1 * h0)
        for i in range(3):
            alpha[k, i] = Jinv_all[k, i, 0] * g0 + Jinv_all[k, i, 1] * g1 + Jinv_all[k, i, 2] * g2
    RL = R[0]
    # World-frame payload angular velocity and free angular acceleration.
    om = np.empty(3)
    al = np.empty(3)
    for i in range(3):
        om[i] = RL[i, 0] * S[0, 10] + RL[i, 1] * S[0, 11] + RL[i, 2] * S[0, 12]
        al[i] = RL[i, 0] * alpha[0, 0] + RL[i, 1] * alpha[0, 1] + RL[i, 2] * alpha[0, 2]
    aL = np.empty(3)
    for i in range(3):
        aL[i] = wrench[i] / mL + g[i]
    Jc = np.empty((n, 6))
    bvec = np.empty(n)
    nvec = np.empty((n, 3))
    aq = np.empty((n, 3))
    ix = np.empty(n, dtype=np.int64)  # the taut cables' indices, the first k entries
    k = 0
    for i in range(n):
        rho = np.empty(3)
        for j in range(3):
            rho[j] = RL[j, 0] * r[i, 0] + RL[j, 1] * r[i, 1] + RL[j, 2] * r[i, 2]
        d = np.empty(3)
        for j in range(3):
            d[j] = S[1 + i, j] - S[0, j] - rho[j]
        dist = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        err = dist - l[i]
        tension[i] = 0.0
        if (flags[i] and err >= -taut_band) or err > missed_stretch:
            ix[k] = i
            k += 1
        nv = d / dist
        # ω × ρ, α × ρ, ω × (ω × ρ)
        wr0 = om[1] * rho[2] - om[2] * rho[1]
        wr1 = om[2] * rho[0] - om[0] * rho[2]
        wr2 = om[0] * rho[1] - om[1] * rho[0]
        ar0 = al[1] * rho[2] - al[2] * rho[1]
        ar1 = al[2] * rho[0] - al[0] * rho[2]
        ar2 = al[0] * rho[1] - al[1] * rho[0]
        ww0 = om[1] * wr2 - om[2] * wr1
        ww1 = om[2] * wr0 - om[0] * wr2
        ww2 = om[0] * wr1 - om[1] * wr0
        dd0 = S[1 + i, 7] - S[0, 7] - wr0
        dd1 = S[1 + i, 8] - S[0, 8] - wr1
        dd2 = S[1 + i, 9] - S[0, 9] - wr2
        sdot = nv[0] * dd0 + nv[1] * dd1 + nv[2] * dd2
        f = min(max(U[i, 0], fmin), fmax)
        thrust[i] = f
        fq = f / mq
        for j in range(3):
            aq[i, j] = fq * R[1 + i, j, 2] + g[j]
        e0 = aq[i, 0] - (aL[0] + ar0 + ww0)
        e1 = aq[i, 1] - (aL[1] + ar1 + ww1)
        e2 = aq[i, 2] - (aL[2] + ar2 + ww2)
        bvec[i] = (nv[0] * e0 + nv[1] * e1 + nv[2] * e2
                   + (dd0 * dd0 + dd1 * dd1 + dd2 * dd2 - sdot * sdot) / dist + kd * sdot + kp * err)
        # Jc_i = [n_i, r_i × R_Lᵀ n_i]
        nb0 = RL[0, 0] * nv[0] + RL[1, 0] * nv[1] + RL[2, 0] * nv[2]
        nb1 = RL[0, 1] * nv[0] + RL[1, 1] * nv[1] + RL[2, 1] * nv[2]
        nb2 = RL[0, 2] * nv[0] + RL[1, 2] * nv[1] + RL[2, 2] * nv[2]
        Jc[i, 0], Jc[i, 1], Jc[i, 2] = nv[0], nv[1], nv[2]
        Jc[i, 3] = r[i, 1] * nb2 - r[i, 2] * nb1
        Jc[i, 4] = r[i, 2] * nb0 - r[i, 0] * nb2
        Jc[i, 5] = r[i, 0] * nb1 - r[i, 1] * nb0
        for j in range(3):  # element-wise: a slice assignment compiles numba's shape-error path
            nvec[i, j] = nv[j]
    JM = Jc @ Minv6
    G = JM @ Jc.T
    for i in range(n):
        G[i, i] += 1.0 / mq
    # The taut cables' block of G t = b by Cholesky G = L Lᵀ, then L y = b, Lᵀ t = y (on the
    # indices ``ix`` of the taut cables; slack cables: zero tension).
    L = np.zeros((k, k))
    for a in range(k):
        for c in range(a + 1):
            s = G[ix[a], ix[c]]
            for m in range(c):
                s -= L[a, m] * L[c, m]
            if a == c:
                if s <= 0.0:
                    return False
                L[a, a] = np.sqrt(s)
            else:
                L[a, c] = s / L[c, c]
    y = np.empty(k)
    for a in range(k):
        s = bvec[ix[a]]
        for m in range(a):
            s -= L[a, m] * y[m]
        y[a] = s / L[a, a]
    for a in range(k - 1, -1, -1):
        s = y[a]
        for m in range(a + 1, k):
            s -= L[m, a] * tension[ix[m]]
        tension[ix[a]] = s / L[a, a]
    for i in range(n):
        if tension[i] < 0.0:
            return False
    gen = np.zeros(6)
    for i in range(n):
        for j in range(6):
            gen[j] += tension[i] * JM[i, j]
    for k in range(K):
        w, a, b, c = qn[k, 0], qn[k, 1], qn[k, 2], qn[k, 3]
        W0, W1, W2 = S[k, 10], S[k, 11], S[k, 12]
        corr = quat_gain * (nq2[k] - 1.0)
        # ½ q ⊗ [0, Ω] − gain (|q|² − 1) q̂
        out[k, 3] = 0.5 * (-a * W0 - b * W1 - c * W2) - corr * w
        out[k, 4] = 0.5 * (w * W0 + b * W2 - c * W1) - corr * a
        out[k, 5] = 0.5 * (w * W1 + c * W0 - a * W2) - corr * b
        out[k, 6] = 0.5 * (w * W2 + a * W1 - b * W0) - corr * c
        for j in range(3):
            out[k, j] = S[k, 7 + j]
    for j in range(3):
        out[0, 7 + j] = aL[j] + gen[j]
        out[0, 10 + j] = alpha[0, j] + gen[3 + j]
    for i in range(n):
        ti = tension[i] / mq
        for j in range(3):
            out[1 + i, 7 + j] = aq[i, j] - ti * nvec[i, j]
            out[1 + i, 10 + j] = alpha[1 + i, j]
    return True


@compile_inline
def _cable_vector(x, R, r, i):
    """``d_i = x_i − x_L − R_L r_i`` (m) of team state ``x`` with ``R = R_L``, as three floats."""
    o = RIGID_BODY_STATE_SIZE * (1 + i)
    dx = x[o] - x[0] - (R[0, 0] * r[i, 0] + R[0, 1] * r[i, 1] + R[0, 2] * r[i, 2])
    dy = x[o + 1] - x[1] - (R[1, 0] * r[i, 0] + R[1, 1] * r[i, 1] + R[1, 2] * r[i, 2])
    dz = x[o + 2] - x[2] - (R[2, 0] * r[i, 0] + R[2, 1] * r[i, 1] + R[2, 2] * r[i, 2])
    return dx, dy, dz


@compile_kernel
def length_errors(x, r, l, out):
    """Fill ``out`` (N) with the cables' length errors ``|x_i − x_L − R_L r_i| − l_i`` (m): the
    witness functions' (numpy form: ``CableSuspendedPayloadPlant._length_errors_numpy``)."""
    qn = np.empty(4)
    R = np.empty((3, 3))
    _unit_rotation(x[3:7], qn, R)
    for i in range(out.shape[0]):
        dx, dy, dz = _cable_vector(x, R, r, i)
        out[i] = np.sqrt(dx * dx + dy * dy + dz * dz) - l[i]


@compile_kernel
def cable_wrench_on_payload(x, t, r, out):
    """Fill ``out`` (6) with the wrench of tensions ``t`` (N) on the payload of team state ``x``:
    ``[Σ t_i n_i (world), Σ r_i × (R_Lᵀ t_i n_i) (body)]`` (numpy form:
    :func:`drake_etnmpc.plant.cable_wrench.cable_wrench`)."""
    qn = np.empty(4)
    R = np.empty((3, 3))
    _unit_rotation(x[3:7], qn, R)
    for k in range(6):
        out[k] = 0.0
    for i in range(r.shape[0]):
        dx, dy, dz = _cable_vector(x, R, r, i)
        s = t[i] / np.sqrt(dx * dx + dy * dy + dz * dz)
        fx, fy, fz = s * dx, s * dy, s * dz
        out[0] += fx
        out[1] += fy
        out[2] += fz
        bx = R[0, 0] * fx + R[1, 0] * fy + R[2, 0] * fz  # R_Lᵀ f
        by = R[0, 1] * fx + R[1, 1] * fy + R[2, 1] * fz
        bz = R[0, 2] * fx + R[1, 2] * fy + R[2, 2] * fz
        out[3] += r[i, 1] * bz - r[i, 2] * by
        out[4] += r[i, 2] * bx - r[i, 0] * bz
        out[5] += r[i, 0] * by - r[i, 1] * bx


@compile_kernel
def mode_margin(err, flags, tol):
    """The plant's witness value: the smallest margin of the cables to a mode change,
    ``err_i + tol`` for a taut cable (``flags_i > 0.5``, the discrete state's flag) and ``−err_i``
    for a slack one, ``err`` the length errors (N)."""
    m = np.inf
    for i in range(err.shape[0]):
        v = err[i] + tol if flags[i] > 0.5 else -err[i]
        if v < m:
            m = v
    return m


@compile_kernel
def state_mode_margin(x, r, l, flags, tol):
    """:func:`mode_margin` of the length errors of state ``x`` (:func:`length_errors`), in one call:
    the witness's value per evaluation is one crossing into compiled code, not two."""
    err = np.empty(r.shape[0])
    length_errors(x, r, l, err)
    return mode_margin(err, flags, tol)


@compile_kernel
def normalise_quaternions(S):
    """Divide each row's quaternion ``S[k, 3:7]`` of the body states ``S`` (K, 13) by its norm, in
    place: the plant's state outputs. The same arithmetic as the numpy form
    (the sum of squares written out left to right), so bit for bit the same values."""
    for k in range(S.shape[0]):
        w, a, b, c = S[k, 3], S[k, 4], S[k, 5], S[k, 6]
        norm = np.sqrt(w * w + a * a + b * b + c * c)
        S[k, 3], S[k, 4], S[k, 5], S[k, 6] = w / norm, a / norm, b / norm, c / norm
