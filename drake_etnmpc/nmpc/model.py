"""The NMPC's prediction model and path-constraint functions, batched over stages.

The payload as a rigid body driven by the cable wrench (DESIGN.md 3.1): the RK4 step of its
rotational part with an analytic Jacobian, and the stage rows (cable tensions, quadrotor
separations, obstacle clearances) with their Jacobians. Nothing here knows about
MathematicalProgram; docs/nmpc.md explains the formulation.
"""
from __future__ import annotations

import numpy as np

from drake_etnmpc.config.params import NmpcParams, SystemParams
from drake_etnmpc.control.allocation import allocation_matrices
from drake_etnmpc.core.rotations import cross, hat, quat_derivative
from drake_etnmpc.core.state import P_SLICE, V_SLICE
from drake_etnmpc.nmpc import kernels

__all__ = ["PayloadModel", "ROT_COLS"]

#: Columns of the rotational sub-state ``[q, Ω]`` inside the payload state ``[p, q, v, Ω]``.
ROT_COLS = np.r_[3:7, 10:13]
#: Smallest norm used when dividing by it (cable forces N, distances m).
_NORM_EPS = 1e-6


def _rot_T(q: np.ndarray) -> np.ndarray:
    """``R(q)ᵀ`` of the homogeneous quadratic form (``|q|² R(q/|q|)ᵀ``), single q."""
    w, v = q[0], q[1:]
    return (w * w - v @ v) * np.eye(3) + 2.0 * np.outer(v, v) - 2.0 * w * hat(v)


