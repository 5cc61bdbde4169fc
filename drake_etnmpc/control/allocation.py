"""Tension allocation (paper eqs. 35-36, DESIGN.md section 3.3).

The cable forces on the payload, written in the payload frame and stacked as
``m = [R_Lᵀ μ_1; ...; R_Lᵀ μ_N]`` (3N), produce the payload wrench
``[R_Lᵀ F; M] = P m`` with ``P = [I ... I; hat(r_1) ... hat(r_N)]`` (6 × 3N).
Every ``m`` that produces a wrench is ``m = P⁺ [R_Lᵀ F; M] + N_p λ``, with
``P⁺ = Pᵀ (P Pᵀ)⁻¹`` and ``N_p`` an orthonormal basis (3N × (3N − 6)) of the
null space of ``P``; ``λ`` are the null-space coefficients (internal forces
that pull the cables apart without moving the payload).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.solvers import ClarabelSolver, MathematicalProgram
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from drake_etnmpc.config.params import NmpcParams, SystemParams
from drake_etnmpc.core.compiled import compile_kernel
from drake_etnmpc.core.rotations import hat, quat_to_rot
from drake_etnmpc.core.state import Q_SLICE, RIGID_BODY_STATE_SIZE, WRENCH_SIZE

__all__ = [
    "AllocationMatrices",
    "allocation_matrices",
    "cable_forces_body",
    "cable_forces_world",
    "TensionAllocator",
    "CableCommandHold",
    "CABLE_COMMAND_SIZE",
    "MU_SLICE",
    "XI_DES_SLICE",
    "OMEGA_DES_SLICE",
    "OMEGA_DOT_DES_SLICE",
    "ACCEL_SLICE",
]


@dataclass(frozen=True, eq=False)
class AllocationMatrices:
    """``P`` (6, 3N), ``P_pinv`` (3N, 6) and ``null`` (3N, 3N − 6) for one payload."""

    P: np.ndarray
    P_pinv: np.ndarray
    null: np.ndarray

    @property
    def n_quads(self) -> int:
        return self.P.shape[1] // 3

    @property
    def n_lambda(self) -> int:
        return self.null.shape[1]


def allocation_matrices(attachments: np.ndarray) -> AllocationMatrices:
    """The grasp matrix of the attachment points ``r_i`` (N, 3), its pseudo-inverse and null space."""
    r = np.asarray(attachments, dtype=float)
    n = r.shape[0]
    P = np.zeros((6, 3 * n))
    P[:3] = np.tile(np.eye(3), n)
    P[3:] = np.concatenate(list(hat(r)), axis=1)
    _, s, Vt = np.linalg.svd(P)
    rank = int(np.sum(s > 1e-9 * s[0]))
    if rank < 6:
        raise ValueError("attachment points are collinear: the cables cannot produce every payload wrench")
    P_pinv = P.T @ np.linalg.inv(P @ P.T)
    null = Vt[rank:].T
    return AllocationMatrices(P=P, P_pinv=P_pinv, null=null)


def cable_forces_body(mats: AllocationMatrices, wrench_body: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Cable forces in the payload frame, (..., N, 3), from ``[R_Lᵀ F; M]`` (..., 6) and λ (..., 3N − 6)."""
    m = np.asarray(wrench_body) @ mats.P_pinv.T + np.asarray(lam) @ mats.null.T
    return m.reshape(m.shape[:-1] + (mats.n_quads, 3))


def cable_forces_world(mats: AllocationMatrices, R_L: np.ndarray, F_world: np.ndarray, M_body: np.ndarray,
                       lam: np.ndarray) -> np.ndarray:
    """World-frame cable forces μ_i (N, 3) on the payload for one payload attitude ``R_L``."""
    wb = np.concatenate([R_L.T @ F_world, M_body])
    return cable_forces_body(mats, wb, lam) @ R_L.T


# --------------------------------------------------------------------------- TensionAllocator

