"""The full NLP of the OCP for SNOPT and IPOPT (docs/nmpc.md, "Solvers").

The rotational RK4 defects, the stage rows and the payload clearance are nonlinear constraints
evaluated in chunks of stages with analytic, sparse Jacobians; the variables are scaled so that
the quasi-Newton solvers start from a well-conditioned Hessian.
"""
from __future__ import annotations

import numpy as np
from pydrake.solvers import IpoptSolver, SnoptSolver, SolverOptions

from drake_etnmpc.core.state import P_SLICE
from drake_etnmpc.nmpc.model import ROT_COLS, PayloadModel
from drake_etnmpc.nmpc.transcription import (
    BlockEvaluator,
    ProgramBase,
    ProgramOptions,
    chunks,
    rot_block,
    variable_scaling,
)

__all__ = ["NlpProgram", "nlp_solver_options"]


def nlp_solver_options(solver_name: str, n_vars: int, max_iterations: int, extra: dict) -> SolverOptions:
    """SNOPT's or IPOPT's options for a program of ``n_vars`` variables, ``extra`` over the defaults."""
    opts = SolverOptions()
    if solver_name == "snopt":
        sid = SnoptSolver().solver_id()
        defaults = {
            "Major optimality tolerance": 1e-5,
            "Major feasibility tolerance": 1e-6,
            "Minor feasibility tolerance": 1e-6,
            "Major iterations limit": int(max_iterations),
            "Iterations limit": 100000,
            "Superbasics limit": int(n_vars + 1),
            # Drake starts SNOPT cold each solve; letting one QP add all superbasics at
            # once (default 99) saved ~one major iteration (~20 %).
            "New superbasics limit": int(n_vars + 1),
            "Verify level": -1,  # no finite-difference check of our analytic Jacobians
        }
    else:
        sid = IpoptSolver().solver_id()
        defaults = {
            "tol": 1e-5,
            "constr_viol_tol": 1e-6,
            "acceptable_tol": 1e-4,
            "max_iter": int(max_iterations),
            "print_level": 0,
            "sb": "yes",
            # Adaptive barrier from a small start (monotone: 8 instead of 6 iterations on the
            # circle, and max-iteration failures next to an obstacle), no least-squares
            # multiplier estimate; SPRAL with METIS ordering and no matching scaling (the
            # default matching ordering/scaling cost ~10 ms per factorization here).
            "mu_strategy": "adaptive",
            "mu_init": 1e-3,
            "constr_mult_init_max": 0.0,
            "spral_order": "metis",
            "spral_scaling": "none",
            "spral_use_gpu": "no",
            "spral_nemin": 4,
        }
    for k, v in {**defaults, **extra}.items():
        opts.SetOption(sid, k, v)
    return opts


