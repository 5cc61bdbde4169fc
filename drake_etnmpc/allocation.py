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
from pydrake.systems.framework import LeafSystem, ValueProducer

from .rotations import cross, hat, quat_to_rot
from .scenario import NmpcParams, SystemParams

__all__ = [
    "AllocationMatrices",
    "allocation_matrices",
    "cable_forces_body",
    "cable_forces_world",
    "TensionAllocator",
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
    ``MathematicalProgram``: ≈ 0.2 ms for N = 4, only on the steps that need it. (An OSQP
    QP with the ball replaced by an inscribed 26-face polytope was tried first: 0.35 ms
    and, being conservative, it missed 1 in 42 feasible test cases; the cone missed none.)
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
    with ``ẍ_L,des = F/m_L − g e3``.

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
    """

    def __init__(self, system: SystemParams, nmpc: NmpcParams):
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
        self._g = float(system.gravity)
        self._ge3 = np.array([0.0, 0.0, self._g])
        # P⁺ split into its force and moment columns, each reshaped to (N, 3, 3).
        Pp = self._mats.P_pinv
        self._PpF = Pp[:, :3]
        self._PpM = Pp[:, 3:]
        self._null = self._mats.null
        self._tmin = float(nmpc.tension_min)
        self._tmax = float(nmpc.tension_max)
        self.stats = {"qp_solves": 0, "qp_infeasible": 0}
        self._setup_qp()

        self._wrench = self.DeclareVectorInputPort("wrench", 6)
        self._lambda = self.DeclareVectorInputPort("lambda", self._nl)
        self._payload = self.DeclareVectorInputPort("payload_state", 13)
        self._quads = [self.DeclareVectorInputPort(f"quad_{i}_state", 13) for i in range(n)]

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
        u = self._wrench.Eval(context)
        F, M = u[:3], u[3:]
        x = self._payload.Eval(context)
        R = quat_to_rot(x[3:7])
        Rt = R.T
        W = x[10:13]
        fb = Rt @ F
        wb = np.concatenate([fb, M])
        if self._lambda.HasValue(context):
            lam = self._lambda.Eval(context)
        else:
            lam = self.default_lambda(wb, Rt[:, 2])
        n = self._n
        m = (self._mats.P_pinv @ wb + self._null @ lam).reshape(n, 3)  # body-frame forces
        # Payload angular acceleration under the commanded moment.
        Wd = self._JL_inv @ (M - cross(W, self._JL @ W))
        fb_d = -cross(W, fb)
        fb_dd = -cross(Wd, fb) - cross(W, fb_d)
        m_d = (self._PpF @ fb_d).reshape(n, 3)
        m_dd = (self._PpF @ fb_dd).reshape(n, 3)
        Wn = np.broadcast_to(W, (n, 3))
        Wm = cross(Wn, m)
        mu = m @ Rt
        mu_d = (Wm + m_d) @ Rt
        mu_dd = (cross(np.broadcast_to(Wd, (n, 3)), m) + cross(Wn, Wm) + 2.0 * cross(Wn, m_d) + m_dd) @ Rt
        # Actual cable directions from the states.
        a = x[:3] + self._r @ Rt
        xq = np.stack([self._quads[i].Eval(context)[:3] for i in range(n)])
        d = a - xq
        xi = d / np.linalg.norm(d, axis=1, keepdims=True)
        # Desired direction and its derivatives.
        s = np.sqrt(np.einsum("ij,ij->i", mu, mu))
        ok = s > _MU_EPS
        s_safe = np.where(ok, s, 1.0)[:, None]
        xi_des = np.where(ok[:, None], -mu / s_safe, xi)
        ok3 = ok[:, None]
        proj = np.einsum("ij,ij->i", xi_des, mu_d)[:, None]
        xi_des_d = -(mu_d - proj * xi_des) / s_safe
        xmd = cross(xi_des, mu_d)
        om_des = np.where(ok3, -xmd / s_safe, 0.0)
        s_d = -proj  # d|μ|/dt = μ̂ · μ̇ with μ̂ = −ξ_des
        om_des_d = (-cross(xi_des_d, mu_d) - cross(xi_des, mu_dd)) / s_safe + xmd * s_d / s_safe**2
        om_des_d = np.where(ok3, om_des_d, 0.0)
        # Projection onto the actual cable.
        mu_proj = xi * np.einsum("ij,ij->i", xi, mu)[:, None]
        # Feed-forward acceleration of the attachment points.
        rb = cross(np.broadcast_to(Wd, (n, 3)), self._r) + cross(Wn, cross(Wn, self._r))
        acc = F / self._mL + rb @ Rt
        out = abstract_value.get_mutable_value()
        out[:, MU_SLICE] = mu_proj
        out[:, XI_DES_SLICE] = xi_des
        out[:, OMEGA_DES_SLICE] = om_des
        out[:, OMEGA_DOT_DES_SLICE] = om_des_d
        out[:, ACCEL_SLICE] = acc
        out[:, CABLE_COMMAND_SIZE:] = mu

    def CalcCableCommand(self, context, output, i: int) -> None:
        output.SetFromVector(self._cache.Eval(context)[i, :CABLE_COMMAND_SIZE])

    def CalcCableForcesDesired(self, context, output) -> None:
        output.SetFromVector(self._cache.Eval(context)[:, CABLE_COMMAND_SIZE:].ravel())