#: Size of one ``cable_{i}_command`` vector and the slices of its blocks.
CABLE_COMMAND_SIZE = 15
MU_SLICE = slice(0, 3)
XI_DES_SLICE = slice(3, 6)
OMEGA_DES_SLICE = slice(6, 9)
OMEGA_DOT_DES_SLICE = slice(9, 12)
ACCEL_SLICE = slice(12, 15)

# Below this desired cable-force magnitude (N) the desired direction is undefined; the
# allocator then reports the actual cable direction with zero rates.
_MU_EPS = 1e-9


class TensionAllocator(LeafSystem):
    """Desired cable forces and the per-cable commands of the quadrotor controllers.

    Paper eqs. 35-36 and DESIGN.md section 3.3. With the payload attitude ``R_L`` from
    ``payload_state`` the desired cable forces on the payload (world frame) are

        μ_i,des = R_L (P⁺ [R_Lᵀ F; M] + N_p λ)_i ,

    so ``Σ μ_i,des = F`` and ``Σ r_i × R_Lᵀ μ_i,des = M`` exactly, for every λ.

    ``lambda`` not connected: a default λ is chosen. The minimum-norm forces (λ = 0) are
    used when every ``|μ_i,des|`` lies in ``[nmpc.tension_min, nmpc.tension_max]`` (a
    handful of numpy calls). Otherwise a small convex program, built once and updated in
    place, finds the λ of least norm that keeps every cable inside the bounds:

        min |λ|²  s.t.  |m_i| <= t_max (a Lorentz cone, exact),
                        ĉ_iᵀ m_i >= t_min (a half-space, implies |m_i| >= t_min),

    with ``m_i = (P⁺ w + N_p λ)_i`` and ``ĉ_i`` the direction of the minimum-norm force
    (the payload's up axis when that force is tiny). It is solved by Clarabel through
    ``MathematicalProgram``: ≈ 0.2 ms for N = 4, only on the steps that need it (an
    inscribed polytope and OSQP was slower and missed feasible cases: ``docs/tuning.md``).
    The lower bound is the only approximation: a wrench that only the exact nonconvex
    problem could meet is reported infeasible and the minimum-norm forces are used.
    ``stats["qp_solves"]`` and ``stats["qp_infeasible"]`` count both cases (diagnostics,
    not state: they are shared by all contexts).

    Projection onto the actual cable: ``μ_i = ξ_i ξ_iᵀ μ_i,des`` with
    ``ξ_i = (a_i − x_i)/|a_i − x_i|`` (quadrotor towards attachment point,
    ``a_i = x_L + R_L r_i``).

    Desired cable direction ``ξ_i,des = −μ_i,des/|μ_i,des|`` and its derivatives: the
    wrench and λ inputs are piecewise constant (an NMPC plan under zero-order hold, or a
    controller sampled with the quadrotor controllers), so ``μ_i,des`` changes only
    through the payload's rotation. With ``F`` in the world frame and ``M``, λ in the
    body frame, ``m_i = R_Lᵀ μ_i,des`` obeys ``ṁ_i = (P⁺_F ḟ_b)_i`` with
    ``f_b = R_Lᵀ F``, ``ḟ_b = −Ω_L × f_b``, and

        μ̇_i,des = R_L (Ω_L × m_i + ṁ_i),
        μ̈_i,des = R_L (Ω̇_L × m_i + Ω_L × (Ω_L × m_i) + 2 Ω_L × ṁ_i + m̈_i),

    (the ``ṁ_i`` terms keep the world-fixed share of ``F`` from spinning with the
    payload; ``R_L hat(Ω_L) m_i`` alone would be wrong for that share), with
    ``Ω̇_L = J_L⁻¹ (M − Ω_L × J_L Ω_L)`` the payload's angular acceleration under the
    commanded moment. Then ``ξ̇ = −(I − ξξᵀ) μ̇/|μ|``, ``ω_des = ξ_des × ξ̇_des``
    and ``ω̇_des = ξ_des × ξ̈_des`` (all analytic; no finite differences). When
    ``|μ_i,des| < 1e-9 N`` the actual direction ``ξ_i`` is reported with zero rates.

    Feed-forward acceleration of attachment point i (z-up form of paper eq. 43,
    DESIGN.md 3.4): ``a_i,c = ẍ_L,des + g e3 + R_L (Ω̇_L × r_i) + R_L (Ω_L × (Ω_L × r_i))``
    with ``ẍ_L,des = F/m_L − g e3``. Each quadrotor thus accelerates with the payload's
    *commanded* acceleration; where the payload does not follow it (a force the model does
    not know holds it), that share of the quadrotors' thrust reaches the payload through the
    cables, so the applied wrench is not the commanded one. At rest under a 0.5 N push the
    cables apply the 0.5 N for 0.38 N commanded (``tests/integration/test_closed_loop_geometric.py``
    solves that rest state from the equilibrium equations and matches the simulation).

    Stateless, direct feedthrough from every input. All outputs read one cache entry, so
    the N + 1 outputs cost one evaluation per context change.

    .. pydrake_system::

        name: TensionAllocator
        input_ports:
        - wrench
        - lambda
        - payload_state
        - quad_0_state
        - ...
        - quad_{N-1}_state
        output_ports:
        - cable_0_command
        - ...
        - cable_{N-1}_command
        - cable_forces_desired

    Ports:
        wrench (6): ``[F (N, world), M (N m, payload body)]``, total cable force and
            moment about the payload CoM.
        lambda (3N − 6): null-space coefficients (N); optional (see above).
        payload_state (13): ``[p, q, v, Ω]`` of the payload.
        quad_{i}_state (13): ``[p, q, v, Ω]`` of quadrotor i.
        cable_{i}_command (15): ``[μ_i (3, N, world), ξ_i,des (3), ω_i,des (3, rad/s,
            world), ω̇_i,des (3, rad/s², world), a_i,c (3, m/s², world)]``; slices
            ``MU_SLICE``, ``XI_DES_SLICE``, ``OMEGA_DES_SLICE``, ``OMEGA_DOT_DES_SLICE``,
            ``ACCEL_SLICE``. ``μ_i`` is the projected force ``ξ_i ξ_iᵀ μ_i,des``
            (on the payload, so ``−ξ_iᵀ μ_i`` is the tension to realise).
        cable_forces_desired (3N): ``[μ_0,des, …, μ_{N−1},des]`` (N, world, before
            projection), the forces on the payload.

    Args:
        system: the team's physical parameters.
        nmpc: NMPC parameters; ``tension_min`` and ``tension_max`` (N) bound the default λ.
        compiled: evaluate the allocation compiled (:func:`_allocation_core`, about a
            hundred times faster than its source in Python); False: Python.
    """

    def __init__(self, system: SystemParams, nmpc: NmpcParams, *, compiled: bool = True):
        super().__init__()
        self._sys = system
        self._mats = allocation_matrices(system.attachments)
        n = system.n_quads
        self._n = n
        self._nl = self._mats.n_lambda
        self._r = np.asarray(system.attachments, dtype=float)
        self._mL = float(system.payload_mass)
        self._JL = np.asarray(system.payload_inertia, dtype=float)
        self._JL_inv = np.linalg.inv(self._JL)
        self._null = self._mats.null
        self._tmin = float(nmpc.tension_min)
        self._tmax = float(nmpc.tension_max)
        self.stats = {"qp_solves": 0, "qp_infeasible": 0}
        # The kernel's fixed arguments (after the inputs and λ), and the kernel: compiled
        # (loaded from its cache, or compiled, here rather than in the first step), or the
        # same source in Python.
        self._core_params = (self._mats.P_pinv.copy(), self._null.copy(), self._r.copy(), self._JL.copy(),
                             self._JL_inv.copy(), 1.0 / self._mL, self._tmin, self._tmax)
        self._zero_lambda = np.zeros(self._nl)
        self._core = _allocation_core
        if compiled:
            self._core = _allocation_core_compiled
            x0 = np.zeros(RIGID_BODY_STATE_SIZE)
            x0[Q_SLICE.start] = 1.0
            self._core(np.r_[0.0, 0.0, 1.0, 0.0, 0.0, 0.0], x0, self._zero_lambda, True, np.tile(x0, (n, 1)),
                       *self._core_params, np.zeros((n, CABLE_COMMAND_SIZE + 3)))
        self._setup_qp()

        self._wrench = self.DeclareVectorInputPort("wrench", WRENCH_SIZE)
        self._lambda = self.DeclareVectorInputPort("lambda", self._nl)
        self._payload = self.DeclareVectorInputPort("payload_state", RIGID_BODY_STATE_SIZE)
        self._quads = [self.DeclareVectorInputPort(f"quad_{i}_state", RIGID_BODY_STATE_SIZE) for i in range(n)]

        self._cache = self.DeclareCacheEntry(
            "allocation",
            ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros((n, CABLE_COMMAND_SIZE + 3))),
                          calc=self._calc_allocation),
            {self.all_input_ports_ticket()},
        )
        ticket = {self._cache.ticket()}
        self._cable_out = [
            self.DeclareVectorOutputPort(f"cable_{i}_command", CABLE_COMMAND_SIZE,
                                         lambda c, o, i=i: self.CalcCableCommand(c, o, i),
                                         prerequisites_of_calc=ticket)
            for i in range(n)
        ]
        self._forces_out = self.DeclareVectorOutputPort("cable_forces_desired", 3 * n, self.CalcCableForcesDesired,
                                                        prerequisites_of_calc=ticket)

    # ------------------------------------------------------------------ default λ

    def _setup_qp(self) -> None:
        n, nl = self._n, self._nl
        self._Nb = self._null.reshape(n, 3, nl)  # the blocks N_i, m_i = m0_i + N_i λ
        self._prog = MathematicalProgram()
        self._lam_var = self._prog.NewContinuousVariables(nl, "lambda")
        self._prog.AddQuadraticCost(2.0 * np.eye(nl), np.zeros(nl), self._lam_var, is_convex=True)
        # |m0_i + N_i λ| <= t_max as the Lorentz cone [t_max; m0_i + N_i λ].
        self._cone_A = np.zeros((n, 4, nl))
        self._cone_A[:, 1:, :] = self._Nb
        self._cones = [self._prog.AddLorentzConeConstraint(self._cone_A[i], np.r_[1.0, 0.0, 0.0, 0.0], self._lam_var)
                       for i in range(n)]
        self._lower = self._prog.AddLinearConstraint(np.zeros((n, nl)), np.zeros(n), np.full(n, np.inf),
                                                     self._lam_var)
        self._solver = ClarabelSolver()

    def default_lambda(self, wrench_body: np.ndarray, up_body: np.ndarray) -> np.ndarray:
        """The default null-space coefficients for a body-frame wrench.

        Args:
            wrench_body: ``[R_Lᵀ F, M]`` (6), N and N m.
            up_body: world ``e3`` in the payload frame (3), the direction of the lower
                tension bound for a cable whose minimum-norm force is tiny.

        Returns:
            λ (3N − 6): zero when the minimum-norm forces respect the tension bounds, the
            least-norm λ that does otherwise, and zero when the program finds none.
        """
        m0 = (self._mats.P_pinv @ wrench_body).reshape(self._n, 3)
        t0 = np.sqrt(np.einsum("ij,ij->i", m0, m0))
        if np.all(t0 >= self._tmin) and np.all(t0 <= self._tmax):
            return np.zeros(self._nl)
        return self._solve_default_lambda(m0, t0, np.asarray(up_body, dtype=float))

    def _solve_default_lambda(self, m0: np.ndarray, t0: np.ndarray, up_body: np.ndarray) -> np.ndarray:
        """The cone program of the class docstring for minimum-norm forces ``m0`` (N, 3)."""
        # Lower bound along the minimum-norm direction (or "up" if that force is tiny).
        c = np.where((t0 > 0.5 * self._tmin)[:, None], m0 / np.maximum(t0, 1e-300)[:, None], up_body[None, :])
        margin = 1e-6 * self._tmax
        for i in range(self._n):
            self._cones[i].evaluator().UpdateCoefficients(self._cone_A[i], np.r_[self._tmax - margin, m0[i]])
        self._lower.evaluator().UpdateCoefficients(np.einsum("ij,ijl->il", c, self._Nb),
                                                   self._tmin + margin - np.einsum("ij,ij->i", c, m0),
                                                   np.full(self._n, np.inf))
        self.stats["qp_solves"] += 1
        result = self._solver.Solve(self._prog)
        if not result.is_success():
            self.stats["qp_infeasible"] += 1
            return np.zeros(self._nl)
        lam = result.GetSolution(self._lam_var)
        m = m0 + (self._null @ lam).reshape(self._n, 3)
        t = np.sqrt(np.einsum("ij,ij->i", m, m))
        if np.any(t < self._tmin - 1e-6) or np.any(t > self._tmax + 1e-6):  # solver tolerance trouble
            self.stats["qp_infeasible"] += 1
            return np.zeros(self._nl)
        return lam

    # ------------------------------------------------------------------ calc

    def _calc_allocation(self, context, abstract_value) -> None:
        # Hot path (every cable-command sample): one call of the compiled kernel
        # (_allocation_core) with the inputs read once.
        out = abstract_value.get_mutable_value()
        w = self._wrench.Eval(context)
        x = self._payload.Eval(context)
        quads = np.array([port.Eval(context) for port in self._quads])
        if self._lambda.HasValue(context):
            self._core(w, x, self._lambda.Eval(context), True, quads, *self._core_params, out)
            return
        if not self._core(w, x, self._zero_lambda, False, quads, *self._core_params, out):
            # Minimum-norm forces outside the tension bounds: the default λ (class docstring).
            R = quat_to_rot(x[Q_SLICE])
            lam = self.default_lambda(np.concatenate([R.T @ w[:3], w[3:6]]), R[2])
            self._core(w, x, lam, True, quads, *self._core_params, out)

    def CalcCableCommand(self, context, output, i: int) -> None:
        output.SetFromVector(self._cache.Eval(context)[i, :CABLE_COMMAND_SIZE])

    def CalcCableForcesDesired(self, context, output) -> None:
        output.SetFromVector(self._cache.Eval(context)[:, CABLE_COMMAND_SIZE:].ravel())


