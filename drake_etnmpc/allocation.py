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

from .rotations import hat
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

def _hat(w: np.ndarray) -> np.ndarray:
    """``hat`` of one 3-vector (one numpy call instead of seven)."""
    a, b, c = w.tolist()
    return np.array([[0.0, -c, b], [c, 0.0, -a], [-b, a, 0.0]])


def _rotation(q: np.ndarray) -> np.ndarray:
    """:func:`~drake_etnmpc.rotations.quat_to_rot` of one quaternion, in plain floats."""
    w, x, y, z = q.tolist()
    k = 2.0 / (w * w + x * x + y * y + z * z)
    return np.array([
        [1.0 - k * (y * y + z * z), k * (x * y - w * z), k * (x * z + w * y)],
        [k * (x * y + w * z), 1.0 - k * (x * x + z * z), k * (y * z - w * x)],
        [k * (x * z - w * y), k * (y * z + w * x), 1.0 - k * (x * x + y * y)],
    ])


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
        self._null = self._mats.null
        self._tmin = float(nmpc.tension_min)
        self._tmax = float(nmpc.tension_max)
        self.stats = {"qp_solves": 0, "qp_infeasible": 0}
        # Preallocated work buffers of the hot path (see _calc_allocation).
        self._Z = np.zeros((6, 3))
        self._B = np.zeros((9, 6))
        self._B[3:6, 0:3] = np.eye(3)
        self._B[6:9, 3:6] = np.eye(3)
        self._J1 = np.array([1, 2, 0, 4, 5, 3])
        self._J2 = np.array([2, 0, 1, 5, 3, 4])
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
        # Hot path (every controller update). On these machines each small numpy call
        # costs ≈ 1 µs, so the count of calls is what matters: the linear maps are
        # batched into a few matrix products on preallocated buffers, row cross
        # products are formed in the payload frame (rotations preserve them) and all
        # world-frame results are rotated by one product.
        n = self._n
        u = self._wrench.Eval(context)
        x = self._payload.Eval(context)
        R = _rotation(x[3:7])
        F, M = u[:3], u[3:]
        W = x[10:13]
        H = _hat(W)
        Wd = self._JL_inv @ (M - H @ (self._JL @ W))  # payload angular acceleration
        Hd = _hat(Wd)
        K = Hd + H @ H  # a body-fixed vector c has d²(R c)/dt² = R K c
        # Columns [f_b, ḟ_b, f̈_b] stacked over [M, 0, 0]: f_b = R_Lᵀ F, ḟ_b = −Ω × f_b, ...
        Z = self._Z
        fb = F @ R
        fb_d = H @ fb
        Z[:3, 0] = fb
        Z[3:, 0] = M
        Z[:3, 1] = -fb_d
        Z[:3, 2] = H @ fb_d - Hd @ fb
        mz = self._mats.P_pinv @ Z  # (3N, 3): columns m, ṁ, m̈ (body frame)
        if self._lambda.HasValue(context):
            mz[:, 0] += self._null @ self._lambda.Eval(context)
        else:
            m0 = mz[:, 0].reshape(n, 3)
            t0 = np.sqrt(np.einsum("ij,ij->i", m0, m0))
            if t0.min() < self._tmin or t0.max() > self._tmax:
                mz[:, 0] += self._null @ self._solve_default_lambda(m0, t0, R[2])
        # [m | ṁ | m̈] (N, 9) times [[Hᵀ, Kᵀ], [I, 2Hᵀ], [0, I]] gives [R_Lᵀ μ̇ | R_Lᵀ μ̈].
        B = self._B
        B[0:3, 0:3] = H.T
        B[0:3, 3:6] = K.T
        B[3:6, 3:6] = 2.0 * H.T
        mcols = mz.reshape(n, 3, 3).transpose(0, 2, 1).reshape(n, 9)
        m = mcols[:, 0:3]
        bb = mcols @ B  # (N, 6)
        # ω_des = μ × μ̇ / |μ|²,  ω̇_des = μ × μ̈ / |μ|² − 2 (μ·μ̇)/|μ|² ω_des.
        mm = np.concatenate([m, m], axis=1)
        cr = mm[:, self._J1] * bb[:, self._J2] - mm[:, self._J2] * bb[:, self._J1]  # (N, 6)
        s2 = np.einsum("ij,ij->i", m, m)
        ok = s2 > _MU_EPS**2
        inv_s2 = np.where(ok, 1.0 / np.where(ok, s2, 1.0), 0.0)[:, None]
        cr *= inv_s2
        cr[:, 3:] -= (2.0 * np.einsum("ij,ij->i", m, bb[:, :3])[:, None] * inv_s2) * cr[:, :3]
        world = np.concatenate([m, cr[:, :3], cr[:, 3:]]) @ R.T  # μ_des, ω_des, ω̇_des
        mu = world[:n]
        # Actual cable directions from the states, and the projection onto them.
        d = (x[:3] + self._r @ R.T) - np.array([self._quads[i].Eval(context)[:3] for i in range(n)])
        xi = d / np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
        out = abstract_value.get_mutable_value()
        out[:, MU_SLICE] = xi * np.einsum("ij,ij->i", xi, mu)[:, None]
        out[:, XI_DES_SLICE] = np.where(ok[:, None], mu * -np.sqrt(inv_s2), xi)
        out[:, 6:12] = world[n:].reshape(2, n, 3).transpose(1, 0, 2).reshape(n, 6)
        out[:, ACCEL_SLICE] = F / self._mL + self._r @ (R @ K).T
        out[:, CABLE_COMMAND_SIZE:] = mu

    def CalcCableCommand(self, context, output, i: int) -> None:
        output.SetFromVector(self._cache.Eval(context)[i, :CABLE_COMMAND_SIZE])

    def CalcCableForcesDesired(self, context, output) -> None:
        output.SetFromVector(self._cache.Eval(context)[:, CABLE_COMMAND_SIZE:].ravel())
