"""Payload NMPC (paper section III-B, DESIGN.md section 3.1), plain Python.

:class:`PayloadNmpc` plans the payload's motion over a horizon of ``H`` steps
of ``dt`` and returns a :class:`Plan`. It is not a Drake system; the
event-triggered LeafSystem (``et_nmpc.py``) calls :meth:`PayloadNmpc.solve`.

Optimal control problem
-----------------------
State ``X = [p, q, v, Ω]`` (13, DESIGN.md section 1), input
``U = [F world (3), M body (3), λ (3N - 6)]``::

    min  Σ_{k<H} ( |eX_k|²_Q + |eU_k|²_R + |λ_k|²_Rλ + |U_k - U_{k-1}|²_RΔ ) + |eX_H|²_{QN}
    s.t. X_{k+1} = RK4(X_k, U_k, dt),  X_0 = x0,
         t_min ≤ |μ_ik| ≤ t_max,                       (cables i, stages k < H)
         d_min ≤ |x_ik - x_jk| ≤ d_max,                (pairs i < j)
         |S (x_ik - c_o)| ≥ ρ_o,  |S (p_k - c_o)| ≥ ρ_o  (obstacles o)
         U_k[delayed] = committed_k,  k < d            (only when given, see below)
         optional wrench bounds on [F, M].

The terms beyond DESIGN.md 3.1 (the input rate ``RΔ`` and the committed
stages) exist because the NMPC's input is not applied to the payload
directly: it is realised by the allocator, the quadrotors' cable controllers
and the cables, and the closed loop on the cable plant diverged when the plan
ignored that (see "Closed loop on the cable plant" below).

* ``eX`` stacks ``p - p_ref``, the attitude error, ``v - v_ref`` and
  ``Ω - Ω_ref`` with the weights ``q_position ... q_angular_velocity`` of
  :class:`~drake_etnmpc.config.params.NmpcParams`; ``QN = terminal_scale · Q``.
  ``eU = [F - mL(a_ref + g e3), M - (JL α_ref + Ω_ref × JL Ω_ref)]`` with
  weights ``r_force, r_moment``; ``λ`` is weighted by ``r_lambda``.
* Attitude error: the vector part of ``q_refᵀ ⊗ q`` (``rotations.quat_error_vector``),
  ``|·|² = sin²(θ/2)``. It is *linear* in ``q`` for a given reference, so
  the whole cost is a convex quadratic of the decision variables, and its
  square does not depend on the sign of ``q`` (no unwinding). (The paper
  writes ``log``; ``sin²(θ/2) ≈ θ²/4`` near the optimum, so ``q_attitude``
  weighs ``(θ/2)²``.)
* Cable forces are a *definition*, not variables (paper eq. 35):
  ``[RLᵀμ_1; ...; RLᵀμ_N] = P⁺ [RLᵀF; M] + N_p λ``
  (``allocation.allocation_matrices``); the tension bounds are constraints
  on ``|μ_i| = |RLᵀμ_i|``. The implied quadrotor positions are
  ``x_i = a_i + l_i μ_i/|μ_i|``; the separation only depends on the body
  frame quantities ``r_i + l_i RLᵀμ_i/|μ_i|``. Stage ``k`` uses ``X_k``
  (attitude, position) with ``U_k``; the payload's own obstacle clearance
  is imposed on ``X_1 ... X_H`` (``X_0`` is measured, not decided).
  Bounds are imposed on the norms themselves (smooth wherever the bounds
  hold, since every lower bound is positive; their linearisations have unit
  gradients, unlike squared norms, whose linearisation at a point 2 cm from an
  obstacle's axis asked the SQP for a 1.5 m step); ``S`` is ``diag(1,1,0)``
  for a vertical cylinder and the identity for a sphere; ``ρ_o`` is the
  radius plus ``max(obstacle.margin, nmpc.obstacle_margin)``.
* ``R(q)`` inside the constraints is the homogeneous quadratic form of the
  quaternion (equal to the rotation for ``|q| = 1``), so every Jacobian is a
  polynomial; RK4 keeps ``|q|`` within ~1e-9 of one over a horizon.

* Input rate (``r_force_rate``, ``r_moment_rate``, ``r_lambda_rate``,
  diagonal ``RΔ``): ``U_{-1}`` is the input applied just before the solve
  (``solve(..., u_prev=...)``; the ET-NMPC passes what the payload received
  over the last step). The rate terms are constant convex quadratics on
  ``[U_{k-1}, U_k]``; the ``k = 0`` term is folded into stage 0's cost.

Closed loop on the cable plant
------------------------------
The model's input is the cable wrench on the payload, but the team realises
it through the cable-direction loop of every quadrotor (Lee's S² controller,
``k_ξ = 36``, ``k_ω = 10.2``: ω_n = 6 rad/s, ζ = 0.85), which follows a new
cable direction with a group delay of about ``k_ω / k_ξ ≈ 0.28 s``. The
horizontal force, the yaw moment and λ need the cables to tilt and arrive
late (measured in closed loop: the horizontal force lags the command by
0.2-0.25 s); the vertical force and roll/pitch moments are tension
magnitudes along near-vertical cables and arrive at once. Two consequences:

* Bandwidth. With ``q_position = 200`` against ``r_force = 0.05`` the
  payload loop asked for ω_n ≈ 16 rad/s, well above the cable loop: the first
  plan asked 1.6 N sideways of a 0.232 kg payload, the cables could not
  follow, the measured state left the plan, the real-time iterations
  diverged and the run with it (11 m error in 4 s). The weights now keep the
  payload loop below the cable loop (see the defaults of
  :class:`~drake_etnmpc.config.params.NmpcParams`).
* Input delay ``L = NmpcParams.input_delay`` (s). The caller (the ET-NMPC)
  sends the delayed channels ``delayed_channels`` (F_x, F_y, M_z, λ) of the
  plan ``L`` early, so that the payload receives them when planned, and
  gives the solve the inputs the payload will receive over the first
  ``d = floor(L / dt)`` stages, which were sent before the solve:
  ``u_committed``. Those stages' delayed channels are fixed to them (bounds on
  the variables), so the plan's first predicted states account for what is
  already on its way; the stage that is only partly committed (``L/dt``
  fractional) is left free. The separation and obstacle constraints of the
  committed stages (payload clearance of ``X_1 .. X_d``, quadrotor clearance
  and separation of stages ``< d``) are dropped: those positions and cable
  directions are already decided, and imposing them made the problem
  infeasible next to an obstacle; tension bounds stay. Without
  ``u_committed`` the stages are free and the problem is DESIGN.md's.

Cable lag (optional, ``NmpcParams.cable_lag_wn > 0``, exclusive with the input
delay). Instead of a pure delay, the horizontal force the payload receives is
modelled as a linear lag of the commanded one, ``f = ω² / ((s² + 2ζωs + ω²)
(τs + 1)) u`` per axis (:class:`CableLag`), identified from closed-loop runs
on the cable plant (periodic and event-triggered paper-circle runs, commanded
against applied force from the tensions): ω = 9.8 rad/s, ζ = 0.785, τ = 0.067
s fits to 0.05-0.3 mN RMS where the pure 0.23 s delay leaves 0.3-1.8 mN. The
lag states are eliminated: the p, v rows of the horizontal axes carry the
commands of every earlier stage and a right-hand side linear in the lag state
at the solve (``lag_state``, propagated by the ET-NMPC from what it sent), so
the problem keeps its variables and its linear translational constraints.
The reference command for F_x, F_y is the reference force one group delay
(``2ζ/ω + τ``) ahead, so that the input cost does not fight the lag (without
it the ET plans settled at a 1-1.7 mm error). Nothing is sent early and the
plan is used up at ``k_j + N_kj`` as in DESIGN.md 3.2. Measured (paper-circle,
15 s, OSQP, after 2 s, with ``terminal_scale = 30``): periodic 0.18 mm
(0.28 mm with the delay), loose/medium/tight 0.86/0.57/0.21 mm with 18/21/46
solves (delay: 1.63/0.63/0.34 mm with 26/30/49); but one thrust command
sample of the start transient (4.31 N > 4.24 N) saturates, so it is not the
default (README, "Cable-lag model").

Dynamics, discretised with the project's own RK4 (paper eq. 23). The
translational part is linear with a constant force over the step, for which
RK4 is exact: ``p⁺ = p + dt v + dt²/2 (F/mL - g e3)``,
``v⁺ = v + dt (F/mL - g e3)``; it is a constant linear equality
constraint. Only the rotational part ``[q, Ω]`` (7 per stage, input ``M``)
is a nonlinear constraint: the RK4 map and its analytic Jacobian, batched
over stages.

Programs and evaluators
-----------------------
One ``MathematicalProgram`` per (solver, horizon), built once and cached;
every solve only updates it in place: ``X_0`` bounds (``set_bounds``), the
per-stage quadratic costs (``UpdateCoefficients`` with the reference at
``t + k dt``) and, for the SQP, the linearised constraints
(``UpdateCoefficients`` with sparse matrices of a fixed pattern).

Variable horizon: a shorter horizon (the event trigger shrinks it) uses its
own program, built on first use (3-20 ms for H = 10-40, N = 4) or ahead of
time with :meth:`PayloadNmpc.build`; no variables are wasted or fixed, and
the warm start is the last plan sampled at ``t + k dt`` (interpolated, so
solves off the ``dt`` grid stay warm), continued beyond its end by rolling
the reference wrench out.

Nonlinear constraints are numpy evaluators that compute values and analytic
Jacobians for a *block of stages* at once and return
``InitializeAutoDiff(value, J)``; pydrake passes AutoDiff vectors seeded
with the identity (checked; any other seed is handled with
``ExtractGradient``). AutoDiff values are dense per binding, so the stages
are grouped into chunks of about ``CHUNK_VARS`` variables (one evaluator
per chunk, never one per stage or scalar; 40-10000 made no measurable
difference at H = 20), and every evaluator declares its gradient sparsity
pattern, so SNOPT and IPOPT see the sparse Jacobian.

SNOPT and IPOPT are quasi-Newton (Drake gives them no Hessian) and start
from an identity Hessian every solve. The program's variables are therefore
scaled, ``y = z / s`` with ``s = 1/sqrt(cost curvature)``, so that the
cost Hessian in ``y`` is about the identity: this took warm-started solves
from ~30 (SNOPT) and >200 (IPOPT, iteration limit) to ~5 evaluations or
iterations. (Drake's ``SetVariableScaling`` does the same for SNOPT only.)

Solvers
-------
* ``"snopt"``, ``"ipopt"``: the full NLP, warm started as above (or, on
  the first call, from the reference wrench rolled out from ``x0``).
* ``"osqp"``: sequential quadratic programming with one QP program per
  horizon. The QP has the NLP's exact (quadratic) cost and the constraints
  linearised about the current iterate (rotational RK4, tension, separation
  and obstacle norms); the translational dynamics and ``X_0`` are exact.

  - Real-time iteration (default): ``NmpcParams.sqp_iterations`` QPs per
    call (or ``solve(..., sqp_iterations=)``; the ET-NMPC asks for more where
    the reference ahead leaves the constraint set, see ``et_nmpc.py``)
    from the shifted plan, full steps, Gauss-Newton Hessian (the cost's
    own); if the nonlinear violation is then above ``rti_tolerance``, up to
    ``sqp_extra_qps`` more QPs.
  - Converged (``solve(..., converge=True)``, and every cold start): a
    globalised SQP, which adds the constraints' curvature ``-Σ y ∇²g`` at
    the last QP multipliers to the QP Hessian (central differences of the
    analytic Jacobians, each stage block projected onto the PSD cone) and
    backtracks on an ℓ1 merit function; it stops when the step is below
    ``sqp_tolerance``. With the Gauss-Newton Hessian alone it crept for 200
    QPs on a problem with active tension bounds; with the curvature it
    converged in 12-13.

  - A real-time iteration that does not reach ``rti_tolerance`` (the
    measured state far from the warm start) is not returned as a failure at
    once: the globalised SQP runs from the better of the warm start and the
    last iterate, up to ``sqp_fallback_qps`` QPs, and its result is accepted
    when it satisfies ``rti_tolerance``.
  - The ℓ1 merit counts *every* constraint the QP step satisfies to first
    order, the linear ones (translational dynamics, ``X_0``) included, and
    the warm start satisfies the translational dynamics exactly (rolled out
    from ``x0``): with the linear constraints left out of the merit, a step
    that repaired them looked like an ascent direction and the line search
    stalled at α ≈ 6e-5 for 200 QPs (2-3 s per solve, then a failure).

Warm starts come from the last *successful* plan only; a failed real-time
iterate can be far from any solution, and warm-starting from it made
failures cascade in the closed loop.

``solve`` never raises because of the solver: a failed, infeasible or
limited solve returns the best iterate available (or the warm start) with
``success=False`` and the reason in ``status``; ``success`` also requires
the returned point to satisfy every constraint to ``feasibility_tolerance``
(``rti_tolerance`` for a real-time iteration).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff
from pydrake.solvers import (
    IpoptSolver,
    MathematicalProgram,
    OsqpSolver,
    SnoptSolver,
    SolverOptions,
)

from drake_etnmpc.control.allocation import allocation_matrices
from drake_etnmpc.core.state import P_SLICE, Q_SLICE, RIGID_BODY_STATE_SIZE, V_SLICE, W_SLICE
from drake_etnmpc.control.reference import make_reference
from drake_etnmpc.core.rotations import cross, quat_derivative, quat_normalize
from drake_etnmpc.config.params import SOLVERS, NmpcParams
from drake_etnmpc.config.scenario import Scenario

__all__ = ["Plan", "PayloadNmpc", "wrench_reference"]

# The payload state layout [p, q, v, Ω] (DESIGN.md 3.1), the plant's.
NX, P_IDX, Q_IDX, V_IDX, W_IDX = RIGID_BODY_STATE_SIZE, P_SLICE, Q_SLICE, V_SLICE, W_SLICE
# Rotational sub-state [q, Ω] inside X.
ROT_COLS = np.r_[3:7, 10:13]

#: Target number of variables of one evaluator binding (see module docstring).
CHUNK_VARS = 80
#: Smallest cable-force norm used when dividing by it (N).
_NORM_EPS = 1e-6


# --------------------------------------------------------------------------- plan


@dataclass
class Plan:
    """An NMPC solution: predicted states and inputs over the horizon.

    Attributes:
        t0: time of ``states[0]`` (s).
        dt: step (s).
        states: (H + 1, 13) predicted payload states ``[p, q, v, Ω]``.
        inputs: (H, 6 + n_lambda) ``[F world (N), M body (N m), λ]``, held
            constant over each step.
        horizon: ``H``.
        cost: objective value at the returned point.
        success: the solver converged and the point satisfies the constraints.
        status: solver status text.
        iterations: SQP: QPs solved; SNOPT/IPOPT: evaluations of the
            constraint Jacobian (≈ iterations; pydrake does not report the
            iteration count of these solvers).
        solve_time_s: wall time of ``solve`` (s), updates included.
        solver: ``"snopt"``, ``"ipopt"`` or ``"osqp"``.
        max_violation: largest constraint violation at the returned point
            (state units for dynamics, N and m for the norm constraints).
        u_prev: the input ``U_(-1)`` the rate term of ``U_0`` was measured
            against (``None`` for plans not made by :class:`PayloadNmpc`).
    """

    t0: float
    dt: float
    states: np.ndarray
    inputs: np.ndarray
    horizon: int
    cost: float
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    solver: str
    max_violation: float = float("nan")
    u_prev: np.ndarray | None = None

    def input_at(self, t: float) -> np.ndarray:
        """Input held at time ``t`` (zero-order hold, clamped to the stages)."""
        k = int(math.floor((t - self.t0) / self.dt + 1e-9))
        k = min(max(k, 0), self.horizon - 1)
        return self.inputs[k].copy()

    def state_at(self, t: float) -> np.ndarray:
        """Predicted state at ``t``: linear interpolation, unit quaternion."""
        s = min(max((t - self.t0) / self.dt, 0.0), float(self.horizon))
        k = min(int(math.floor(s)), self.horizon - 1)
        a = s - k
        x = (1.0 - a) * self.states[k] + a * self.states[k + 1]
        x[Q_IDX] = quat_normalize(x[Q_IDX])
        return x


def wrench_reference(system, ref) -> np.ndarray:
    """Reference wrench ``[mL(a + g e3), JL α + Ω × JL Ω]`` (T, 6) of a RefSample batch."""
    F = system.payload_mass * (ref.acceleration + np.array([0.0, 0.0, system.gravity]))
    Jw = ref.omega @ system.payload_inertia.T
    M = ref.alpha @ system.payload_inertia.T + cross(ref.omega, Jw)
    return np.concatenate([F, M], axis=-1)


# --------------------------------------------------------------------------- cable lag


class CableLag:
    """Linear lag model of the horizontal force realised by the cable layer.

    Per horizontal axis the force the payload receives, ``f``, follows the
    commanded ``u`` (zero-order hold) through
    ``f = ω² / ((s² + 2 ζ ω s + ω²)(τ s + 1)) u``: the cable-direction loop
    (``NmpcParams.cable_lag_wn``, ``cable_lag_zeta``) behind a first-order
    lag (``cable_lag_tau``; none when 0). The lag state per axis is
    ``[f, f', g]`` (``g`` the first-order stage, omitted when ``τ = 0``) and the
    lag state of both axes is stored state-major, ``y = [f_x, f_y, f'_x, f'_y,
    (g_x, g_y)]``. Everything here is exact for piecewise constant ``u``
    (matrix exponentials).

    Per axis the payload's ``(p, v)`` and the lag form the linear system
    ``s = (p, v, lag)``, ``ṗ = v``, ``v̇ = f / m``; over a step ``h``
    ``s⁺ = Φ s + Γ u`` (:meth:`matrices`).
    """

    def __init__(self, wn: float, zeta: float, mass: float, tau: float = 0.0):
        self.wn, self.zeta, self.mass, self.tau = float(wn), float(zeta), float(mass), float(tau)
        self.n = n = 3 if self.tau > 0.0 else 2  # lag states per axis
        w2 = self.wn * self.wn
        A = np.zeros((3 + n, 3 + n))  # [p, v, f, f', (g), u]
        A[0, 1] = 1.0
        A[1, 2] = 1.0 / self.mass
        A[2, 3] = 1.0
        A[3, 2], A[3, 3] = -w2, -2.0 * self.zeta * self.wn
        A[3, 4] = w2  # driven by g (n = 3) or directly by u (n = 2)
        if n == 3:
            A[4, 4], A[4, 5] = -1.0 / self.tau, 1.0 / self.tau
        self._A = A
        self._cache: dict[float, tuple] = {}

    @property
    def size(self) -> int:
        """Length of the lag state of both axes."""
        return 2 * self.n

    @property
    def group_delay(self) -> float:
        """Low-frequency group delay (s) of the lag: ``2 ζ / ω + τ``."""
        return 2.0 * self.zeta / self.wn + self.tau

    def matrices(self, h: float):
        """``(Φ (2+n, 2+n), Γ (2+n,))`` of one step ``h`` of ``s = (p, v, lag)``."""
        key = round(float(h), 12)
        out = self._cache.get(key)
        if out is None:
            from scipy.linalg import expm

            E = expm(self._A * h)
            k = 2 + self.n
            out = (E[:k, :k].copy(), E[:k, k].copy())
            self._cache[key] = out
        return out

    def steady(self, u_xy) -> np.ndarray:
        """The lag state at rest under the command ``u_xy`` (2,): ``f = g = u``, ``f' = 0``."""
        u = np.asarray(u_xy, dtype=float)
        Y = np.zeros((self.n, 2))
        Y[0] = u
        if self.n == 3:
            Y[2] = u
        return Y.ravel()

    def propagate(self, y: np.ndarray, u_xy, h: float) -> np.ndarray:
        """The lag state after ``h`` seconds of the constant command ``u_xy`` (2,)."""
        Phi, Gam = self.matrices(h)
        Y = np.asarray(y, dtype=float).reshape(self.n, 2)
        return (Phi[2:, 2:] @ Y + np.outer(Gam[2:], np.asarray(u_xy, dtype=float))).ravel()

    def roll(self, pv0: np.ndarray, y0: np.ndarray, u: np.ndarray, h: float):
        """``(pv (K+1, 2, 2), y (K+1, 2n))``: per axis ``(p, v)`` and the lag state over
        ``K`` steps of the commands ``u`` (K, 2) from ``pv0`` (2 axes, 2) and ``y0``."""
        Phi, Gam = self.matrices(h)
        K = u.shape[0]
        S = np.empty((K + 1, 2 + self.n, 2))
        S[0, :2] = np.asarray(pv0, dtype=float).T
        S[0, 2:] = np.asarray(y0, dtype=float).reshape(self.n, 2)
        for k in range(K):
            S[k + 1] = Phi @ S[k] + np.outer(Gam, u[k])
        return S[:, :2].transpose(0, 2, 1), S[:, 2:].reshape(K + 1, -1)


# --------------------------------------------------------------------------- model


def _rot_T(q: np.ndarray) -> np.ndarray:
    """``R(q)ᵀ`` of the homogeneous quadratic form (``|q|² R(q/|q|)ᵀ``), single q."""
    w, v = q[0], q[1:]
    return (w * w - v @ v) * np.eye(3) + 2.0 * np.outer(v, v) - 2.0 * w * _hat(v)


def _hat(a: np.ndarray) -> np.ndarray:
    """``hat`` of (K, 3) with one fancy assignment."""
    out = np.zeros(a.shape[:-1] + (3, 3))
    out[..., _HAT_ROW, _HAT_COL] = a[..., _HAT_SRC] * _HAT_SGN
    return out


_HAT_ROW = np.array([0, 0, 1, 1, 2, 2])
_HAT_COL = np.array([1, 2, 0, 2, 0, 1])
_HAT_SRC = np.array([2, 1, 2, 0, 1, 0])
_HAT_SGN = np.array([-1.0, 1.0, 1.0, -1.0, -1.0, 1.0])


class _Model:
    """Prediction model and constraint functions, batched over stages.

    Every function takes arrays with a leading stage axis ``K`` and returns
    values and Jacobian blocks; nothing here knows about MathematicalProgram.
    """

    def __init__(self, scenario: Scenario):
        sysp = scenario.system
        nm = scenario.nmpc
        self.mass = float(sysp.payload_mass)
        self.J = np.asarray(sysp.payload_inertia, dtype=float)
        self.Jinv = np.linalg.inv(self.J)
        self.g = float(sysp.gravity)
        self.dt = float(nm.dt)
        self.n = sysp.n_quads
        mats = allocation_matrices(sysp.attachments)
        self.mats = mats
        self.AF = mats.P_pinv[:, :3]
        self.AM = mats.P_pinv[:, 3:]
        self.Nl = mats.null
        self.n_lambda = mats.n_lambda
        self.nu = 6 + self.n_lambda
        self.r = np.asarray(sysp.attachments, dtype=float)
        self.l = np.asarray(sysp.cable_lengths, dtype=float)
        self.pi, self.pj = np.triu_indices(self.n, 1)
        self.n_pairs = self.pi.size
        obs = scenario.obstacles
        self.n_obs = len(obs)
        self.obs_c = np.array([o.center for o in obs], dtype=float).reshape(-1, 3)
        self.obs_mask = np.array([[1.0, 1.0, 0.0] if o.kind == "cylinder" else [1.0, 1.0, 1.0] for o in obs]).reshape(
            -1, 3
        )
        self.obs_rho = np.array([o.radius + max(o.margin, nm.obstacle_margin) for o in obs], dtype=float)
        # Rows of one stage's inequality block: tensions, separations, quad clearances.
        self.n_stage = self.n + self.n_pairs + self.n * self.n_obs
        self.stage_lb = np.concatenate(
            [np.full(self.n, nm.tension_min), np.full(self.n_pairs, nm.separation_min),
             np.repeat(self.obs_rho, self.n)]
        )
        self.stage_ub = np.concatenate(
            [np.full(self.n, nm.tension_max), np.full(self.n_pairs, nm.separation_max),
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
        Xn[:, P_IDX] = X[:, P_IDX] + h * X[:, V_IDX] + 0.5 * h * h * a
        Xn[:, V_IDX] = X[:, V_IDX] + h * a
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
                    - b[:, :, :, None] * v[:, None, None, :] - w[:, None, None, None] * _hat(b))
        dq = np.concatenate([dw[..., None], dv], axis=3)
        R = s[:, None, None] * eye3 + 2.0 * v[:, :, None] * v[:, None, :] + 2.0 * w[:, None, None] * _hat(v)
        return Rb, dq, R

    def payload_clearance(self, p: np.ndarray, jac: bool = True):
        """Clearance ``|S (p - c)|`` of the payload to every obstacle: (K, O) and (K, O, 3)."""
        e = (p[:, None, :] - self.obs_c[None]) * self.obs_mask[None]
        g = np.sqrt(np.maximum(np.einsum("koi,koi->ko", e, e), _NORM_EPS**2))
        if not jac:
            return g
        return g, e / g[..., None]


# --------------------------------------------------------------------------- programs


def _rot_block(G: np.ndarray) -> np.ndarray:
    """Defect Jacobian blocks (K, 7, 17) over ``[S_k, S_k+1, M_k]`` from ``∂S⁺/∂[S, M]``."""
    K = G.shape[0]
    blk = np.empty((K, 7, 17))
    blk[:, :, 0:7] = -G[:, :, :7]
    blk[:, :, 7:14] = np.eye(7)
    blk[:, :, 14:17] = -G[:, :, 7:]
    return blk


def _chunks(n_items: int, per_item_vars: int, target: int | None = None) -> list[tuple[int, int]]:
    """Split ``range(n_items)`` into contiguous chunks of about ``target`` variables."""
    target = CHUNK_VARS if target is None else target
    size = max(1, int(round(target / max(per_item_vars, 1))))
    n_chunks = max(1, int(math.ceil(n_items / size)))
    edges = np.linspace(0, n_items, n_chunks + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


class _BlockEvaluator:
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


class _ProgramBase:
    """Variables, costs, ``X_0`` and the linear translational dynamics of one horizon."""

    def __init__(self, nmpc: "PayloadNmpc", horizon: int, scale: np.ndarray | None = None):
        model = nmpc.model
        self.model = model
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
        lag = nmpc.cable_lag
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
        # Input rate |U_k - U_(k-1)|²_W for k = 1 .. H-1: constant convex costs on [U_(k-1), U_k]
        # (the k = 0 term, against the applied input, is part of stage 0's cost).
        self.rate_w = nmpc.rate_weights()
        self.rate_costs = []
        if np.any(self.rate_w > 0.0):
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
        self.counter = [0]
        # Committed inputs: the delayed channels of the first d stages may be fixed to the inputs already sent to the
        # lower layer (input delay, see the module docstring); free (only the wrench bounds)
        # when the caller gives none.
        self.d = d = max(0, min(int(nmpc.committed_stages), H - 1))
        lo_u, hi_u = np.full(nu, -np.inf), np.full(nu, np.inf)
        if nmpc.wrench_bounds is not None:
            lo, hi = (np.asarray(w, dtype=float) for w in nmpc.wrench_bounds)
            lo_u[:6], hi_u[:6] = lo, hi
        mask = nmpc.delayed_channels
        self.free_lb, self.free_ub = np.tile(lo_u[mask], d), np.tile(hi_u[mask], d)
        self.fix_idx = self.Ui[:d][:, mask].ravel()
        self.fix_mask = mask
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
        if nmpc.wrench_bounds is not None and d < H:
            idx = self.Ui[d:, :6].ravel()
            prog.AddBoundingBoxConstraint(np.tile(lo, H - d) / self.scale[idx], np.tile(hi, H - d) / self.scale[idx],
                                          self.z[idx])

    # ---- costs ------------------------------------------------------------------

    def update_costs(self, nmpc: "PayloadNmpc", Xref: np.ndarray, Uref: np.ndarray,
                     u_prev: np.ndarray | None = None) -> None:
        """Per-stage ``½ zᵀQz + bᵀz + c`` from the reference (H+1, 13) and wrench (H, 6).

        The attitude term ``q_att |E q|²`` with ``E`` the vector rows of
        ``L(q_ref⁻¹)`` has ``EᵀE = I - q_ref q_refᵀ`` (unit ``q_ref``); ``Q``
        only changes with the reference attitude, so it is rebuilt only then.
        Stage 0 also holds the rate term ``|U_0 - u_prev|²_W`` (``u_prev``, the
        input applied before the solve, ``nu``; zero when None).
        """
        p = nmpc.params
        H, nu = self.H, self.nu
        nb = NX + nu
        w = np.empty((H + 1, nb))
        w[:, :NX] = np.concatenate([np.full(3, p.q_position), np.zeros(4), np.full(3, p.q_velocity),
                                    np.full(3, p.q_angular_velocity)])
        w[:, NX:] = np.concatenate([np.full(3, p.r_force), np.full(3, p.r_moment), np.full(nu - 6, p.r_lambda)])
        w[H] *= p.terminal_scale
        w[H, NX:] = 0.0
        qr = quat_normalize(Xref[:, Q_IDX])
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
        zref[:, Q_IDX] = 0.0
        zref[:H, NX:NX + 6] = Uref
        b = -2.0 * w * zref
        c = np.sum(w * zref * zref, axis=1)
        if u_prev is not None:
            u_prev = np.asarray(u_prev, dtype=float)
            b[0, NX:] -= 2.0 * self.rate_w * u_prev
            c[0] += float(np.sum(self.rate_w * u_prev * u_prev))
        self.bs, self.cs = b, c
        bsc = b * self.scale_stacked
        for k, (binding, idx) in enumerate(self.costs):
            n = idx.size
            binding.evaluator().UpdateCoefficients(self.Qs_scaled[k, :n, :n], bsc[k, :n], float(c[k]), True)
        self.cost_Q = [self.Qs[k, :idx.size, :idx.size] for k, (_, idx) in enumerate(self.costs)]
        self.cost_b = [b[k, :idx.size] for k, (_, idx) in enumerate(self.costs)]
        self.cost_c = c

    def cost(self, z: np.ndarray) -> float:
        Z = z[self.cidx]  # (H, nb)
        zt = z[self.Xi[self.H]]
        H = self.H
        val = 0.5 * np.einsum("ki,kij,kj->", Z, self.Qs[:H], Z) + np.sum(self.bs[:H] * Z) + self.cs.sum()
        val += 0.5 * zt @ self.Qs[H, :NX, :NX] @ zt + self.bs[H, :NX] @ zt
        if self.rate_costs:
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
        if self.rate_costs:
            g = 2.0 * self.rate_w * np.diff(z[self.Ui], axis=0)
            grad[self.Ui[1:]] += g
            grad[self.Ui[:-1]] -= g
        return grad

    # ---- constraint functions on the full variable vector ------------------------

    def _rot_all(self, z: np.ndarray, jac: bool):
        """Rotational defects (H, 7) and Jacobian blocks (H, 7, 17) over [S_k, S_k+1, M_k]."""
        X = z[self.Xi]
        U = z[self.Ui]
        S = X[:, ROT_COLS]
        if not jac:
            return S[1:] - self.model.rot_step(S[:-1], U[:, 3:6], jac=False)
        Sn, G = self.model.rot_step(S[:-1], U[:, 3:6])
        return S[1:] - Sn, _rot_block(G)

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
        d = np.abs(self._rot_all(z, False))
        g = m.stage(X[:-1, P_IDX], X[:-1, Q_IDX], U, jac=False)
        vs = np.maximum(np.maximum(self.stage_lb_eff - g, g - self.stage_ub_eff), 0.0)
        vp = np.maximum(self.pay_lb_eff - m.payload_clearance(X[1:, P_IDX], jac=False), 0.0) if m.n_obs \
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
        b = self.trans_b0 + self.trans_Y @ np.asarray(y0, dtype=float)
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
        self._apply_relaxed()

    def _apply_relaxed(self) -> None:
        """Push the effective bounds into the program (per program type)."""

    def set_committed(self, u_fixed: np.ndarray | None) -> None:
        """Fix ``U_0 .. U_(d-1)`` to ``u_fixed`` (d, nu), or free them (None)."""
        if self.fix_con is None:
            return
        sc = self.scale[self.fix_idx]
        if u_fixed is None:
            self.fix_con.evaluator().set_bounds(self.free_lb / sc, self.free_ub / sc)
        else:
            y = np.asarray(u_fixed, dtype=float)[: self.d][:, self.fix_mask].ravel() / sc
            self.fix_con.evaluator().set_bounds(y, y)


class _NlpProgram(_ProgramBase):
    """The full NLP for SNOPT or IPOPT."""

    def __init__(self, nmpc: "PayloadNmpc", horizon: int, solver_name: str):
        # SNOPT and IPOPT start from an identity Hessian (quasi-Newton): scaling every variable
        # by 1/sqrt(its cost curvature) cut SNOPT's evaluations per warm-started solve from ~30
        # to ~6 (H = 20, N = 4). (Drake's SetVariableScaling does the same for SNOPT only.)
        super().__init__(nmpc, horizon, nmpc.variable_scaling(horizon))
        m = self.model
        H, nu = self.H, self.nu
        prog = self.prog
        self.solver_name = solver_name
        scale = self.scale
        # Rotational dynamics, chunks of stages [a, b): vars S_a..S_b, M_a..M_{b-1}.
        S_idx = self.Xi[:, ROT_COLS]
        for a, b in _chunks(H, 10):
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
            ev = _BlockEvaluator(fn, var_idx.size, 7 * K, R, C, scale[var_idx], self.counter if a == 0 else None)
            bnd = prog.AddConstraint(ev, np.zeros(7 * K), np.zeros(7 * K), self.z[var_idx], "rk4_rotation")
            bnd.evaluator().SetGradientSparsityPattern(ev.pattern)
        # Stage inequalities, chunks of stages: vars [p_k, q_k, U_k].
        ns, nc = m.n_stage, 7 + nu
        stage_idx = self.stage_cols()
        self.stage_bindings = []
        self.pay_binding = None
        for a, b in _chunks(H, nc):
            K = b - a
            var_idx = stage_idx[a:b].ravel()
            kk = np.arange(K)
            R = np.broadcast_to((ns * kk[:, None] + np.arange(ns))[:, :, None], (K, ns, nc))
            C = np.broadcast_to((nc * kk[:, None] + np.arange(nc))[:, None, :], (K, ns, nc))
            # p only enters the obstacle rows: drop the structurally zero entries.
            keep = np.ones((K, ns, nc), dtype=bool)
            keep[:, : m.n + m.n_pairs, 0:3] = False
            ev = _BlockEvaluator(self._make_stage_fn(K, keep), var_idx.size, ns * K, R[keep], C[keep],
                                 scale[var_idx])
            lb = np.tile(m.stage_lb, K)
            ub = np.tile(m.stage_ub, K)
            bnd = prog.AddConstraint(ev, lb, ub, self.z[var_idx], "cable_stage")
            bnd.evaluator().SetGradientSparsityPattern(ev.pattern)
            self.stage_bindings.append((bnd, a, b))
        # Payload clearance on X_1..X_H.
        if m.n_obs:
            O = m.n_obs
            var_idx = self.Xi[1:, P_IDX].ravel()
            kk = np.arange(H)
            R = np.broadcast_to((O * kk[:, None] + np.arange(O))[:, :, None], (H, O, 3))
            C = np.broadcast_to((3 * kk[:, None] + np.arange(3))[:, None, :], (H, O, 3))

            def pay_fn(x, jac, K=H):
                return m.payload_clearance(x.reshape(K, 3), jac)

            ev = _BlockEvaluator(pay_fn, var_idx.size, O * H, R, C, scale[var_idx])
            bnd = prog.AddConstraint(ev, np.tile(m.obs_rho, H), np.full(O * H, np.inf), self.z[var_idx],
                                     "payload_clearance")
            bnd.evaluator().SetGradientSparsityPattern(ev.pattern)
            self.pay_binding = bnd
        if solver_name == "snopt":
            self.solver = SnoptSolver()
        else:
            self.solver = IpoptSolver()
        self.options = nmpc._solver_options(solver_name, self.nz)

    def _apply_relaxed(self) -> None:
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
            return S[1:] - Sn, _rot_block(G)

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
        result = self.solver.Solve(self.prog, z_init / self.scale, self.options)
        z = result.GetSolution(self.z) * self.scale
        if self.solver_name == "snopt":
            info = int(result.get_solver_details().info)
            ok = info in (1, 2, 3)
            status = f"snopt info {info} ({result.get_solution_result().name})"
        else:
            det = result.get_solver_details()
            ok = result.is_success()
            status = f"ipopt {det.ConvertStatusToString()}"
        return z, ok, status, self.counter[0], None


class _SqpProgram(_ProgramBase):
    """The QP of one SQP iteration (OSQP): exact cost, linearised constraints."""

    def __init__(self, nmpc: "PayloadNmpc", horizon: int):
        super().__init__(nmpc, horizon)
        m = self.model
        H, nu = self.H, self.nu
        prog = self.prog
        # Rotational dynamics: 7H rows, blocks (H, 7, 17).
        self.rot_pattern = _CscPattern(np.broadcast_to((7 * np.arange(H)[:, None] + np.arange(7))[:, :, None],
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
        self.stage_pattern = _CscPattern(R[keep], C[keep], ns * H, self.nz)
        self.stage_lb = np.tile(m.stage_lb, H)
        self.stage_ub = np.tile(m.stage_ub, H)
        self.stage_con = prog.AddLinearConstraint(self.stage_pattern.matrix(np.ones(self.stage_pattern.nnz)),
                                                  self.stage_lb, self.stage_ub, self.z)
        if m.n_obs:
            O = m.n_obs
            R = np.broadcast_to((O * np.arange(H)[:, None] + np.arange(O))[:, :, None], (H, O, 3))
            C = np.broadcast_to(self.Xi[1:, None, 0:3], (H, O, 3))
            self.pay_pattern = _CscPattern(R, C, O * H, self.nz)
            self.pay_lb = np.tile(m.obs_rho, H)
            self.pay_con = prog.AddLinearConstraint(self.pay_pattern.matrix(np.ones(self.pay_pattern.nnz)),
                                                    self.pay_lb, np.full(O * H, np.inf), self.z)
        self.solver = OsqpSolver()
        self.options = nmpc._solver_options("osqp", self.nz)
        self.options_converge = nmpc._solver_options("osqp-converge", self.nz)

    def linearise(self, z: np.ndarray) -> None:
        """Update the QP's constraints to the linearisation about ``z``."""
        m = self.model
        d, blk = self._rot_all(z, True)
        A = self.rot_pattern.matrix(blk)
        self.rot_con.evaluator().UpdateCoefficients(A, A @ z - d.ravel())
        X = z[self.Xi]
        U = z[self.Ui]
        g, Jb = m.stage(X[:-1, P_IDX], X[:-1, Q_IDX], U)
        A = self.stage_pattern.matrix(Jb[self.stage_keep])
        off = A @ z - g.ravel()
        self.stage_con.evaluator().UpdateCoefficients(A, self.stage_lb_eff.ravel() + off,
                                                      self.stage_ub_eff.ravel() + off)
        if m.n_obs:
            gp, Jp = m.payload_clearance(X[1:, P_IDX])
            A = self.pay_pattern.matrix(Jp)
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
            g, Jg = m.payload_clearance(X[1:, P_IDX])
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
            binding.evaluator().UpdateCoefficients(T, self.cost_b[k] - Wp @ z[idx], 0.0, True)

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
        options = self.options_converge if converge else self.options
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
            dz = result.GetSolution(self.z) - z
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
        if converge:  # back to the plain cost for the next (real-time) solve
            for k, (binding, idx) in enumerate(self.costs):
                binding.evaluator().UpdateCoefficients(self.cost_Q[k], self.cost_b[k], self.cost_c[k], True)
        if ok:
            status = f"osqp sqp: {n_qp} qp, last step {step:.2e}" + ("" if alpha == 1.0 else f" (α {alpha:.2g})")
        return z, ok, status, n_qp, worst

    def _nonlinear_bindings(self):
        out = [self.rot_con, self.stage_con]
        if self.model.n_obs:
            out.append(self.pay_con)
        return out


class _CscPattern:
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

    def matrix(self, values) -> sp.csc_matrix:
        data = np.asarray(values, dtype=float).ravel()[self.order]
        return sp.csc_matrix((data, self.indices, self.indptr), shape=self.shape)


# --------------------------------------------------------------------------- NMPC


class PayloadNmpc:
    """NMPC of the payload pose with the wrench and null-space coefficients as inputs.

    Args:
        scenario: the scenario; uses ``system``, ``reference``, ``nmpc``
            (:class:`~drake_etnmpc.config.params.NmpcParams`) and ``obstacles``.
        solver: ``"snopt"``, ``"ipopt"`` or ``"osqp"`` (SQP); default
            ``scenario.nmpc.solver``.
        horizon: the largest horizon (steps); default ``scenario.nmpc.horizon``.
        wrench_bounds: optional ``(lower (6,), upper (6,))`` bounds on
            ``[F, M]`` at every stage.
        solver_options: extra options for the solver (names as the solver
            spells them), overriding the defaults of :meth:`_solver_options`.

    Attributes:
        n_lambda: ``3N - 6``.
        max_horizon: the largest horizon.
        dt: step (s).
        last_plan: the last returned :class:`Plan` (or None).
    """

    def __init__(self, scenario: Scenario, *, solver: str | None = None, horizon: int | None = None,
                 wrench_bounds=None, solver_options: dict | None = None):
        self.scenario = scenario
        self.params: NmpcParams = scenario.nmpc
        self.solver = (solver or self.params.solver).lower()
        if self.solver not in SOLVERS:
            raise ValueError(f"solver {solver!r}: must be one of {', '.join(SOLVERS)}")
        self.max_horizon = int(horizon if horizon is not None else self.params.horizon)
        if self.max_horizon < 1:
            raise ValueError(f"horizon {horizon}: must be at least 1")
        self.dt = float(self.params.dt)
        self.model = _Model(scenario)
        self.n_lambda = self.model.n_lambda
        self.n_inputs = self.model.nu
        self.wrench_bounds = wrench_bounds
        #: Input delay (s) of the lower layer (``NmpcParams.input_delay``), and the whole
        #: stages of it that a caller can commit (``u_committed``).
        self.input_delay = float(self.params.input_delay)
        self.committed_stages = int(math.floor(self.input_delay / self.dt + 1e-9))
        #: Input channels (nu, bool) the lower layer realises with that delay: the horizontal
        #: force, the yaw moment and λ (cable tilt); F_z, M_x, M_y (tension magnitudes) are
        #: realised at once.
        self.delayed_channels = np.ones(self.n_inputs, dtype=bool)
        self.delayed_channels[[2, 3, 4]] = False
        #: Cable-lag model of F_x, F_y (:class:`CableLag`), or None (``cable_lag_wn = 0``).
        self.cable_lag = (CableLag(self.params.cable_lag_wn, self.params.cable_lag_zeta, self.model.mass,
                                   self.params.cable_lag_tau) if self.params.cable_lag_wn > 0.0 else None)
        self.extra_options = dict(solver_options or {})
        self.reference = make_reference(scenario.reference)
        self._programs: dict[int, _ProgramBase] = {}
        self.build_time_s: dict[int, float] = {}
        self.last_plan: Plan | None = None
        self._warm_plan: Plan | None = None  # the last successful plan (warm starts)

    # ---- programs ---------------------------------------------------------------

    def program(self, horizon: int) -> _ProgramBase:
        """The (cached) program of ``horizon`` steps, built on first use."""
        prog = self._programs.get(horizon)
        if prog is None:
            t0 = time.perf_counter()
            if self.solver == "osqp":
                prog = _SqpProgram(self, horizon)
            else:
                prog = _NlpProgram(self, horizon, self.solver)
            self._programs[horizon] = prog
            self.build_time_s[horizon] = time.perf_counter() - t0
        return prog

    def variable_scaling(self, horizon: int) -> np.ndarray:
        """``1/sqrt(cost curvature)`` of every decision variable ``[X.ravel(), U.ravel()]``."""
        p = self.params
        wx = 2.0 * np.concatenate([np.full(3, p.q_position), np.full(4, p.q_attitude), np.full(3, p.q_velocity),
                                   np.full(3, p.q_angular_velocity)])
        wu = 2.0 * np.concatenate([np.full(3, p.r_force), np.full(3, p.r_moment), np.full(self.n_lambda, p.r_lambda)])
        wu = wu + 4.0 * self.rate_weights()  # an interior stage's share of the rate terms
        WX = np.tile(wx, (horizon + 1, 1))
        WX[-1] *= max(p.terminal_scale, 1e-6)
        d = np.concatenate([WX.ravel(), np.tile(wu, horizon)])
        return 1.0 / np.sqrt(np.maximum(d, 1e-2))

    def rate_weights(self) -> np.ndarray:
        """Diagonal weights (nu,) of the input-rate term ``|U_k - U_(k-1)|²``."""
        p = self.params
        return np.concatenate([np.full(3, p.r_force_rate), np.full(3, p.r_moment_rate),
                               np.full(self.n_lambda, p.r_lambda_rate)]).astype(float)

    def build(self, horizons=None) -> None:
        """Build the programs of ``horizons`` now (default ``horizon_min ... max_horizon``), so
        that an event-triggered loop never pays a build inside a solve."""
        if horizons is None:
            horizons = range(min(self.params.horizon_min, self.max_horizon), self.max_horizon + 1)
        for h in horizons:
            self.program(int(h))

    def _solver_options(self, which: str, n_vars: int) -> SolverOptions:
        opts = SolverOptions()
        p = self.params
        if which == "snopt":
            sid = SnoptSolver().solver_id()
            defaults = {
                "Major optimality tolerance": 1e-5,
                "Major feasibility tolerance": 1e-6,
                "Minor feasibility tolerance": 1e-6,
                "Major iterations limit": int(p.max_iterations),
                "Iterations limit": 100000,
                "Superbasics limit": int(n_vars + 1),
                # Drake starts SNOPT cold each solve; letting one QP add all superbasics at
                # once (default 99) saved ~one major iteration (~20 %).
                "New superbasics limit": int(n_vars + 1),
                "Verify level": -1,  # no finite-difference check of our analytic Jacobians
            }
        elif which == "ipopt":
            sid = IpoptSolver().solver_id()
            defaults = {
                "tol": 1e-5,
                "constr_viol_tol": 1e-6,
                "acceptable_tol": 1e-4,
                "max_iter": int(p.max_iterations),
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
        else:
            sid = OsqpSolver().solver_id()
            converge = which == "osqp-converge"
            defaults = {
                "eps_abs": 1e-7 if converge else 1e-5,
                "eps_rel": 1e-7 if converge else 1e-5,
                "max_iter": 20000 if converge else 4000,
                "polishing": 1 if converge else 0,
                "warm_starting": 1,
                "verbose": 0,
            }
            which = "osqp"
        for k, v in {**defaults, **self.extra_options}.items():
            opts.SetOption(sid, k, v)
        return opts

    # ---- solve ------------------------------------------------------------------

    def references(self, t: float, horizon: int):
        """Reference states (H+1, 13) and wrenches (H, 6) at ``t + k dt``."""
        ts = t + self.dt * np.arange(horizon + 1)
        ref = self.reference.evaluate_many(ts)
        Xref = ref.state()
        Uref = wrench_reference(self.scenario.system, ref)[:-1]
        if self.cable_lag is not None:
            # The command whose lagged response is the reference force: to first order the
            # reference force one group delay ahead (the lag's DC group delay).
            lead = self.cable_lag.group_delay
            Uref[:, :2] = wrench_reference(self.scenario.system, self.reference.evaluate_many(ts[:-1] + lead))[:, :2]
        return Xref, Uref

    def reference_admissible(self, t: float, horizon: int | None = None) -> bool:
        """Whether the reference over ``[t, t + H dt]`` satisfies this NMPC's constraints.

        The reference states with the reference wrenches and ``λ = 0`` (the team in its
        nominal formation around the reference pose) are checked against the stage rows
        (tension, separation and quadrotor-obstacle bounds of stages ``0 .. H-1``) and the
        payload's obstacle clearance (``X_1 .. X_H``), the rows :meth:`solve` imposes.
        The ET-NMPC's horizon rule uses it: a terminal region around a reference that
        leaves the constraint set (a reference through an obstacle) is not admissible, so
        the horizon must not shrink there (:func:`~drake_etnmpc.nmpc.trigger.next_horizon`).

        Args:
            t: start time (s).
            horizon: stages to look ahead (default ``max_horizon``).

        Returns:
            True when every row holds (within 1e-9).
        """
        H = self.max_horizon if horizon is None else int(horizon)
        m = self.model
        Xref, Uref = self.references(t, H)
        U = np.concatenate([Uref, np.zeros((H, m.nu - Uref.shape[1]))], axis=1)
        g = m.stage(Xref[:-1, P_IDX], Xref[:-1, Q_IDX], U, jac=False)
        tol = 1e-9
        if np.any(g < m.stage_lb - tol) or np.any(g > m.stage_ub + tol):
            return False
        if m.n_obs and np.any(m.payload_clearance(Xref[1:, P_IDX], jac=False) < m.obs_rho - tol):
            return False
        return True

    def warm_start(self, t: float, x0: np.ndarray, horizon: int, Xref: np.ndarray, Uref: np.ndarray):
        """Initial guess ``(X (H+1, 13), U (H, nu), cold)``: the last *successful* plan shifted
        to ``t`` (up to and including its end), else (``cold``) the reference wrench rolled
        out from ``x0``.

        A failed plan is never a warm start: the iterate of a real-time iteration that did
        not reach feasibility can be far from any solution, and starting the next solve
        there made failures cascade in the closed loop.
        """
        H = horizon
        nu = self.n_inputs
        X = np.empty((H + 1, NX))
        U = np.empty((H, nu))
        plan = self._warm_plan
        dt = self.dt
        # A plan that has just run out (t at its end: the ET-NMPC's forced trigger under the lag
        # model) still gives the predicted state now; beyond it the rollout is the same as cold,
        # but the solve stays a real-time iteration (1 QP instead of a converged SQP).
        usable = plan is not None and -1e-9 <= t - plan.t0 <= plan.horizon * dt + 1e-9
        if not usable:
            X[:] = Xref
            U[:, :6] = Uref
            U[:, 6:] = 0.0
            X[0] = x0
            for k in range(H):  # roll the reference wrench out from x0
                X[k + 1] = self.model.step(X[k], U[k])[0]
            return X, U, True
        # The previous plan, sampled at t + k dt (exact for whole-step shifts), then the
        # reference wrench (and the last λ) rolled out beyond its end.
        t_end = plan.t0 + plan.horizon * dt
        n_keep = min(H, int(math.floor((t_end - t) / dt + 1e-9)))
        for k in range(n_keep + 1):
            X[k] = plan.state_at(t + k * dt)
        for k in range(n_keep):
            U[k] = plan.input_at(t + k * dt)
        lam = plan.inputs[-1, 6:]
        if np.dot(X[0, Q_IDX], x0[Q_IDX]) < 0:
            X[: n_keep + 1, Q_IDX] *= -1.0
        for k in range(n_keep, H):
            U[k, :6] = Uref[k]
            U[k, 6:] = lam
            X[k + 1] = self.model.step(X[k], U[k])[0]
        X[0] = x0
        return X, U, False

    def _roll_translation(self, X: np.ndarray, U: np.ndarray, y0: np.ndarray | None = None) -> None:
        """Make the warm start satisfy the (linear, exact) translational dynamics from ``X[0]``
        under ``U`` (and the cable lag from ``y0``), in place, so that every point on a step
        from it does too."""
        h = self.dt
        a = U[:, :3] / self.model.mass - np.array([0.0, 0.0, self.model.g])
        v = X[0, V_IDX] + h * np.cumsum(a, axis=0)
        X[1:, V_IDX] = v
        vk = np.vstack([X[0, V_IDX], v[:-1]])
        X[1:, P_IDX] = X[0, P_IDX] + np.cumsum(h * vk + 0.5 * h * h * a, axis=0)
        if self.cable_lag is not None and y0 is not None:
            pv0 = np.stack([X[0, :2], X[0, 7:9]], axis=1)  # (axis, [p, v])
            pv, _ = self.cable_lag.roll(pv0, y0, U[:, :2], h)
            X[1:, 0:2] = pv[1:, :, 0]
            X[1:, 7:9] = pv[1:, :, 1]

    def lag_state(self, y0=None, u_prev=None) -> np.ndarray | None:
        """The lag state ``y0`` (``cable_lag.size``,) a solve starts from: ``y0`` when given, else the rest
        state under ``u_prev``'s F_x, F_y (None without a lag model)."""
        if self.cable_lag is None:
            return None
        if y0 is not None:
            y0 = np.asarray(y0, dtype=float).ravel()
            if y0.shape != (self.cable_lag.size,) or not np.all(np.isfinite(y0)):
                raise ValueError(f"lag_state: {y0.size} values, {self.cable_lag.size} finite expected "
                                 "(see CableLag)")
            return y0
        return self.cable_lag.steady(np.zeros(2) if u_prev is None else np.asarray(u_prev, dtype=float)[:2])

    def applied_input(self, t: float, Uref: np.ndarray | None = None) -> np.ndarray:
        """The input (nu,) assumed applied just before ``t`` when ``solve`` gets no ``u_prev``:
        the last returned plan's input at ``t - dt/2`` when that plan started before ``t``,
        else the reference wrench at ``t`` with ``λ = 0``."""
        plan = self.last_plan
        if plan is not None and plan.t0 < t - 1e-9:
            return np.asarray(plan.input_at(t - 0.5 * self.dt), dtype=float)
        if Uref is None:
            Uref = self.references(t, 1)[1]
        return np.concatenate([Uref[0], np.zeros(self.n_lambda)])

    def solve(self, t: float, x0, horizon: int | None = None, *, converge: bool = False,
              u_prev=None, u_committed=None, lag_state=None, sqp_iterations: int | None = None) -> Plan:
        """Solve the OCP from state ``x0`` at time ``t``.

        Args:
            t: current time (s); the reference is sampled at ``t + k dt``.
            x0: measured payload state (13,).
            horizon: steps, ``1 ≤ horizon ≤ max_horizon`` (default the maximum).
            converge: SQP only: iterate QPs until the step is below
                ``sqp_tolerance`` (up to ``max_iterations``) instead of
                ``sqp_iterations`` QPs.
            sqp_iterations: SQP only: the real-time iteration's QPs for this
                solve (default ``NmpcParams.sqp_iterations``); SNOPT and IPOPT
                ignore it.
            u_prev: the input ``[F, M, λ]`` (nu, or 6 with ``λ = 0``) applied just
                before ``t``, the reference of the rate term of ``U_0``; default
                :meth:`applied_input`.
            u_committed: inputs (at least ``d``, nu or 6 columns) already sent to
                the lower layer, which it realises over the first ``d =
                min(committed_stages, horizon - 1)`` stages: ``U_0 .. U_(d-1)`` are fixed
                to them. Default None: those stages are free (the plain OCP).
            lag_state: with a cable-lag model (``cable_lag_wn > 0``), the lag state
                (:class:`CableLag`, ``[f_x, f_y, f'_x, f'_y, ...]``) of the horizontal force
                the payload receives at ``t``; default: at rest under ``u_prev``.

        Returns:
            A :class:`Plan`; ``success`` is False (and ``status`` says why)
            when the solver failed, hit a limit or left a constraint violated.
        """
        t_start = time.perf_counter()
        H = self.max_horizon if horizon is None else int(horizon)
        if not 1 <= H <= self.max_horizon:
            raise ValueError(f"horizon {horizon}: must be in 1..{self.max_horizon}")
        if sqp_iterations is not None and int(sqp_iterations) < 1:
            raise ValueError(f"sqp_iterations = {sqp_iterations}: must be at least 1")
        x0 = np.asarray(x0, dtype=float).copy()
        Xref, Uref = self.references(t, H)
        if u_prev is None:
            u_prev = self.applied_input(t, Uref)
        u_prev = np.asarray(u_prev, dtype=float).ravel()
        if u_prev.size == 6:
            u_prev = np.concatenate([u_prev, np.zeros(self.n_lambda)])
        if u_prev.size != self.n_inputs or not np.all(np.isfinite(u_prev)):
            raise ValueError(f"u_prev: {u_prev.size} finite values needed, {self.n_inputs} expected")
        if x0.shape != (NX,) or not np.all(np.isfinite(x0)):
            X = np.repeat(Xref[:1], H + 1, axis=0)
            U = np.zeros((H, self.n_inputs))
            return self._plan(t, X, U, H, float("nan"), False, "invalid initial state", 0, t_start, float("nan"),
                              u_prev)
        x0[Q_IDX] = quat_normalize(x0[Q_IDX])
        Xg, Ug, cold = self.warm_start(t, x0, H, Xref, Uref)
        prog = self.program(H)
        committed = None
        if u_committed is not None and prog.d > 0:
            committed = np.atleast_2d(np.asarray(u_committed, dtype=float))
            if committed.shape[1] == 6:
                committed = np.concatenate([committed, np.zeros((committed.shape[0], self.n_lambda))], axis=1)
            if committed.shape[0] < prog.d or committed.shape[1] != self.n_inputs or not np.all(np.isfinite(committed)):
                raise ValueError(f"u_committed: shape {committed.shape}, ({prog.d}, {self.n_inputs}) finite expected")
            committed = committed[: prog.d]
            Ug[: prog.d, self.delayed_channels] = committed[:, self.delayed_channels]
        y0 = self.lag_state(lag_state, u_prev)
        self._roll_translation(Xg, Ug, y0)
        try:
            prog.set_x0(x0)
            prog.set_lag(y0)
            prog.set_committed(committed)
            prog.set_relaxed(0 if committed is None else prog.d)
            prog.update_costs(self, Xref, Uref, u_prev)
            z0 = np.concatenate([Xg.ravel(), Ug.ravel()])
            tol = self.feasibility_tolerance
            if self.solver == "osqp":
                p = self.params
                if converge or cold:  # a cold start has nothing to iterate in real time from
                    z, ok, status, n_it, viol = prog.solve(z0, 1, p.max_iterations, True, self.sqp_tolerance,
                                                           self.feasibility_tolerance)
                else:
                    tol = self.rti_tolerance
                    n_qp = int(sqp_iterations) if sqp_iterations is not None else p.sqp_iterations
                    z, ok, status, n_it, viol = prog.solve(z0, n_qp, n_qp + self.sqp_extra_qps, False,
                                                           self.sqp_tolerance, self.rti_tolerance)
                    if not ok or viol is None or not np.isfinite(viol) or viol > tol:
                        # The full-step iterations did not reach a feasible point (x0 far from
                        # the warm start, active bounds): the globalised SQP (merit line
                        # search, constraint curvature) from the better of the two points.
                        v0 = prog.violation(z0)
                        start = z if (ok and viol is not None and np.isfinite(viol) and viol < v0) else z0
                        z, ok, status2, n2, viol = prog.solve(start, 1, self.sqp_fallback_qps, True,
                                                              self.sqp_fallback_step, self.rti_tolerance)
                        status = f"{status}; globalised: {status2}"
                        n_it += n2
            else:
                z, ok, status, n_it, viol = prog.solve(z0, self.params.max_iterations)
            if not np.all(np.isfinite(z)):
                z, ok, status, viol = z0, False, status + "; non-finite solution, warm start returned", None
            if viol is None:
                viol = prog.violation(z)
            if ok and viol > tol:
                ok = False
                status += f"; constraint violation {viol:.2e} > {tol:.0e}"
            cost = prog.cost(z)
        except Exception as e:  # never let solver trouble reach the simulation
            z, ok, status, n_it = np.concatenate([Xg.ravel(), Ug.ravel()]), False, f"error: {e}", 0
            viol, cost = float("nan"), float("nan")
            prog = None
        nx = (H + 1) * NX
        X = z[:nx].reshape(H + 1, NX)
        U = z[nx:].reshape(H, self.n_inputs)
        return self._plan(t, X, U, H, cost, ok, status, n_it, t_start, viol, u_prev)

    #: Largest constraint violation of a successful NLP / converged SQP solution.
    feasibility_tolerance = 1e-4
    #: Largest nonlinear-constraint violation accepted after the real-time iterations.
    rti_tolerance = 1e-4
    #: SQP convergence: largest step (max-norm) of the last QP.
    sqp_tolerance = 1e-6
    #: Real-time iteration: extra QPs allowed when the violation exceeds ``rti_tolerance``.
    sqp_extra_qps = 4
    #: Real-time iteration that stays infeasible: QP budget and step tolerance of the
    #: globalised SQP it falls back to.
    sqp_fallback_qps = 30
    sqp_fallback_step = 1e-4

    def _plan(self, t, X, U, H, cost, ok, status, n_it, t_start, viol, u_prev=None) -> Plan:
        plan = Plan(t0=float(t), dt=self.dt, states=X.copy(), inputs=U.copy(), horizon=H, cost=cost,
                    success=bool(ok), status=status, iterations=int(n_it),
                    solve_time_s=time.perf_counter() - t_start, solver=self.solver, max_violation=viol,
                    u_prev=None if u_prev is None else np.array(u_prev, dtype=float))
        if np.all(np.isfinite(plan.states)) and np.all(np.isfinite(plan.inputs)):
            self.last_plan = plan
            if plan.success:
                self._warm_plan = plan
        return plan

    def reset(self) -> None:
        """Forget the last plan (the next solve starts from the reference)."""
        self.last_plan = None
        self._warm_plan = None