def _allocation_core(w, x, lam, use_lam, quads, P_pinv, null, r, JL, JLinv, inv_mL, tmin, tmax, out):
    """The allocator's outputs for one context (class docstring), into ``out`` (N, 18).

    Args:
        w: wrench (6) ``[F world, M body]``; x: payload state (13); lam: λ (3N − 6);
        use_lam: add ``N_p λ``; False: λ = 0, and return False, leaving ``out``
            unfinished, when a minimum-norm force lies outside ``[tmin, tmax]``;
        quads: the quadrotors' states (N, 13); P_pinv (3N, 6), null (3N, 3N − 6), r (N, 3),
        JL, JLinv (3, 3), inv_mL: the allocation matrices, attachments, payload inertia,
        its inverse and the inverse payload mass.

    Returns:
        True when ``out`` holds the rows ``[cable command (15), μ_des (3)]`` of every cable.

    Scalar loops, compiled (:mod:`drake_etnmpc.core.compiled`) for the allocator's hot path;
    the same source run as Python is its reference (``compiled=False``).
    """
    n = r.shape[0]
    F0, F1, F2, M0, M1, M2 = w[0], w[1], w[2], w[3], w[4], w[5]
    qw, qx, qy, qz = x[3], x[4], x[5], x[6]
    k = 2.0 / (qw * qw + qx * qx + qy * qy + qz * qz)
    R = np.empty((3, 3))
    R[0, 0], R[0, 1], R[0, 2] = 1.0 - k * (qy * qy + qz * qz), k * (qx * qy - qw * qz), k * (qx * qz + qw * qy)
    R[1, 0], R[1, 1], R[1, 2] = k * (qx * qy + qw * qz), 1.0 - k * (qx * qx + qz * qz), k * (qy * qz - qw * qx)
    R[2, 0], R[2, 1], R[2, 2] = k * (qx * qz - qw * qy), k * (qy * qz + qw * qx), 1.0 - k * (qx * qx + qy * qy)
    W0, W1, W2 = x[10], x[11], x[12]
    # Payload angular acceleration under the commanded moment: J⁻¹ (M − Ω × J Ω).
    h0 = JL[0, 0] * W0 + JL[0, 1] * W1 + JL[0, 2] * W2
    h1 = JL[1, 0] * W0 + JL[1, 1] * W1 + JL[1, 2] * W2
    h2 = JL[2, 0] * W0 + JL[2, 1] * W1 + JL[2, 2] * W2
    g0, g1, g2 = M0 - (W1 * h2 - W2 * h1), M1 - (W2 * h0 - W0 * h2), M2 - (W0 * h1 - W1 * h0)
    A0 = JLinv[0, 0] * g0 + JLinv[0, 1] * g1 + JLinv[0, 2] * g2
    A1 = JLinv[1, 0] * g0 + JLinv[1, 1] * g1 + JLinv[1, 2] * g2
    A2 = JLinv[2, 0] * g0 + JLinv[2, 1] * g1 + JLinv[2, 2] * g2
    # f_b = R_Lᵀ F, ḟ_b = −Ω × f_b, f̈_b = Ω × (Ω × f_b) − Ω̇ × f_b.
    f0 = R[0, 0] * F0 + R[1, 0] * F1 + R[2, 0] * F2
    f1 = R[0, 1] * F0 + R[1, 1] * F1 + R[2, 1] * F2
    f2 = R[0, 2] * F0 + R[1, 2] * F1 + R[2, 2] * F2
    c0, c1, c2 = W1 * f2 - W2 * f1, W2 * f0 - W0 * f2, W0 * f1 - W1 * f0  # Ω × f_b
    Z = np.zeros((6, 3))
    Z[0, 0], Z[1, 0], Z[2, 0], Z[3, 0], Z[4, 0], Z[5, 0] = f0, f1, f2, M0, M1, M2
    Z[0, 1], Z[1, 1], Z[2, 1] = -c0, -c1, -c2
    Z[0, 2] = (W1 * c2 - W2 * c1) - (A1 * f2 - A2 * f1)
    Z[1, 2] = (W2 * c0 - W0 * c2) - (A2 * f0 - A0 * f2)
    Z[2, 2] = (W0 * c1 - W1 * c0) - (A0 * f1 - A1 * f0)
    # mz = P⁺ Z + [N_p λ, 0, 0]: columns m, ṁ, m̈ (body frame), rows cable-major.
    mz = np.zeros((3 * n, 3))
    for a in range(3 * n):
        for b in range(3):
            acc = 0.0
            for j in range(6):
                acc += P_pinv[a, j] * Z[j, b]
            mz[a, b] = acc
    if use_lam:
        for a in range(3 * n):
            acc = 0.0
            for j in range(lam.shape[0]):
                acc += null[a, j] * lam[j]
            mz[a, 0] += acc
    else:
        for i in range(n):
            t = np.sqrt(mz[3 * i, 0] ** 2 + mz[3 * i + 1, 0] ** 2 + mz[3 * i + 2, 0] ** 2)
            if t < tmin or t > tmax:
                return False
    a0, a1, a2 = F0 * inv_mL, F1 * inv_mL, F2 * inv_mL
    for i in range(n):
        m0, d0, e0 = mz[3 * i, 0], mz[3 * i, 1], mz[3 * i, 2]
        m1, d1, e1 = mz[3 * i + 1, 0], mz[3 * i + 1, 1], mz[3 * i + 1, 2]
        m2, d2, e2 = mz[3 * i + 2, 0], mz[3 * i + 2, 1], mz[3 * i + 2, 2]
        # Body-frame rates: R_Lᵀ μ̇ = Ω × m + ṁ, R_Lᵀ μ̈ = Ω̇ × m + Ω × (Ω × m) + 2 Ω × ṁ + m̈.
        u0, u1, u2 = W1 * m2 - W2 * m1, W2 * m0 - W0 * m2, W0 * m1 - W1 * m0  # Ω × m
        p0, p1, p2 = u0 + d0, u1 + d1, u2 + d2
        s0 = (A1 * m2 - A2 * m1) + (W1 * u2 - W2 * u1) + 2.0 * (W1 * d2 - W2 * d1) + e0
        s1 = (A2 * m0 - A0 * m2) + (W2 * u0 - W0 * u2) + 2.0 * (W2 * d0 - W0 * d2) + e1
        s2 = (A0 * m1 - A1 * m0) + (W0 * u1 - W1 * u0) + 2.0 * (W0 * d1 - W1 * d0) + e2
        mm = m0 * m0 + m1 * m1 + m2 * m2
        # World-frame desired force μ_des = R_L m.
        y0 = R[0, 0] * m0 + R[0, 1] * m1 + R[0, 2] * m2
        y1 = R[1, 0] * m0 + R[1, 1] * m1 + R[1, 2] * m2
        y2 = R[2, 0] * m0 + R[2, 1] * m1 + R[2, 2] * m2
        # Actual cable direction ξ = (a − x_i)/|a − x_i|, a = x_L + R_L r_i; projection ξ ξᵀ μ_des.
        rx, ry, rz = r[i, 0], r[i, 1], r[i, 2]
        v0 = x[0] + R[0, 0] * rx + R[0, 1] * ry + R[0, 2] * rz - quads[i, 0]
        v1 = x[1] + R[1, 0] * rx + R[1, 1] * ry + R[1, 2] * rz - quads[i, 1]
        v2 = x[2] + R[2, 0] * rx + R[2, 1] * ry + R[2, 2] * rz - quads[i, 2]
        il = 1.0 / np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        v0, v1, v2 = v0 * il, v1 * il, v2 * il
        pr = v0 * y0 + v1 * y1 + v2 * y2
        if mm > _MU_EPS**2:
            inv = 1.0 / mm
            # ω_des = m × R_Lᵀ μ̇ / |m|², ω̇_des = m × R_Lᵀ μ̈ / |m|² − 2 (m·R_Lᵀ μ̇)/|m|² ω_des (body).
            o0, o1, o2 = (m1 * p2 - m2 * p1) * inv, (m2 * p0 - m0 * p2) * inv, (m0 * p1 - m1 * p0) * inv
            kk = 2.0 * (m0 * p0 + m1 * p1 + m2 * p2) * inv
            od0 = (m1 * s2 - m2 * s1) * inv - kk * o0
            od1 = (m2 * s0 - m0 * s2) * inv - kk * o1
            od2 = (m0 * s1 - m1 * s0) * inv - kk * o2
            nm = -np.sqrt(inv)
            xd0, xd1, xd2 = y0 * nm, y1 * nm, y2 * nm
        else:
            o0 = o1 = o2 = od0 = od1 = od2 = 0.0
            xd0, xd1, xd2 = v0, v1, v2
        # Attachment acceleration feed-forward: F/m_L + R_L (Ω̇ × r + Ω × (Ω × r)).
        b0, b1, b2 = W1 * rz - W2 * ry, W2 * rx - W0 * rz, W0 * ry - W1 * rx
        k0 = (A1 * rz - A2 * ry) + (W1 * b2 - W2 * b1)
        k1 = (A2 * rx - A0 * rz) + (W2 * b0 - W0 * b2)
        k2 = (A0 * ry - A1 * rx) + (W0 * b1 - W1 * b0)
        o = out[i]
        o[0], o[1], o[2] = v0 * pr, v1 * pr, v2 * pr
        o[3], o[4], o[5] = xd0, xd1, xd2
        for j in range(3):
            o[6 + j] = R[j, 0] * o0 + R[j, 1] * o1 + R[j, 2] * o2
            o[9 + j] = R[j, 0] * od0 + R[j, 1] * od1 + R[j, 2] * od2
        o[12] = a0 + R[0, 0] * k0 + R[0, 1] * k1 + R[0, 2] * k2
        o[13] = a1 + R[1, 0] * k0 + R[1, 1] * k1 + R[1, 2] * k2
        o[14] = a2 + R[2, 0] * k0 + R[2, 1] * k1 + R[2, 2] * k2
        o[15], o[16], o[17] = y0, y1, y2
    return True


