"""Sequential quadratic programming with OSQP (docs/nmpc.md, "Solvers" and "The SQP").

One QP program per horizon: the NLP's exact quadratic cost and the constraints linearised about
the current iterate. Real-time iterations take full steps; the globalised SQP adds the
constraints' curvature to the QP Hessian and backtracks on an ℓ1 merit function.
"""
from __future__ import annotations

import numpy as np
from pydrake.solvers import OsqpSolver, SolverOptions

from drake_etnmpc.core.state import P_SLICE, Q_SLICE, RIGID_BODY_STATE_SIZE as NX
from drake_etnmpc.nmpc.model import ROT_COLS, PayloadModel
from drake_etnmpc.nmpc.transcription import CscPattern, ProgramBase, ProgramOptions

__all__ = ["SqpProgram", "osqp_options"]


def osqp_options(converge: bool, extra: dict) -> SolverOptions:
    """OSQP's options for a real-time QP or (``converge``) a QP of the globalised SQP, ``extra``
    over the defaults."""
    opts = SolverOptions()
    sid = OsqpSolver().solver_id()
    defaults = {
        "eps_abs": 1e-7 if converge else 1e-5,
        "eps_rel": 1e-7 if converge else 1e-5,
        "max_iter": 20000 if converge else 4000,
        "polishing": 1 if converge else 0,
        "warm_starting": 1,
        "verbose": 0,
    }
    for k, v in {**defaults, **extra}.items():
        opts.SetOption(sid, k, v)
    return opts


