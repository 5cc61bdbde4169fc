"""The transcription of the OCP shared by the NLP and the SQP programs (docs/nmpc.md).

:class:`ProgramBase` holds one horizon's ``MathematicalProgram``: the (scaled) variables
``[X_0..X_H, U_0..U_(H-1)]``, the per-stage quadratic costs, ``X_0``, the exact linear
translational dynamics (with the cable lag eliminated when there is one), the committed inputs
and the bounds of the stage rows; the NLP (:mod:`~drake_etnmpc.nmpc.nlp`) and the SQP
(:mod:`~drake_etnmpc.nmpc.sqp`) add the nonlinear constraints their own way. The helpers below
(stage chunks, block evaluator, CSC pattern) build those constraints with sparse Jacobians.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff
from pydrake.solvers import MathematicalProgram

from drake_etnmpc.config.params import NmpcParams
from drake_etnmpc.core.rotations import quat_normalize
from drake_etnmpc.core.state import P_SLICE, Q_SLICE, RIGID_BODY_STATE_SIZE as NX
from drake_etnmpc.nmpc.cable_lag import CableLag
from drake_etnmpc.nmpc.model import ROT_COLS, PayloadModel

__all__ = ["ProgramOptions", "ProgramBase", "commit_pattern", "BlockEvaluator", "CscPattern", "CHUNK_VARS", "chunks",
           "rot_block", "input_rate_weights", "variable_scaling"]

#: Target number of variables of one evaluator binding (docs/nmpc.md, "Programs and evaluators").
CHUNK_VARS = 80


@dataclass(frozen=True, eq=False)
class ProgramOptions:
    """What a program takes of the NMPC besides the model (built once by ``PayloadNmpc``).

    Attributes:
        params: the NMPC's weights and limits.
        rate_weights: diagonal weights (nu,) of the input-rate term (:func:`input_rate_weights`).
        delayed_channels: (nu,) bool, the input channels the lower layer realises late.
        committed_stages: stages whose delayed channels a solve may fix (input delay).
        arrival_stages: of those, the first stages whose every channel a solve may fix (the plan
            reaches the team that late: ``[comm] delay`` with the robust variant).
        wrench_bounds: optional ``(lower (6,), upper (6,))`` on ``[F, M]`` at every stage.
        cable_lag: the cable-lag model of F_x, F_y, or None.
        solver_options: extra solver options (the solver's own names) over the defaults.
    """

    params: NmpcParams
    rate_weights: np.ndarray
    delayed_channels: np.ndarray
    committed_stages: int = 0
    arrival_stages: int = 0
    wrench_bounds: tuple | None = None
    cable_lag: CableLag | None = None
    solver_options: dict = field(default_factory=dict)


def commit_pattern(delayed_channels: np.ndarray, d: int, arrival_stages: int = 0) -> np.ndarray:
    """(d, nu) bool: the inputs of the first ``d`` stages a solve fixes, the delayed channels of
    every one of them and every channel of the first ``arrival_stages``."""
    mask = np.tile(np.asarray(delayed_channels, dtype=bool), (max(int(d), 0), 1))
    mask[: max(0, min(int(arrival_stages), int(d)))] = True
    return mask


def input_rate_weights(params: NmpcParams, n_lambda: int) -> np.ndarray:
    """Diagonal weights (nu,) of the input-rate term ``|U_k - U_(k-1)|²``."""
    return np.concatenate([np.full(3, params.r_force_rate), np.full(3, params.r_moment_rate),
                           np.full(n_lambda, params.r_lambda_rate)]).astype(float)


def variable_scaling(params: NmpcParams, rate_weights: np.ndarray, n_lambda: int, horizon: int) -> np.ndarray:
    """``1/sqrt(cost curvature)`` of every decision variable ``[X.ravel(), U.ravel()]``."""
    p = params
    wx = 2.0 * np.concatenate([np.full(3, p.q_position), np.full(4, p.q_attitude), np.full(3, p.q_velocity),
                               np.full(3, p.q_angular_velocity)])
    wu = 2.0 * np.concatenate([np.full(3, p.r_force), np.full(3, p.r_moment), np.full(n_lambda, p.r_lambda)])
    wu = wu + 4.0 * rate_weights  # an interior stage's share of the rate terms
    WX = np.tile(wx, (horizon + 1, 1))
    WX[-1] *= max(p.terminal_scale, 1e-6)
    d = np.concatenate([WX.ravel(), np.tile(wu, horizon)])
    return 1.0 / np.sqrt(np.maximum(d, 1e-2))


def rot_block(G: np.ndarray) -> np.ndarray:
    """Defect Jacobian blocks (K, 7, 17) over ``[S_k, S_k+1, M_k]`` from ``∂S⁺/∂[S, M]``."""
    K = G.shape[0]
    blk = np.empty((K, 7, 17))
    blk[:, :, 0:7] = -G[:, :, :7]
    blk[:, :, 7:14] = np.eye(7)
    blk[:, :, 14:17] = -G[:, :, 7:]
    return blk


def chunks(n_items: int, per_item_vars: int, target: int | None = None) -> list[tuple[int, int]]:
    """Split ``range(n_items)`` into contiguous chunks of about ``target`` variables."""
    target = CHUNK_VARS if target is None else target
    size = max(1, int(round(target / max(per_item_vars, 1))))
    n_chunks = max(1, int(math.ceil(n_items / size)))
    edges = np.linspace(0, n_items, n_chunks + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


class BlockEvaluator:
    """A pydrake constraint function for one chunk of stages.

    ``fn(z_local) -> (values (K, r), blocks (K, r, c))`` computes values and
    per-stage Jacobian blocks; ``rows``/``cols`` (K, r, c) place every block
    entry in the chunk's dense Jacobian. AutoDiff inputs are evaluated with
    numpy and returned as ``InitializeAutoDiff(value, J)``.
    """

    def __init__(self, fn, n_vars: int, n_out: int, rows: np.ndarray, cols: np.ndarray,
                 scale: np.ndarray, counter: list | None = None):
        # The program's variables are y = z / scale; fn works on z.
        self.fn = fn
        self.n_vars = n_vars
        self.n_out = n_out
        rows = np.asarray(rows).ravel()
        cols = np.asarray(cols).ravel()
        self.flat = rows * n_vars + cols
        self.scale = np.asarray(scale, dtype=float)
        self.block_scale = self.scale[cols]
        self.counter = counter
        # Exact structural pattern: only entries that can be nonzero.
        self.pattern = list(zip(rows.tolist(), cols.tolist()))

    def __call__(self, z):
        if z.dtype != object:
            return self.fn(np.asarray(z, dtype=float) * self.scale, False).ravel()
        if self.counter is not None:
            self.counter[0] += 1
        # Reading .value() of each element is cheaper than ExtractValue, which first copies the
        # whole (n × n identity) derivative seed into an Eigen matrix.
        x = np.fromiter((zi.value() for zi in z), float, self.n_vars)
        val, blocks = self.fn(x * self.scale, True)
        J = np.zeros(self.n_out * self.n_vars)
        J[self.flat] = blocks.ravel() * self.block_scale
        J = J.reshape(self.n_out, self.n_vars)
        d0, d1 = z[0].derivatives(), z[-1].derivatives()
        if not (d0.size == self.n_vars and d0[0] == 1.0 and d1[-1] == 1.0):
            J = J @ ExtractGradient(z)  # a general seed (Drake's solvers pass the identity)
        return InitializeAutoDiff(val.ravel(), J)


class ProgramBase:
    """Variables, costs, ``X_0`` and the linear translational dynamics of one horizon.

    Args:
        model: the prediction model.
        options: what the program takes of the NMPC (:class:`ProgramOptions`).
        horizon: stages ``H``.
        scale: per-variable scale ``s`` of the program's variables ``y = z / s`` (default 1).
        linear_cost_apart: keep the costs' linear terms in one ``LinearCost`` over every
            variable, the quadratic costs with ``b = 0``: a solve then updates one binding, and
            the quadratic ones only when their Hessians change. (For OSQP the sum of the linear
            terms is the same to the bit: each entry has one nonzero term besides a curvature
            correction; the NLP keeps the per-stage form, whose objective sums in that order.)
        lifted_rates: write the input-rate term with auxiliary variables ``D_k = U_k − U_(k−1)``
            (the rated channels, k = 1 .. H−1; linear equalities) and a diagonal cost on them,
            so that every quadratic cost is separable: a quasi-Newton solver that starts from
            the identity in the scaled variables (SNOPT, IPOPT) then starts from the exact cost
            Hessian. The program's variables are ``self.z`` and then ``self.aux``.
    """

    def __init__(self, model: PayloadModel, options: ProgramOptions, horizon: int,
                 scale: np.ndarray | None = None, *, linear_cost_apart: bool = False,
                 lifted_rates: bool = False):
        self.model = model
        self.options = options
        self.H = H = horizon
        self.nu = nu = model.nu
        self.nz = (H + 1) * NX + H * nu
        # Decision variables y = z / scale, z = [X.ravel(), U.ravel()].
        self.scale = np.ones(self.nz) if scale is None else np.asarray(scale, dtype=float)
        prog = MathematicalProgram()
        self.prog = prog
        self.z = prog.NewContinuousVariables(self.nz, "y")
        self.Xi = np.arange((H + 1) * NX).reshape(H + 1, NX)
        self.Ui = (H + 1) * NX + np.arange(H * nu).reshape(H, nu)
        # X_0 = x0 (bounds updated every solve).
        self.x0_con = prog.AddBoundingBoxConstraint(np.zeros(NX), np.zeros(NX), self.z[self.Xi[0]])
        # Translational dynamics (exact RK4 of a constant force): 6H rows.
        h, m, g = model.dt, model.mass, model.g
        beq = np.tile(np.array([0.0, 0.0, -0.5 * h * h * g, 0.0, 0.0, -h * g]), H)
        zoh = np.array([0.5 * h * h / m, h / m])  # (p, v) rows: a constant force over the step
        # Cable lag (F_x, F_y): the received force of stage k depends on the commands of
        # stages <= k and on the lag state y_0 at the solve; with y_k eliminated, the p and v
        # rows of the horizontal axes get the commands of every earlier stage and a
        # right-hand side linear in y_0 (see CableLag).
        self.trans_Y = None
        lag = options.cable_lag
        if lag is not None:
            Phi, Gam = lag.matrices(h)
            Ppy, Pyy, Gy = Phi[:2, 2:], Phi[2:, 2:], Gam[2:]
            powers = [np.eye(lag.n)]
            for _ in range(H):
                powers.append(Pyy @ powers[-1])
            self.trans_Y = np.zeros((6 * H, lag.size))
        rows, cols, vals = [], [], []
        for k in range(H):
            if lag is not None:
                conv = [Ppy @ powers[k - 1 - j] @ Gy for j in range(k)]  # (2,) each: p, v rows
                D = Ppy @ powers[k]  # (2, n): coefficients of an axis' lag state in y_0
            for a in range(3):
                lagged = lag is not None and a < 2
                gain = Gam[:2] if lagged else zoh
                for c, r, x_cols, x_vals in (
                        (0, 6 * k + a, [self.Xi[k + 1, a], self.Xi[k, a], self.Xi[k, 7 + a]], [1.0, -1.0, -h]),
                        (1, 6 * k + 3 + a, [self.Xi[k + 1, 7 + a], self.Xi[k, 7 + a]], [1.0, -1.0])):
                    rows += [r] * (len(x_cols) + 1)
                    cols += x_cols + [self.Ui[k, a]]
                    vals += x_vals + [-gain[c]]
                    if lagged:
                        rows += [r] * k
                        cols += [self.Ui[j, a] for j in range(k)]
                        vals += [-float(conv[j][c]) for j in range(k)]
                        self.trans_Y[r, a::2] = D[c]
        A = sp.csc_matrix((vals, (rows, cols)), shape=(6 * H, self.nz))
        self.trans_A = A
        self.trans_b0 = beq
        self.trans_b = beq.copy()
        self.trans_y0 = None  # the lag state and the force offset the right-hand side is set for
        self.trans_force = np.zeros(3)
        self.trans_zoh = zoh
        self.trans_con = prog.AddLinearEqualityConstraint(A @ sp.diags(self.scale), beq, self.z)
        # Per-stage quadratic costs, [X_k, U_k] for k < H and X_H. (Splitting them into 3- to
        # 6-variable diagonal groups for SNOPT/IPOPT made no measurable difference.)
        self.costs = []
        for k in range(H):
            idx = np.concatenate([self.Xi[k], self.Ui[k]])
            n_loc = idx.size
            b = prog.AddQuadraticCost(np.eye(n_loc), np.zeros(n_loc), 0.0, self.z[idx], is_convex=True)
            self.costs.append((b, idx))
        b = prog.AddQuadraticCost(np.eye(NX), np.zeros(NX), 0.0, self.z[self.Xi[H]], is_convex=True)
        self.costs.append((b, self.Xi[H]))
        self.lin_cost = prog.AddLinearCost(np.zeros(self.nz), 0.0, self.z) if linear_cost_apart else None
        self.hessians_stale = True  # the quadratic costs' Hessians must be (re)written
        # Input rate |U_k - U_(k-1)|²_W for k = 1 .. H-1: constant convex costs on [U_(k-1), U_k]
        # (the k = 0 term, against the applied input, is part of stage 0's cost).
        self.rate_w = options.rate_weights
        self.rate_costs = []
        self.has_rate_cost = bool(np.any(self.rate_w > 0.0))
        self.aux = self.aux_scale = self.rate_channels = None
        if self.has_rate_cost and lifted_rates:
            ch = np.flatnonzero(self.rate_w > 0.0)
            self.rate_channels = ch
            n_aux = (H - 1) * ch.size
            self.aux = prog.NewContinuousVariables(n_aux, "d")
            wd = np.tile(self.rate_w[ch], H - 1)
            self.aux_scale = 1.0 / np.sqrt(2.0 * wd)
            # s_k U_k − s_(k−1) U_(k−1) − s_D D_k = 0 in the scaled variables.
            cur = self.Ui[1:, ch].ravel()
            prev = self.Ui[:-1, ch].ravel()
            rows = np.arange(n_aux)
            A = sp.csc_matrix((np.concatenate([self.scale[cur], -self.scale[prev], -self.aux_scale]),
                               (np.tile(rows, 3), np.concatenate([cur, prev, self.nz + rows]))),
                              shape=(n_aux, self.nz + n_aux))
            prog.AddLinearEqualityConstraint(A, np.zeros(n_aux), np.concatenate([self.z, self.aux]))
            prog.AddQuadraticCost(np.eye(n_aux), np.zeros(n_aux), 0.0, self.aux, is_convex=True)
        elif self.has_rate_cost:
            Wd = np.diag(self.rate_w)
            Qr = 2.0 * np.block([[Wd, -Wd], [-Wd, Wd]])
            for k in range(1, H):
                idx = np.concatenate([self.Ui[k - 1], self.Ui[k]])
                s_ = self.scale[idx]
                self.rate_costs.append(prog.AddQuadraticCost(Qr * np.outer(s_, s_), np.zeros(2 * nu), 0.0,
                                                             self.z[idx], is_convex=True))
        self.cidx = np.concatenate([self.Xi[:H], self.Ui], axis=1)  # (H, 13 + nu)
        sc = np.ones((H + 1, NX + nu))
        sc[:H] = self.scale[self.cidx]
        sc[H, :NX] = self.scale[self.Xi[H]]
        self.scale_stacked = sc
        self.scale_outer = sc[:, :, None] * sc[:, None, :]
        self._cost_key = None
        self._pushed_key = None
        self.counter = [0]
        # Committed inputs: the delayed channels of the first d stages (every channel of the first
        # arrival_stages) may be fixed to the inputs already on their way (input delay, plan arrival
        # delay; docs/nmpc.md); free (only the wrench bounds) when the caller gives none.
        self.d = d = max(0, min(int(options.committed_stages), H - 1))
        lo_u, hi_u = np.full(nu, -np.inf), np.full(nu, np.inf)
        if options.wrench_bounds is not None:
            lo, hi = (np.asarray(w, dtype=float) for w in options.wrench_bounds)
            lo_u[:6], hi_u[:6] = lo, hi
        self.fix_mask = mask = commit_pattern(options.delayed_channels, d, options.arrival_stages)
        self.free_lb, self.free_ub = np.tile(lo_u, (d, 1))[mask], np.tile(hi_u, (d, 1))[mask]
        self.fix_idx = self.Ui[:d][mask]
        self.fix_con = None
        if d > 0:
            self.fix_con = prog.AddBoundingBoxConstraint(self.free_lb / self.scale[self.fix_idx],
                                                         self.free_ub / self.scale[self.fix_idx],
                                                         self.z[self.fix_idx])
        # Effective bounds of the stage rows (H, n_stage) and the payload clearance (H, O); the
        # separation and obstacle rows of committed stages are relaxed (see set_relaxed).
        self.stage_lb_full = np.tile(model.stage_lb, (H, 1))
        self.stage_ub_full = np.tile(model.stage_ub, (H, 1))
        self.pay_lb_full = np.tile(model.obs_rho, (H, 1))
        self.stage_lb_eff, self.stage_ub_eff = self.stage_lb_full.copy(), self.stage_ub_full.copy()
        self.pay_lb_eff = self.pay_lb_full.copy()
        self.relaxed = 0
        # Wrench bounds on the other stages.
        if options.wrench_bounds is not None and d < H:
            idx = self.Ui[d:, :6].ravel()
            prog.AddBoundingBoxConstraint(np.tile(lo, H - d) / self.scale[idx], np.tile(hi, H - d) / self.scale[idx],
                                          self.z[idx])

    # ---- costs ------------------------------------------------------------------

    def update_costs(self, Xref: np.ndarray, Uref: np.ndarray, u_prev: np.ndarray | None = None) -> None:
        """Per-stage ``½ zᵀQz + bᵀz + c`` from the reference (H+1, 13) and wrench (H, 6).

        The attitude term ``q_att |E q|²`` with ``E`` the vector rows of
        ``L(q_ref⁻¹)`` has ``EᵀE = I - q_ref q_refᵀ`` (unit ``q_ref``); ``Q``
        only changes with the reference attitude, so it is rebuilt only then.
        Stage 0 also holds the rate term ``|U_0 - u_prev|²_W`` (``u_prev``, the
        input applied before the solve, ``nu``; zero when None).
        """
        p = self.options.params
        H, nu = self.H, self.nu
        nb = NX + nu
        w = np.empty((H + 1, nb))
        w[:, :NX] = np.concatenate([np.full(3, p.q_position), np.zeros(4), np.full(3, p.q_velocity),
                                    np.full(3, p.q_angular_velocity)])
        w[:, NX:] = np.concatenate([np.full(3, p.r_force), np.full(3, p.r_moment), np.full(nu - 6, p.r_lambda)])
        w[H] *= p.terminal_scale
        w[H, NX:] = 0.0
        qr = quat_normalize(Xref[:, Q_SLICE])
        key = (qr.tobytes(), id(p))
        if key != self._cost_key:
            Q = np.zeros((H + 1, nb, nb))
            Q[:, np.arange(nb), np.arange(nb)] = 2.0 * w
            att = 2.0 * p.q_attitude * np.where(np.arange(H + 1) == H, p.terminal_scale, 1.0)
            Q[:, 3:7, 3:7] = att[:, None, None] * (np.eye(4) - qr[:, :, None] * qr[:, None, :])
            Q[0, NX + np.arange(nu), NX + np.arange(nu)] += 2.0 * self.rate_w
            self.Qs = Q
            self.Qs_scaled = Q * self.scale_outer
            self._cost_key = key
        zref = np.zeros((H + 1, nb))
        zref[:, :NX] = Xref
        zref[:, Q_SLICE] = 0.0
        zref[:H, NX:NX + 6] = Uref
        b = -2.0 * w * zref
        c = np.sum(w * zref * zref, axis=1)
        if u_prev is not None:
            u_prev = np.asarray(u_prev, dtype=float)
            b[0, NX:] -= 2.0 * self.rate_w * u_prev
            c[0] += float(np.sum(self.rate_w * u_prev * u_prev))
        self.bs, self.cs = b, c
        bsc = b * self.scale_stacked
        if self.lin_cost is None:
            for k, (binding, idx) in enumerate(self.costs):
                n = idx.size
                binding.evaluator().UpdateCoefficients(self.Qs_scaled[k, :n, :n], bsc[k, :n], float(c[k]), True)
        else:
            if self.hessians_stale or self._pushed_key != key:
                for k, (binding, idx) in enumerate(self.costs):
                    n = idx.size
                    binding.evaluator().UpdateCoefficients(self.Qs_scaled[k, :n, :n], np.zeros(n), 0.0, True)
                self._pushed_key = key
                self.hessians_stale = False
            b_all = np.zeros(self.nz)
            b_all[self.cidx] = bsc[:H]
            b_all[self.Xi[H]] = bsc[H, :NX]
            self.lin_cost.evaluator().UpdateCoefficients(b_all, float(c.sum()))
        self.cost_Q = [self.Qs[k, :idx.size, :idx.size] for k, (_, idx) in enumerate(self.costs)]
        self.cost_b = [b[k, :idx.size] for k, (_, idx) in enumerate(self.costs)]
        self.cost_c = c

    def cost(self, z: np.ndarray) -> float:
        Z = z[self.cidx]  # (H, nb)
        zt = z[self.Xi[self.H]]
        H = self.H
        val = 0.5 * np.einsum("ki,kij,kj->", Z, self.Qs[:H], Z) + np.sum(self.bs[:H] * Z) + self.cs.sum()
        val += 0.5 * zt @ self.Qs[H, :NX, :NX] @ zt + self.bs[H, :NX] @ zt
        if self.has_rate_cost:
            dU = np.diff(z[self.Ui], axis=0)
            val += np.sum(self.rate_w * dU * dU)
        return float(val)

    def cost_gradient(self, z: np.ndarray) -> np.ndarray:
        grad = np.zeros_like(z)
        H = self.H
        Z = z[self.cidx]
        np.add.at(grad, self.cidx, np.einsum("kij,kj->ki", self.Qs[:H], Z) + self.bs[:H])
        zt = z[self.Xi[H]]
        grad[self.Xi[H]] += self.Qs[H, :NX, :NX] @ zt + self.bs[H, :NX]
        if self.has_rate_cost:
            g = 2.0 * self.rate_w * np.diff(z[self.Ui], axis=0)
            grad[self.Ui[1:]] += g
            grad[self.Ui[:-1]] -= g
        return grad

    # ---- constraint functions on the full variable vector ------------------------

    def rot_defects(self, z: np.ndarray, jac: bool):
        """Rotational defects (H, 7) and Jacobian blocks (H, 7, 17) over [S_k, S_k+1, M_k]."""
        X = z[self.Xi]
        U = z[self.Ui]
        S = X[:, ROT_COLS]
        if not jac:
            return S[1:] - self.model.rot_step(S[:-1], U[:, 3:6], jac=False)
        Sn, G = self.model.rot_step(S[:-1], U[:, 3:6])
        return S[1:] - Sn, rot_block(G)

    def rot_cols(self) -> np.ndarray:
        """Global columns (H, 17) of the rotational Jacobian blocks."""
        S = self.Xi[:, ROT_COLS]
        return np.concatenate([S[:-1], S[1:], self.Ui[:, 3:6]], axis=1)

    def stage_cols(self) -> np.ndarray:
        return np.concatenate([self.Xi[:-1, :7], self.Ui], axis=1)  # [p, q, U] (H, 7 + nu)

    def violation(self, z: np.ndarray, l1: bool = False):
        """Largest violation of every constraint at ``z``; with ``l1`` also the
        sum of the violations of the nonlinear constraints (for a merit function)."""
        m = self.model
        X = z[self.Xi]
        U = z[self.Ui]
        d = np.abs(self.rot_defects(z, False))
        g = m.stage(X[:-1, P_SLICE], X[:-1, Q_SLICE], U, jac=False)
        vs = np.maximum(np.maximum(self.stage_lb_eff - g, g - self.stage_ub_eff), 0.0)
        vp = np.maximum(self.pay_lb_eff - m.payload_clearance(X[1:, P_SLICE], jac=False), 0.0) if m.n_obs \
            else np.zeros(0)
        lin = np.abs(self.trans_A @ z - self.trans_b)
        x0v = np.abs(X[0] - self.x0)
        worst = max(lin.max(initial=0.0), x0v.max(), d.max(initial=0.0), vs.max(initial=0.0), vp.max(initial=0.0))
        if l1:
            # Every constraint the QP step satisfies to first order is in the merit, the linear
            # ones included: leaving the translational dynamics out made a step that repairs
            # them look like an ascent direction, and the line search stalled.
            return float(worst), float(d.sum() + vs.sum() + vp.sum() + lin.sum() + x0v.sum())
        return float(worst)

    def set_lag(self, y0: np.ndarray | None) -> None:
        """Right-hand side of the translational rows for the lag state ``y0`` (CableLag)."""
        if self.trans_Y is None:
            return
        self.trans_y0 = np.asarray(y0, dtype=float)
        self._set_trans_b()

    def set_force_offset(self, force) -> None:
        """Right-hand side of the translational rows with the constant world force ``force`` (3,)
        added to every stage's input (the offset-free prediction; zero: none)."""
        self.trans_force = np.asarray(force, dtype=float).ravel()[:3]
        self._set_trans_b()

    def _set_trans_b(self) -> None:
        b = self.trans_b0
        if self.trans_Y is not None and self.trans_y0 is not None:
            b = b + self.trans_Y @ self.trans_y0
        if np.any(self.trans_force != 0.0):
            c0, c1 = self.trans_zoh  # dt²/2m, dt/m: a constant force over the step
            b = b + np.tile(np.concatenate([c0 * self.trans_force, c1 * self.trans_force]), self.H)
        if not np.array_equal(b, self.trans_b):
            self.trans_b = b
            self.trans_con.evaluator().set_bounds(b, b)

    def set_x0(self, x0: np.ndarray) -> None:
        self.x0 = x0
        y0 = x0 / self.scale[self.Xi[0]]
        self.x0_con.evaluator().set_bounds(y0, y0)

    def set_relaxed(self, d: int) -> None:
        """Relax the separation and obstacle rows of stages ``0 .. d-1`` and the payload
        clearance of ``X_1 .. X_d``, all others as built (``d = 0``: none).

        With the delayed channels of the first ``d`` stages committed, the payload's horizontal
        path up to ``X_d`` and the cable directions of those stages are already decided by
        inputs in flight: the NMPC cannot change them, and imposing their clearances made the QP
        infeasible next to an obstacle (every solve failed while the team passed it). The
        tension rows stay (F_z and the roll/pitch moments are free)."""
        d = max(0, min(int(d), self.H))
        if d == self.relaxed:
            return
        n = self.model.n
        self.stage_lb_eff[:], self.stage_ub_eff[:] = self.stage_lb_full, self.stage_ub_full
        self.pay_lb_eff[:] = self.pay_lb_full
        self.stage_lb_eff[:d, n:] = -np.inf
        self.stage_ub_eff[:d, n:] = np.inf
        self.pay_lb_eff[:d] = -np.inf
        self.relaxed = d
        self.apply_relaxed()

    def apply_relaxed(self) -> None:
        """Push the effective bounds into the program (per program type)."""

    def set_committed(self, u_fixed: np.ndarray | None) -> None:
        """Fix ``U_0 .. U_(d-1)`` to ``u_fixed`` (d, nu), or free them (None)."""
        if self.fix_con is None:
            return
        sc = self.scale[self.fix_idx]
        if u_fixed is None:
            self.fix_con.evaluator().set_bounds(self.free_lb / sc, self.free_ub / sc)
        else:
            y = np.asarray(u_fixed, dtype=float)[: self.d][self.fix_mask] / sc
            self.fix_con.evaluator().set_bounds(y, y)



class CscPattern:
    """A fixed sparsity pattern; ``matrix(values)`` builds the CSC matrix quickly."""

    def __init__(self, rows, cols, n_rows: int, n_cols: int):
        rows = np.asarray(rows).ravel()
        cols = np.asarray(cols).ravel()
        self.nnz = rows.size
        self.shape = (n_rows, n_cols)
        order = np.lexsort((rows, cols))  # column-major
        self.order = order
        self.indices = rows[order].astype(np.int32)
        counts = np.bincount(cols, minlength=n_cols)
        self.indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)

        self._shared = None

    def matrix(self, values) -> sp.csc_matrix:
        data = np.asarray(values, dtype=float).ravel()[self.order]
        return sp.csc_matrix((data, self.indices, self.indptr), shape=self.shape)

    def refill(self, values) -> sp.csc_matrix:
        """:meth:`matrix` into one matrix kept by the pattern (its values overwritten in place:
        no new matrix and no format check per call). Valid until the next ``refill``."""
        if self._shared is None:
            self._shared = self.matrix(values)
        else:
            np.take(np.asarray(values, dtype=float).ravel(), self.order, out=self._shared.data)
        return self._shared