class PayloadModel:
    """Prediction model and constraint functions, batched over stages.

    Every function takes arrays with a leading stage axis ``K`` and returns
    values and Jacobian blocks.

    Args:
        system: the team (payload mass and inertia, attachments, cable lengths, gravity).
        params: the NMPC's parameters (``dt``, tension, separation and obstacle bounds).
        obstacles: the scenario's obstacles (spheres or vertical cylinders).
        compiled: evaluate :meth:`rot_step` and :meth:`stage` with the compiled kernels of
            :mod:`~drake_etnmpc.nmpc.kernels`; False: the batched numpy below (the reference).
    """

    def __init__(self, system: SystemParams, params: NmpcParams, obstacles=(), *, compiled: bool = True):
        self.mass = float(system.payload_mass)
        self.J = np.asarray(system.payload_inertia, dtype=float)
        self.Jinv = np.linalg.inv(self.J)
        self.g = float(system.gravity)
        self.dt = float(params.dt)
        self.n = system.n_quads
        mats = allocation_matrices(system.attachments)
        self.mats = mats
        self.AF = mats.P_pinv[:, :3]
        self.AM = mats.P_pinv[:, 3:]
        self.Nl = mats.null
        self.n_lambda = mats.n_lambda
        self.nu = 6 + self.n_lambda
        self.r = np.asarray(system.attachments, dtype=float)
        self.l = np.asarray(system.cable_lengths, dtype=float)
        self.pi, self.pj = np.triu_indices(self.n, 1)
        self.n_pairs = self.pi.size
        obs = tuple(obstacles)
        self.n_obs = len(obs)
        self.obs_c = np.array([o.center for o in obs], dtype=float).reshape(-1, 3)
        self.obs_mask = np.array([[1.0, 1.0, 0.0] if o.kind == "cylinder" else [1.0, 1.0, 1.0] for o in obs]).reshape(
            -1, 3
        )
        self.obs_rho = np.array([o.radius + max(o.margin, params.obstacle_margin) for o in obs], dtype=float)
        # Rows of one stage's inequality block: tensions, separations, quad clearances.
        self.n_stage = self.n + self.n_pairs + self.n * self.n_obs
        self.stage_lb = np.concatenate(
            [np.full(self.n, params.tension_min), np.full(self.n_pairs, params.separation_min),
             np.repeat(self.obs_rho, self.n)]
        )
        self.stage_ub = np.concatenate(
            [np.full(self.n, params.tension_max), np.full(self.n_pairs, params.separation_max),
             np.full(self.n * self.n_obs, np.inf)]
        )
        self._B = np.zeros((7, 3))
        self._B[4:] = self.Jinv
        self._eye7 = np.eye(7)
        self._I0 = np.hstack([self._eye7, np.zeros((7, 3))])  # d S / d[S, M]
        self._B0 = np.hstack([np.zeros((7, 7)), self._B])  # ∂f/∂M placed in [S, M] columns
        # R(q)ᵀ as a quadratic form of q: C[a, b] (3, 3) with R(q)ᵀ = Σ_ab C[a, b] q_a q_b.
        E4 = np.eye(4)
        C = np.empty((4, 4, 3, 3))
        for a_ in range(4):
            for b_ in range(4):
                C[a_, b_] = 0.5 * (_rot_T(E4[a_] + E4[b_]) - _rot_T(E4[a_]) - _rot_T(E4[b_]))
        self._C = C
        # Hessian tensor T[i, j, l] of the quadratic field (exact by polarisation).
        E7 = np.eye(7)
        f0 = self._rot_quadratic(E7)
        T = np.empty((7, 7, 7))
        for j in range(7):
            T[:, j, :] = (self._rot_quadratic(E7[j] + E7) - f0[j] - f0).T
        self._T = T
        self.compiled = bool(compiled)
        # The kernels' arguments, contiguous.
        self._kernel_stage = (self._C, np.ascontiguousarray(self.AF), np.ascontiguousarray(self.AM),
                              np.ascontiguousarray(self.Nl), np.ascontiguousarray(self.r), np.ascontiguousarray(self.l),
                              self.pi.astype(np.int64), self.pj.astype(np.int64), np.ascontiguousarray(self.obs_c),
                              np.ascontiguousarray(self.obs_mask), _NORM_EPS)
        if self.compiled:  # compile (or load from numba's cache) now, not in the first solve
            S1 = np.zeros((1, 7))
            S1[0, 0] = 1.0
            self.rot_step(S1, np.zeros((1, 3)))
            U1 = np.zeros((1, self.nu))
            U1[0, 2] = 1.0
            self.stage(np.zeros((1, 3)), S1[:, :4], U1)

    # ---- rotational dynamics ------------------------------------------------

    def _rot_quadratic(self, S: np.ndarray) -> np.ndarray:
        """The moment-free part of ``[q̇, Ω̇]``: ``[½ q ⊗ [0, Ω], -J⁻¹(Ω × JΩ)]`` (K, 7)."""
        q, w = S[:, :4], S[:, 4:]
        f = np.empty_like(S)
        f[:, :4] = quat_derivative(q, w)
        f[:, 4:] = -cross(w, w @ self.J.T) @ self.Jinv.T
        return f

    def _rot_f(self, S: np.ndarray, JinvM: np.ndarray, jac: bool):
        """``[q̇, Ω̇]`` (K, 7) and (with ``jac``) its Jacobian wrt ``[q, Ω]`` (K, 7, 7).

        Without the moment the field is a homogeneous quadratic of ``S``:
        ``f_i = ½ Σ_jl T_ijl S_j S_l`` with the constant symmetric tensor ``T``
        (its Hessian), so ``∂f/∂S = T·S`` and ``f = ½ (T·S) S + [0, J⁻¹M]``.
        """
        A = np.tensordot(S, self._T, axes=([1], [2]))  # (K, 7, 7)
        f = 0.5 * np.einsum("kij,kj->ki", A, S)
        f[:, 4:] += JinvM
        return (f, A) if jac else f

    def rot_step(self, S: np.ndarray, M: np.ndarray, jac: bool = True):
        """RK4 step of ``[q, Ω]`` (K, 7) under moment ``M`` (K, 3).

        Returns:
            ``S⁺`` (K, 7) and, with ``jac``, ``∂S⁺/∂[S, M]`` (K, 7, 10).
        """
        if self.compiled:
            S = np.ascontiguousarray(S, dtype=float)
            Sn = np.empty_like(S)
            G = np.empty((S.shape[0], 7, 10)) if jac else np.empty((0, 7, 10))
            kernels.rot_step(S, np.ascontiguousarray(M, dtype=float), self.Jinv, self._T, self.dt, jac, Sn, G)
            return (Sn, G) if jac else Sn
        h = self.dt
        JinvM = M @ self.Jinv.T
        f = self._rot_f
        if not jac:
            k1 = f(S, JinvM, False)
            k2 = f(S + 0.5 * h * k1, JinvM, False)
            k3 = f(S + 0.5 * h * k2, JinvM, False)
            k4 = f(S + h * k3, JinvM, False)
            return S + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        # Jacobians G_j = dk_j/d[S, M] (K, 7, 10) by the chain rule through the RK4 stages.
        I0, B0 = self._I0, self._B0
        k1, A1 = f(S, JinvM, True)
        G1 = np.concatenate([A1, np.broadcast_to(self._B, A1.shape[:1] + (7, 3))], axis=2)
        k2, A2 = f(S + 0.5 * h * k1, JinvM, True)
        G2 = A2 @ (I0 + 0.5 * h * G1) + B0
        k3, A3 = f(S + 0.5 * h * k2, JinvM, True)
        G3 = A3 @ (I0 + 0.5 * h * G2) + B0
        k4, A4 = f(S + h * k3, JinvM, True)
        G4 = A4 @ (I0 + h * G3) + B0
        Sn = S + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        G = (h / 6.0) * (G1 + 2.0 * G2 + 2.0 * G3 + G4)
        G[:, :, :7] += self._eye7
        return Sn, G

    def step(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Full RK4 step of the payload model (K, 13) under inputs (K, nu)."""
        X = np.atleast_2d(X)
        U = np.atleast_2d(U)
        h = self.dt
        a = U[:, :3] / self.mass - np.array([0.0, 0.0, self.g])
        Xn = np.empty_like(X)
        Xn[:, P_SLICE] = X[:, P_SLICE] + h * X[:, V_SLICE] + 0.5 * h * h * a
        Xn[:, V_SLICE] = X[:, V_SLICE] + h * a
        Xn[:, ROT_COLS] = self.rot_step(X[:, ROT_COLS], U[:, 3:6], jac=False)
        return Xn

    # ---- stage inequality constraints -----------------------------------------

    def stage(self, p: np.ndarray, q: np.ndarray, U: np.ndarray, jac: bool = True):
        """Tension, separation and quadrotor-obstacle values of each stage.

        Args:
            p, q, U: (K, 3), (K, 4), (K, nu).

        Returns:
            ``g`` (K, n_stage) and, with ``jac``, ``∂g/∂[p, q, U]``
            (K, n_stage, 7 + nu). Rows: ``|μ_i|`` (N), ``|x_i - x_j|``
            (pairs), then per obstacle the clearance ``|S (x_i - c)|`` of every quad.
        """
        if self.compiled:
            K = p.shape[0]
            g = np.empty((K, self.n_stage))
            Jb = np.empty((K, self.n_stage, 7 + self.nu)) if jac else np.empty((0, self.n_stage, 7 + self.nu))
            kernels.stage_rows(np.ascontiguousarray(p, dtype=float), np.ascontiguousarray(q, dtype=float),
                               np.ascontiguousarray(U, dtype=float), *self._kernel_stage, jac, g, Jb)
            return (g, Jb) if jac else g
        K = p.shape[0]
        n, nu = self.n, self.nu
        F, M, lam = U[:, :3], U[:, 3:6], U[:, 6:]
        # R(q)ᵀ = Σ_ab C_ab q_a q_b (homogeneous); Cq[k, a] = Σ_b C_ab q_b.
        Cq = np.tensordot(q, self._C, axes=([1], [1]))  # (K, 4, 3, 3)
        RT = np.einsum("ka,kaij->kij", q, Cq)
        fb = np.einsum("kij,kj->ki", RT, F)  # R(q)ᵀ F
        m = fb @ self.AF.T + M @ self.AM.T + lam @ self.Nl.T  # (K, 3N)
        mi = m.reshape(K, n, 3)
        nrm = np.sqrt(np.maximum(np.einsum("kni,kni->kn", mi, mi), _NORM_EPS**2))
        nh = mi / nrm[:, :, None]
        b = self.r[None] + self.l[None, :, None] * nh  # body-frame offsets (K, N, 3)
        d = b[:, self.pi] - b[:, self.pj]
        sep = np.sqrt(np.maximum(np.einsum("kpi,kpi->kp", d, d), _NORM_EPS**2))
        if self.n_obs:
            Rb, dRb_dq, Rq = self._rotate(q, b)
            x = p[:, None, :] + Rb  # world quad positions (K, N, 3)
            e = (x[:, None, :, :] - self.obs_c[None, :, None, :]) * self.obs_mask[None, :, None, :]  # (K, O, N, 3)
            clr = np.sqrt(np.maximum(np.einsum("koni,koni->kon", e, e), _NORM_EPS**2))
            g = np.concatenate([nrm, sep, clr.reshape(K, -1)], axis=1)
        else:
            g = np.concatenate([nrm, sep], axis=1)
        if not jac:
            return g
        # dm/d[p, q, U]   (K, 3N, 7 + nu)
        eye3 = np.eye(3)
        Dm = np.empty((K, 3 * n, 7 + nu))
        Dm[:, :, 0:3] = 0.0
        dfb = np.empty((K, 3, 7))  # d(R(q)ᵀF)/d[q, F]
        dfb[:, :, :4] = 2.0 * np.einsum("kaij,kj->kia", Cq, F)
        dfb[:, :, 4:] = RT
        Dm[:, :, 3:10] = self.AF @ dfb
        Dm[:, :, 10:13] = self.AM
        Dm[:, :, 13:] = self.Nl
        Dmi = Dm.reshape(K, n, 3, 7 + nu)
        Jtau = np.einsum("kni,knij->knj", nh, Dmi)
        Pi = (eye3 - nh[..., :, None] * nh[..., None, :]) / nrm[:, :, None, None]
        Db = self.l[None, :, None, None] * (Pi @ Dmi)  # (K, N, 3, 7 + nu)
        Jsep = np.einsum("kpi,kpij->kpj", d / sep[:, :, None], Db[:, self.pi] - Db[:, self.pj])
        if not self.n_obs:
            return g, np.concatenate([Jtau, Jsep], axis=1)
        Dx = Rq[:, None] @ Db  # (K, N, 3, 7 + nu)
        Dx[:, :, :, 0:3] += eye3
        Dx[:, :, :, 3:7] += dRb_dq
        De = self.obs_mask[None, :, None, :, None] * Dx[:, None]  # (K, O, N, 3, 7+nu)
        Jclr = np.einsum("koni,konij->konj", e / clr[..., None], De).reshape(K, -1, 7 + nu)
        return g, np.concatenate([Jtau, Jsep, Jclr], axis=1)

    @staticmethod
    def _rotate(q: np.ndarray, b: np.ndarray):
        """``R(q) b`` for b (K, N, 3), its q-Jacobian (K, N, 3, 4) and ``R(q)`` (K, 3, 3)."""
        w, v = q[:, 0], q[:, 1:]
        s = w * w - np.einsum("ki,ki->k", v, v)
        vb = np.einsum("ki,kni->kn", v, b)
        vxb = cross(v[:, None, :], b)
        Rb = s[:, None, None] * b + 2.0 * vb[:, :, None] * v[:, None, :] + 2.0 * w[:, None, None] * vxb
        dw = 2.0 * (w[:, None, None] * b + vxb)
        eye3 = np.eye(3)
        dv = 2.0 * (vb[:, :, None, None] * eye3 + v[:, None, :, None] * b[:, :, None, :]
                    - b[:, :, :, None] * v[:, None, None, :] - w[:, None, None, None] * hat(b))
        dq = np.concatenate([dw[..., None], dv], axis=3)
        R = s[:, None, None] * eye3 + 2.0 * v[:, :, None] * v[:, None, :] + 2.0 * w[:, None, None] * hat(v)
        return Rb, dq, R

    def payload_clearance(self, p: np.ndarray, jac: bool = True):
        """Clearance ``|S (p - c)|`` of the payload to every obstacle: (K, O) and (K, O, 3)."""
        e = (p[:, None, :] - self.obs_c[None]) * self.obs_mask[None]
        g = np.sqrt(np.maximum(np.einsum("koi,koi->ko", e, e), _NORM_EPS**2))
        if not jac:
            return g
        return g, e / g[..., None]