class SqpProgram(ProgramBase):
    """The QP of one SQP iteration (OSQP) of one horizon: exact cost, linearised constraints."""

    def __init__(self, model: PayloadModel, options: ProgramOptions, horizon: int):
        super().__init__(model, options, horizon, linear_cost_apart=True)
        m = self.model
        H, nu = self.H, self.nu
        prog = self.prog
        # Rotational dynamics: 7H rows, blocks (H, 7, 17).
        self.rot_pattern = CscPattern(np.broadcast_to((7 * np.arange(H)[:, None] + np.arange(7))[:, :, None],
                                                       (H, 7, 17)),
                                       np.broadcast_to(self.rot_cols()[:, None, :], (H, 7, 17)), 7 * H, self.nz)
        self.rot_con = prog.AddLinearEqualityConstraint(self.rot_pattern.matrix(np.ones(self.rot_pattern.nnz)),
                                                        np.zeros(7 * H), self.z)
        ns, nc = m.n_stage, 7 + nu
        keep = np.ones((H, ns, nc), dtype=bool)
        keep[:, : m.n + m.n_pairs, 0:3] = False
        self.stage_keep = keep
        R = np.broadcast_to((ns * np.arange(H)[:, None] + np.arange(ns))[:, :, None], (H, ns, nc))
        C = np.broadcast_to(self.stage_cols()[:, None, :], (H, ns, nc))
        self.stage_pattern = CscPattern(R[keep], C[keep], ns * H, self.nz)
        self.stage_lb = np.tile(m.stage_lb, H)
        self.stage_ub = np.tile(m.stage_ub, H)
        self.stage_con = prog.AddLinearConstraint(self.stage_pattern.matrix(np.ones(self.stage_pattern.nnz)),
                                                  self.stage_lb, self.stage_ub, self.z)
        if m.n_obs:
            O = m.n_obs
            R = np.broadcast_to((O * np.arange(H)[:, None] + np.arange(O))[:, :, None], (H, O, 3))
            C = np.broadcast_to(self.Xi[1:, None, 0:3], (H, O, 3))
            self.pay_pattern = CscPattern(R, C, O * H, self.nz)
            self.pay_lb = np.tile(m.obs_rho, H)
            self.pay_con = prog.AddLinearConstraint(self.pay_pattern.matrix(np.ones(self.pay_pattern.nnz)),
                                                    self.pay_lb, np.full(O * H, np.inf), self.z)
        self.solver = OsqpSolver()
        self.qp_options = osqp_options(False, options.solver_options)
        self.qp_options_converge = osqp_options(True, options.solver_options)

    def linearise(self, z: np.ndarray) -> None:
        """Update the QP's constraints to the linearisation about ``z``."""
        m = self.model
        d, blk = self.rot_defects(z, True)
        A = self.rot_pattern.refill(blk)
        self.rot_con.evaluator().UpdateCoefficients(A, A @ z - d.ravel())
        X = z[self.Xi]
        U = z[self.Ui]
        g, Jb = m.stage(X[:-1, P_SLICE], X[:-1, Q_SLICE], U)
        A = self.stage_pattern.refill(Jb[self.stage_keep])
        off = A @ z - g.ravel()
        self.stage_con.evaluator().UpdateCoefficients(A, self.stage_lb_eff.ravel() + off,
                                                      self.stage_ub_eff.ravel() + off)
        if m.n_obs:
            gp, Jp = m.payload_clearance(X[1:, P_SLICE])
            A = self.pay_pattern.refill(Jp)
            off = A @ z - gp.ravel()
            self.pay_con.evaluator().UpdateCoefficients(A, self.pay_lb_eff.ravel() + off, np.full(off.size, np.inf))

    def set_lagrangian_hessian(self, z: np.ndarray, y_rot: np.ndarray, y_stage: np.ndarray,
                               y_pay: np.ndarray | None) -> None:
        """Add the constraints' curvature ``-Σ y_j ∇²g_j`` (Drake's dual signs) to the QP cost.

        The second derivatives are central differences of the analytic Jacobians
        (stages are independent, so one batched call per direction); every
        stage's Hessian block (cost plus curvature) is projected onto the PSD
        cone so the QP stays convex.
        """
        m = self.model
        H = self.H
        X = z[self.Xi]
        U = z[self.Ui]
        nb = NX + self.nu
        W = np.zeros((H + 1, nb, nb))
        # Stage inequalities over [p, q, U] (local columns 0..6 and 13..).
        Z = np.concatenate([X[:-1, :7], U], axis=1)
        ys = y_stage.reshape(H, -1)
        loc = np.r_[0:7, 13:nb]
        for j in range(Z.shape[1]):
            e = 1e-6 * max(1.0, float(np.abs(Z[:, j]).max()))
            Zp, Zm = Z.copy(), Z.copy()
            Zp[:, j] += e
            Zm[:, j] -= e
            gp = np.einsum("kr,krc->kc", ys, m.stage(Zp[:, :3], Zp[:, 3:7], Zp[:, 7:])[1])
            gm = np.einsum("kr,krc->kc", ys, m.stage(Zm[:, :3], Zm[:, 3:7], Zm[:, 7:])[1])
            W[:H, loc, loc[j]] -= (gp - gm) / (2.0 * e)
        # Rotational defects d = S⁺ - Φ(S, M): curvature in [q, Ω, M] (local 3..6, 10..12, 16..18).
        SM = np.concatenate([X[:-1][:, ROT_COLS], U[:, 3:6]], axis=1)
        yr = y_rot.reshape(H, 7)
        loc = np.r_[3:7, 10:13, 16:19]
        for j in range(10):
            e = 1e-6 * max(1.0, float(np.abs(SM[:, j]).max()))
            Sp, Sm = SM.copy(), SM.copy()
            Sp[:, j] += e
            Sm[:, j] -= e
            gp = -np.einsum("kr,krc->kc", yr, m.rot_step(Sp[:, :7], Sp[:, 7:])[1])
            gm = -np.einsum("kr,krc->kc", yr, m.rot_step(Sm[:, :7], Sm[:, 7:])[1])
            W[:H, loc, loc[j]] -= (gp - gm) / (2.0 * e)
        # Payload clearance g = |S(p - c)| on p_1..p_H: ∇²g = (S - ĝ ĝᵀ) / g with ĝ = ∇g.
        if y_pay is not None:
            yp = y_pay.reshape(H, m.n_obs)
            g, Jg = m.payload_clearance(X[1:, P_SLICE])
            hess = (m.obs_mask[None, :, :, None] * np.eye(3) - Jg[..., :, None] * Jg[..., None, :]) / g[..., None, None]
            W[1:, 0:3, 0:3] -= np.einsum("ko,koij->kij", yp, hess)
        for k, (binding, idx) in enumerate(self.costs):
            n = idx.size
            Q = self.cost_Q[k]
            T = Q + 0.5 * (W[k, :n, :n] + W[k, :n, :n].T)
            lam, V = np.linalg.eigh(T)
            T = (V * np.maximum(lam, 0.0)) @ V.T
            T = 0.5 * (T + T.T)  # exactly symmetric: a solver reading one triangle sees the same PSD matrix
            Wp = T - Q
            b = -(Wp @ z[idx]) if self.lin_cost is not None else self.cost_b[k] - Wp @ z[idx]
            binding.evaluator().UpdateCoefficients(T, b, 0.0, True)
        self.hessians_stale = True

    def solve(self, z_init: np.ndarray, min_qps: int, max_qps: int, converge: bool, step_tol: float,
              viol_tol: float):
        """SQP from ``z_init``: at least ``min_qps`` QPs, then stop when converged.

        ``converge``: globalised SQP, stop when the full step (max-norm) is
        below ``step_tol`` and the constraints hold to ``viol_tol``. From the
        second QP on, the QP Hessian includes the constraints' curvature at the
        last multipliers (:meth:`set_lagrangian_hessian`); steps are
        backtracked on the ℓ1 merit ``cost + ν Σ|violation|`` with ``ν`` above
        the largest QP multiplier of a nonlinear constraint (tight OSQP
        tolerances). Otherwise (real-time iteration): full steps, stop as soon
        as the nonlinear constraint violation is below ``viol_tol``.
        """
        z = z_init.copy()
        options = self.qp_options_converge if converge else self.qp_options
        ok = True
        worst = None
        n_qp = 0
        step = np.inf
        status = ""
        nu = 1.0
        alpha = 1.0
        duals = None
        for _ in range(max_qps):
            self.linearise(z)
            if converge and duals is not None:
                self.set_lagrangian_hessian(z, *duals)
            result = self.solver.Solve(self.prog, z, options)
            n_qp += 1
            if not result.is_success():
                ok = False
                status = f"osqp qp {n_qp} failed ({result.get_solution_result().name})"
                break
            dz = result.get_x_val() - z  # the program's variables are self.z, in order
            step = float(np.abs(dz).max())
            if not converge:
                z = z + dz
                if n_qp >= min_qps:
                    worst = self.violation(z)
                    if worst <= viol_tol:
                        break
                continue
            duals = [result.GetDualSolution(c) for c in self._nonlinear_bindings()]
            nu = max(nu, 2.0 * max(float(np.abs(y).max(initial=0.0)) for y in duals))
            if len(duals) == 2:
                duals.append(None)
            worst, l1 = self.violation(z, l1=True)
            if n_qp >= min_qps and step < step_tol and worst <= viol_tol:
                break
            phi0 = self.cost(z) + nu * l1
            slope = float(self.cost_gradient(z) @ dz) - nu * l1
            alpha = 1.0
            while alpha > 1e-4:
                zt = z + alpha * dz
                if self.cost(zt) + nu * self.violation(zt, l1=True)[1] <= phi0 + 1e-4 * alpha * min(slope, 0.0):
                    break
                alpha *= 0.5
            z = zt
            worst = None
        if converge and self.hessians_stale:  # back to the plain cost for the next (real-time) solve
            for k, (binding, idx) in enumerate(self.costs):
                b = np.zeros(idx.size) if self.lin_cost is not None else self.cost_b[k]
                c = 0.0 if self.lin_cost is not None else self.cost_c[k]
                binding.evaluator().UpdateCoefficients(self.cost_Q[k], b, c, True)
            self.hessians_stale = False
        if ok:
            status = f"osqp sqp: {n_qp} qp, last step {step:.2e}" + ("" if alpha == 1.0 else f" (α {alpha:.2g})")
        return z, ok, status, n_qp, worst

    def _nonlinear_bindings(self):
        out = [self.rot_con, self.stage_con]
        if self.model.n_obs:
            out.append(self.pay_con)
        return out
