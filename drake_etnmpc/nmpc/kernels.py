"""Compiled forms of the prediction model's batched functions (numba; docs/speed.md).

:class:`~drake_etnmpc.nmpc.model.PayloadModel` writes the rotational RK4 step and the stage rows
as batched numpy: a few dozen small array calls per evaluation, whose count, not arithmetic, is
their cost (about a fifth of a real-time SQP solve). The kernels here compute the same
equations stage by stage in scalar loops, compiled (:mod:`drake_etnmpc.core.compiled`). The
numpy methods stay the reference: ``PayloadModel(..., compiled=False)`` runs them, and
``tests/unit/test_speed_kernels.py`` checks that both agree (values and Jacobians) to rounding.

Notation as in :mod:`~drake_etnmpc.nmpc.model`: ``S = [q (4), Ω (3)]``, the moment-free field
``f(S) = ½ (T·S) S`` with its constant Hessian tensor ``T`` (7, 7, 7), ``R(q)ᵀ = Σ_ab C_ab q_a q_b``
with ``C`` (4, 4, 3, 3).
"""
from __future__ import annotations

import numpy as np

from drake_etnmpc.core.compiled import compile_inline, compile_kernel

__all__ = ["rot_step", "stage_rows"]


@compile_inline
def _field(T, s, jinvm, f, A, jac):
    """``f = ½ (T·s) s + [0, J⁻¹M]`` (7) and, with ``jac``, ``A = T·s`` (7, 7)."""
    for i in range(7):
        acc = 0.0
        for j in range(7):
            a = 0.0
            for l_ in range(7):
                a += T[i, j, l_] * s[l_]
            if jac:
                A[i, j] = a
            acc += a * s[j]
        f[i] = 0.5 * acc
    for i in range(3):
        f[4 + i] += jinvm[i]


@compile_kernel
def rot_step(S, M, Jinv, T, h, jac, Sn, G):
    """RK4 step of ``[q, Ω]`` (K, 7) under moments ``M`` (K, 3) into ``Sn`` (K, 7) and, with
    ``jac``, ``∂S⁺/∂[S, M]`` into ``G`` (K, 7, 10) (``PayloadModel.rot_step``)."""
    K = S.shape[0]
    jinvm = np.empty(3)
    k1, k2, k3, k4 = np.empty(7), np.empty(7), np.empty(7), np.empty(7)
    s = np.empty(7)
    A = np.empty((7, 7))
    G1, G2, G3, G4 = np.empty((7, 10)), np.empty((7, 10)), np.empty((7, 10)), np.empty((7, 10))
    for k in range(K):
        for i in range(3):
            jinvm[i] = Jinv[i, 0] * M[k, 0] + Jinv[i, 1] * M[k, 1] + Jinv[i, 2] * M[k, 2]
        # Stage 1 at S.
        for i in range(7):
            s[i] = S[k, i]
        _field(T, s, jinvm, k1, A, jac)
        if jac:
            for i in range(7):
                for j in range(7):
                    G1[i, j] = A[i, j]
                for j in range(3):
                    G1[i, 7 + j] = Jinv[i - 4, j] if i >= 4 else 0.0
        # Stages 2..4: s = S + c h k_prev, G_j = A (I0 + c h G_prev) + B0.
        for stage in range(3):
            c = h if stage == 2 else 0.5 * h
            kp = k1 if stage == 0 else (k2 if stage == 1 else k3)
            kn = k2 if stage == 0 else (k3 if stage == 1 else k4)
            Gp = G1 if stage == 0 else (G2 if stage == 1 else G3)
            Gn = G2 if stage == 0 else (G3 if stage == 1 else G4)
            for i in range(7):
                s[i] = S[k, i] + c * kp[i]
            _field(T, s, jinvm, kn, A, jac)
            if jac:
                for i in range(7):
                    for j in range(10):
                        acc = A[i, j] if j < 7 else 0.0
                        for l_ in range(7):
                            acc += A[i, l_] * (c * Gp[l_, j])
                        if i >= 4 and j >= 7:
                            acc += Jinv[i - 4, j - 7]
                        Gn[i, j] = acc
        w = h / 6.0
        for i in range(7):
            Sn[k, i] = S[k, i] + w * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        if jac:
            for i in range(7):
                for j in range(10):
                    G[k, i, j] = w * (G1[i, j] + 2.0 * G2[i, j] + 2.0 * G3[i, j] + G4[i, j])
                G[k, i, i] += 1.0