_allocation_core_compiled = compile_kernel(_allocation_core)


# --------------------------------------------------------------------------- CableCommandHold


class CableCommandHold(LeafSystem):
    """Zero-order hold of the N cable commands: the allocator's sample rate.

    Latches every ``cable_{i}_command`` input at a periodic event (period ``period``,
    offset 0) and at initialization, and outputs the latched values from discrete
    state. Placed between the :class:`TensionAllocator` and the quadrotor controllers,
    it makes the allocator and the payload controller upstream of it run at the hold's
    rate only, while the quadrotor controllers run at their own (faster) rate on the
    held command; they re-project ``μ_i`` onto the current cable direction and compute
    the cable's own direction and rate from the states at every update.

    The latch is an *unrestricted* update: Drake's Simulator applies unrestricted
    updates before it computes the discrete updates of the same instant, so a
    quadrotor update at a hold instant already reads the new sample (the command's
    age at the quadrotor updates is 0, 1, 2, 3 quadrotor periods for a 4:1 ratio,
    not 1 … 4 as with a discrete-update latch). The initialization event makes the
    first samples consistent (no zero command at t = 0); it runs in
    ``Simulator.Initialize()`` (``AdvanceTo`` calls it too).

    .. pydrake_system::

        name: CableCommandHold
        input_ports:
        - cable_0_command
        - ...
        - cable_{N-1}_command
        output_ports:
        - cable_0_command
        - ...
        - cable_{N-1}_command

    Ports:
        cable_{i}_command (15, in and out): the layout of :class:`TensionAllocator`.

    Args:
        n_quads: N.
        period: sample period (s); 1/64 s in the diagram (exact in binary, a multiple of
            the 1/256 s quadrotor period).
    """

    def __init__(self, n_quads: int, period: float):
        super().__init__()
        if not period > 0.0:
            raise ValueError(f"period = {period}: must be positive")
        self.period = float(period)
        self._in = [self.DeclareVectorInputPort(f"cable_{i}_command", CABLE_COMMAND_SIZE) for i in range(n_quads)]
        self._groups = [self.DeclareDiscreteState(BasicVector(np.zeros(CABLE_COMMAND_SIZE))) for _ in range(n_quads)]
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._latch)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._latch)
        self._out = [self.DeclareStateOutputPort(f"cable_{i}_command", g) for i, g in enumerate(self._groups)]

    def _latch(self, context, state) -> None:
        discrete = state.get_mutable_discrete_state()
        for port, group in zip(self._in, self._groups):
            discrete.set_value(group, port.Eval(context))