class NlpProgram(ProgramBase):
    """The full NLP for SNOPT or IPOPT (``solver_name``) of one horizon."""

    def __init__(self, model: PayloadModel, options: ProgramOptions, horizon: int, solver_name: str):
        # SNOPT and IPOPT start from an identity Hessian (quasi-Newton): scaling every variable
        # by 1/sqrt(its cost curvature) cut SNOPT's evaluations per warm-started solve from ~30
        # to ~6 (H = 20, N = 4). (Drake's SetVariableScaling does the same for SNOPT only.)
        # SNOPT: the input-rate term lifted to auxiliary variables, so that the identity it
        # starts from is the cost's exact Hessian (ProgramBase, lifted_rates). IPOPT did not
        # converge on the lifted program (the obstacle scenario: iteration limit).
        lifted = solver_name == "snopt"
        rates = 0.0 * options.rate_weights if lifted else options.rate_weights
        super().__init__(model, options, horizon, variable_scaling(options.params, rates, model.n_lambda, horizon),
                         lifted_rates=lifted)
        m = self.model
        H, nu = self.H, self.nu
        prog = self.prog
        self.solver_name = solver_name
        scale = self.scale
        # Rotational dynamics, chunks of stages [a, b): vars S_a..S_b, M_a..M_{b-1}.
        S_idx = self.Xi[:, ROT_COLS]
        for a, b in chunks(H, 10):
            K = b - a
            var_idx = np.concatenate([S_idx[a:b + 1].ravel(), self.Ui[a:b, 3:6].ravel()])
            kk = np.arange(K)
            cols = np.concatenate(
                [7 * kk[:, None] + np.arange(7), 7 * (kk[:, None] + 1) + np.arange(7),
                 7 * (K + 1) + 3 * kk[:, None] + np.arange(3)], axis=1)  # (K, 17)
            rows = 7 * kk[:, None] + np.arange(7)  # (K, 7)
            R = np.broadcast_to(rows[:, :, None], (K, 7, 17))
            C = np.broadcast_to(cols[:, None, :], (K, 7, 17))
            fn = self._make_rot_fn(K)
            ev = BlockEvaluator(fn, var_idx.size, 7 * K, R, C, scale[var_idx], self.counter if a == 0 else None)
            bnd = prog.AddConstraint(ev, np.zeros(7 * K), np.zeros(7 * K), self.z[var_idx], "rk4_rotation")
            bnd.evaluator().SetGradientSparsityPattern(ev.pattern)
        # Stage inequalities, chunks of stages: vars [p_k, q_k, U_k].
        ns, nc = m.n_stage, 7 + nu
        stage_idx = self.stage_cols()
        self.stage_bindings = []
        self.pay_binding = None
        for a, b in chunks(H, nc):
            K = b - a
            var_idx = stage_idx[a:b].ravel()
            kk = np.arange(K)
            R = np.broadcast_to((ns * kk[:, None] + np.arange(ns))[:, :, None], (K, ns, nc))
            C = np.broadcast_to((nc * kk[:, None] + np.arange(nc))[:, None, :], (K, ns, nc))
            # p only enters the obstacle rows: drop the structurally zero entries.
            keep = np.ones((K, ns, nc), dtype=bool)
            keep[:, : m.n + m.n_pairs, 0:3] = False
            ev = BlockEvaluator(self._make_stage_fn(K, keep), var_idx.size, ns * K, R[keep], C[keep],
                                 scale[var_idx])
            lb = np.tile(m.stage_lb, K)
            ub = np.tile(m.stage_ub, K)
            bnd = prog.AddConstraint(ev, lb, ub, self.z[var_idx], "cable_stage")
            bnd.evaluator().SetGradientSparsityPattern(ev.pattern)
            self.stage_bindings.append((bnd, a, b))
        # Payload clearance on X_1..X_H.
        if m.n_obs:
            O = m.n_obs
            var_idx = self.Xi[1:, P_SLICE].ravel()
            kk = np.arange(H)
            R = np.broadcast_to((O * kk[:, None] + np.arange(O))[:, :, None], (H, O, 3))
            C = np.broadcast_to((3 * kk[:, None] + np.arange(3))[:, None, :], (H, O, 3))

            def pay_fn(x, jac, K=H):
                return m.payload_clearance(x.reshape(K, 3), jac)

            ev = BlockEvaluator(pay_fn, var_idx.size, O * H, R, C, scale[var_idx])
            bnd = prog.AddConstraint(ev, np.tile(m.obs_rho, H), np.full(O * H, np.inf), self.z[var_idx],
                                     "payload_clearance")
            bnd.evaluator().SetGradientSparsityPattern(ev.pattern)
            self.pay_binding = bnd
        if solver_name == "snopt":
            self.solver = SnoptSolver()
        else:
            self.solver = IpoptSolver()
        self.solver_options = nlp_solver_options(solver_name, self.prog.num_vars(), options.params.max_iterations,
                                                 options.solver_options)

    def apply_relaxed(self) -> None:
        for bnd, a, b in self.stage_bindings:
            bnd.evaluator().set_bounds(self.stage_lb_eff[a:b].ravel(), self.stage_ub_eff[a:b].ravel())
        if self.pay_binding is not None:
            self.pay_binding.evaluator().set_bounds(self.pay_lb_eff.ravel(),
                                                    np.full(self.pay_lb_eff.size, np.inf))

    def _make_rot_fn(self, K: int):
        model = self.model

        def fn(x, jac):
            S = x[: 7 * (K + 1)].reshape(K + 1, 7)
            M = x[7 * (K + 1):].reshape(K, 3)
            if not jac:
                return S[1:] - model.rot_step(S[:-1], M, jac=False)
            Sn, G = model.rot_step(S[:-1], M)
            return S[1:] - Sn, rot_block(G)

        return fn

    def _make_stage_fn(self, K: int, keep: np.ndarray):
        model = self.model
        nc = 7 + self.nu

        def fn(x, jac):
            Z = x.reshape(K, nc)
            if not jac:
                return model.stage(Z[:, :3], Z[:, 3:7], Z[:, 7:], jac=False)
            g, Jb = model.stage(Z[:, :3], Z[:, 3:7], Z[:, 7:])
            return g, Jb[keep]

        return fn

    def solve(self, z_init: np.ndarray, max_iterations: int):
        self.counter[0] = 0
        y0 = z_init / self.scale
        if self.aux is not None:  # the lifted rates D_k = U_k − U_(k−1) of the initial guess
            U = z_init[self.Ui][:, self.rate_channels]
            y0 = np.concatenate([y0, np.diff(U, axis=0).ravel() / self.aux_scale])
        result = self.solver.Solve(self.prog, y0, self.solver_options)
        z = result.get_x_val()[: self.nz] * self.scale  # the program's variables: self.z, then self.aux
        if self.solver_name == "snopt":
            info = int(result.get_solver_details().info)
            ok = info in (1, 2, 3)
            status = f"snopt info {info} ({result.get_solution_result().name})"
        else:
            det = result.get_solver_details()
            ok = result.is_success()
            status = f"ipopt {det.ConvertStatusToString()}"
        return z, ok, status, self.counter[0], None