@compile_kernel
def stage_rows(p, q, U, C, AF, AM, Nl, r, l, pi, pj, obs_c, obs_mask, eps, jac, g, Jb):
    """The stage rows of ``PayloadModel.stage`` into ``g`` (K, n_stage) and, with ``jac``,
    their Jacobian over ``[p, q, U]`` into ``Jb`` (K, n_stage, 7 + nu).

    Rows per stage: the cable forces' norms ``|μ_i|`` (N), the quadrotors' separations
    ``|b_i − b_j|`` (pairs, body frame ``b_i = r_i + l_i μ_i/|μ_i|``), then per obstacle the
    clearance ``|S(x_i − c)|`` of every quadrotor, ``x_i = p + R(q) b_i``."""
    K = p.shape[0]
    n = r.shape[0]
    nu = U.shape[1]
    nl = nu - 6
    nc = 7 + nu
    P = pi.shape[0]
    O = obs_c.shape[0]
    RT = np.empty((3, 3))
    Cq = np.empty((4, 3, 3))
    fb = np.empty(3)
    m = np.empty(3 * n)
    nrm = np.empty(n)
    nh = np.empty((n, 3))
    b = np.empty((n, 3))
    dfb = np.empty((3, 7))
    Dm = np.zeros((3 * n, nc))
    Db = np.empty((n, 3, nc))
    R = np.empty((3, 3))
    dRb = np.empty((3, 4))
    for k in range(K):
        # R(q)ᵀ (homogeneous quadratic form) and Cq[a] = Σ_b C_ab q_b.
        for a in range(4):
            for i in range(3):
                for j in range(3):
                    acc = 0.0
                    for b_ in range(4):
                        acc += C[a, b_, i, j] * q[k, b_]
                    Cq[a, i, j] = acc
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for a in range(4):
                    acc += q[k, a] * Cq[a, i, j]
                RT[i, j] = acc
        for i in range(3):
            fb[i] = RT[i, 0] * U[k, 0] + RT[i, 1] * U[k, 1] + RT[i, 2] * U[k, 2]
        for row in range(3 * n):
            acc = AF[row, 0] * fb[0] + AF[row, 1] * fb[1] + AF[row, 2] * fb[2]
            acc += AM[row, 0] * U[k, 3] + AM[row, 1] * U[k, 4] + AM[row, 2] * U[k, 5]
            for j in range(nl):
                acc += Nl[row, j] * U[k, 6 + j]
            m[row] = acc
        for i in range(n):
            s2 = m[3 * i] ** 2 + m[3 * i + 1] ** 2 + m[3 * i + 2] ** 2
            nrm[i] = np.sqrt(max(s2, eps * eps))
            for j in range(3):
                nh[i, j] = m[3 * i + j] / nrm[i]
                b[i, j] = r[i, j] + l[i] * nh[i, j]
            g[k, i] = nrm[i]
        for pp in range(P):
            i, j = pi[pp], pj[pp]
            d0, d1, d2 = b[i, 0] - b[j, 0], b[i, 1] - b[j, 1], b[i, 2] - b[j, 2]
            g[k, n + pp] = np.sqrt(max(d0 * d0 + d1 * d1 + d2 * d2, eps * eps))
        if O > 0:
            w, v0, v1, v2 = q[k, 0], q[k, 1], q[k, 2], q[k, 3]
            sq = w * w - (v0 * v0 + v1 * v1 + v2 * v2)
            # R(q) of the homogeneous form: s I + 2 v vᵀ + 2 w hat(v).
            R[0, 0], R[0, 1], R[0, 2] = sq + 2.0 * v0 * v0, 2.0 * v0 * v1 - 2.0 * w * v2, 2.0 * v0 * v2 + 2.0 * w * v1
            R[1, 0], R[1, 1], R[1, 2] = 2.0 * v1 * v0 + 2.0 * w * v2, sq + 2.0 * v1 * v1, 2.0 * v1 * v2 - 2.0 * w * v0
            R[2, 0], R[2, 1], R[2, 2] = 2.0 * v2 * v0 - 2.0 * w * v1, 2.0 * v2 * v1 + 2.0 * w * v0, sq + 2.0 * v2 * v2
            for o in range(O):
                for i in range(n):
                    s2 = 0.0
                    for a in range(3):
                        x = p[k, a] + R[a, 0] * b[i, 0] + R[a, 1] * b[i, 1] + R[a, 2] * b[i, 2]
                        e = (x - obs_c[o, a]) * obs_mask[o, a]
                        s2 += e * e
                    g[k, n + P + o * n + i] = np.sqrt(max(s2, eps * eps))
        if not jac:
            continue
        # dm/d[q, F]: d(R(q)ᵀF)/dq = 2 Cq F, d/dF = R(q)ᵀ; then Dm = AF dfb | AM | Nl.
        for i in range(3):
            for a in range(4):
                dfb[i, a] = 2.0 * (Cq[a, i, 0] * U[k, 0] + Cq[a, i, 1] * U[k, 1] + Cq[a, i, 2] * U[k, 2])
            for j in range(3):
                dfb[i, 4 + j] = RT[i, j]
        for row in range(3 * n):
            for c in range(7):
                Dm[row, 3 + c] = AF[row, 0] * dfb[0, c] + AF[row, 1] * dfb[1, c] + AF[row, 2] * dfb[2, c]
            for c in range(3):
                Dm[row, 10 + c] = AM[row, c]
            for c in range(nl):
                Dm[row, 13 + c] = Nl[row, c]
        for i in range(n):
            inv = 1.0 / nrm[i]
            for c in range(nc):
                Jb[k, i, c] = nh[i, 0] * Dm[3 * i, c] + nh[i, 1] * Dm[3 * i + 1, c] + nh[i, 2] * Dm[3 * i + 2, c]
                # Db = l (I − n̂ n̂ᵀ)/|μ| Dm_i
                for a in range(3):
                    Db[i, a, c] = l[i] * inv * (Dm[3 * i + a, c] - nh[i, a] * Jb[k, i, c])
        for pp in range(P):
            i, j = pi[pp], pj[pp]
            sep = g[k, n + pp]
            d0, d1, d2 = (b[i, 0] - b[j, 0]) / sep, (b[i, 1] - b[j, 1]) / sep, (b[i, 2] - b[j, 2]) / sep
            for c in range(nc):
                Jb[k, n + pp, c] = (d0 * (Db[i, 0, c] - Db[j, 0, c]) + d1 * (Db[i, 1, c] - Db[j, 1, c])
                                    + d2 * (Db[i, 2, c] - Db[j, 2, c]))
        if O > 0:
            w, v0, v1, v2 = q[k, 0], q[k, 1], q[k, 2], q[k, 3]
            for o in range(O):
                for i in range(n):
                    row = n + P + o * n + i
                    clr = g[k, row]
                    bx, by, bz = b[i, 0], b[i, 1], b[i, 2]
                    vb = v0 * bx + v1 * by + v2 * bz
                    # d(R(q) b)/dq at fixed b: dw = 2 (w b + v × b), dv = 2 (vb I + v bᵀ − b vᵀ − w hat(b)).
                    cx, cy, cz = v1 * bz - v2 * by, v2 * bx - v0 * bz, v0 * by - v1 * bx
                    dRb[0, 0], dRb[1, 0], dRb[2, 0] = 2.0 * (w * bx + cx), 2.0 * (w * by + cy), 2.0 * (w * bz + cz)
                    vv = (v0, v1, v2)
                    bb = (bx, by, bz)
                    for a in range(3):
                        for j in range(3):
                            hb = 0.0
                            if a == 0 and j == 1:
                                hb = -bz
                            elif a == 0 and j == 2:
                                hb = by
                            elif a == 1 and j == 0:
                                hb = bz
                            elif a == 1 and j == 2:
                                hb = -bx
                            elif a == 2 and j == 0:
                                hb = -by
                            elif a == 2 and j == 1:
                                hb = bx
                            dRb[a, 1 + j] = 2.0 * ((vb if a == j else 0.0) + vv[a] * bb[j] - bb[a] * vv[j] - w * hb)
                    e0 = (p[k, 0] + R[0, 0] * bx + R[0, 1] * by + R[0, 2] * bz - obs_c[o, 0]) * obs_mask[o, 0]
                    e1 = (p[k, 1] + R[1, 0] * bx + R[1, 1] * by + R[1, 2] * bz - obs_c[o, 1]) * obs_mask[o, 1]
                    e2 = (p[k, 2] + R[2, 0] * bx + R[2, 1] * by + R[2, 2] * bz - obs_c[o, 2]) * obs_mask[o, 2]
                    u0, u1, u2 = e0 / clr * obs_mask[o, 0], e1 / clr * obs_mask[o, 1], e2 / clr * obs_mask[o, 2]
                    for c in range(nc):
                        acc = 0.0
                        for a in range(3):
                            dx = R[a, 0] * Db[i, 0, c] + R[a, 1] * Db[i, 1, c] + R[a, 2] * Db[i, 2, c]
                            if c < 3 and c == a:
                                dx += 1.0
                            elif 3 <= c < 7:
                                dx += dRb[a, c - 3]
                            acc += (u0 if a == 0 else (u1 if a == 1 else u2)) * dx
                        Jb[k, row, c] = acc
