"""Quadrotor cable controller: Lee's geometric control on S² × SO(3) (paper eqs. 37-44).

T. Lee, "Geometric control of multiple quadrotor UAVs transporting a cable-suspended
rigid body", CDC 2014, written in the z-up frame of DESIGN.md (sections 1, 2, 3.4).

Derivation in these conventions. Quadrotor i hangs at ``x_i = a_i − l_i ξ_i`` from the
attachment point ``a_i``; the cable pulls it with ``+t_i ξ_i``. With the control force
``u_i = f_i R_i e3`` its translational dynamics ``m_i ẍ_i = u_i − m_i g e3 + t_i ξ_i``
split along and across the cable:

* along ``ξ_i`` (``ξᵀξ̈ = −|ω|²``): ``t_i = ξᵀ(m_i(ä_i + g e3) − u_i) + m_i l_i |ω_i|²``,
  so with ``u∥ = μ_i + m_i l_i |ω_i|² ξ_i + m_i ξ_i ξ_iᵀ a_i,c`` and
  ``a_i,c ≈ ä_i + g e3`` the cable force on the payload is exactly ``μ_i = ξ_i ξ_iᵀ μ_i,des``;
* across it (``ω = ξ × ξ̇``, ``ω̇ = ξ × ξ̈``):
  ``m_i l_i ω̇_i = −ξ_i × (u_i − m_i(ä_i + g e3))``, so

      u⊥ = m_i l_i ξ̂_i (−k_ξ e_ξ − k_ω e_ω − (ξ_i·ω_des) ξ̇_des − ξ̂_i² ω̇_des) − m_i ξ̂_i² a_i,c

  gives ``ω̇_i = −k_ξ e_ξ − k_ω e_ω + …``, Lee's S² tracking dynamics, with
  ``e_ξ = ξ_des × ξ_i`` and ``e_ω = ω_i + ξ̂_i² ω_des``. (The paper's eq. 42 prints
  ``ω_des`` where Lee has ``ω̇_des``; Lee's form is used.)

Thrust ``f_i = u_iᵀ R_i e3``; desired attitude ``b3 = u_i/|u_i|``, ``b1`` from yaw 0
(``b2 = b3 × e1 / |·|``, ``b1 = b2 × b3``); moment (paper eqs. 38-39, Lee's signs)

    M_i = −k_R e_R − k_Ω e_Ω + Ω_i × J_i Ω_i − J_i (Ω̂_i R_iᵀ R_des Ω_des − R_iᵀ R_des Ω̇_des),

``e_R = ½ (R_desᵀ R_i − R_iᵀ R_des)^∨``, ``e_Ω = Ω_i − R_iᵀ R_des Ω_des``.

Desired body rates: ``Ω_des = Ω̇_des = 0`` (no finite differences, no higher
derivatives of ``u``), as RotorTM's cooperative controller does. The price is a lag
of about ``k_Ω/k_R`` (≈ 0.06 s with the defaults) in following a turning ``b3``, well
inside the cable loop's time scale (ω_n = √k_ξ = 6 rad/s against ≈ 30 rad/s for the
attitude loop).
"""
from __future__ import annotations

from math import sqrt

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from .allocation import CABLE_COMMAND_SIZE
from .scenario import ControllerParams, SystemParams

__all__ = ["QuadrotorCableController", "COMMAND_SIZE"]

#: Size of the ``command`` output ``[f, Mx, My, Mz]``.
COMMAND_SIZE = 4


class QuadrotorCableController(LeafSystem):
    """Thrust and moment of quadrotor ``index`` that realise its cable's command.

    See the module docstring for the control law. The output is held in discrete state
    (zero-order hold) and updated by a periodic discrete update at
    ``controller.rate_hz`` (offset 0), so upstream systems (allocator, payload
    controller) are evaluated only at the updates. The state starts at the exact hover
    command ``[m_i g + t_hover,i, 0, 0, 0]`` (``t_hover = system.hover_tensions()``), which
    the law reproduces at hover, so t = 0 is consistent.

    The cable direction and rate come from the states: ``ξ_i = (a_i − x_i)/|a_i − x_i|``
    with ``a_i = x_L + R_L r_i``, ``ω_i = ξ_i × (ȧ_i − v_i)/|a_i − x_i|`` with
    ``ȧ_i = v_L + R_L (Ω_L × r_i)``. The commanded force ``μ_i`` is projected onto this
    ``ξ_i`` once more (idempotent when the allocator already did), so the controller is
    correct with an unprojected ``μ_i,des`` too.

    .. pydrake_system::

        name: QuadrotorCableController
        input_ports:
        - cable_command
        - quad_state
        - payload_state
        output_ports:
        - command

    Ports:
        cable_command (15): ``[μ_i (N), ξ_i,des, ω_i,des (rad/s), ω̇_i,des (rad/s²),
            a_i,c (m/s²)]``, world frame; layout of
            :class:`drake_etnmpc.allocation.TensionAllocator`.
        quad_state (13): ``[p, q, v, Ω]`` of quadrotor i.
        payload_state (13): ``[p, q, v, Ω]`` of the payload.
        command (4): ``[f (N), Mx, My, Mz (N m, body)]``, before the plant's thrust
            saturation.

    Args:
        system: the team's physical parameters (mass, inertia, cable length and
            attachment point of quadrotor ``index``, gravity).
        controller: gains and rate. ``k_xi`` (s⁻²) and ``k_omega`` (s⁻¹) act per unit
            ``m_i l_i``; ``k_R`` (N m/rad) and ``k_Omega`` (N m s/rad) are absolute,
            diagonal.
        index: which quadrotor (0 … N−1).
    """

    def __init__(self, system: SystemParams, controller: ControllerParams, index: int):
        super().__init__()
        if not 0 <= index < system.n_quads:
            raise ValueError(f"index = {index}: the team has quadrotors 0 … {system.n_quads - 1}")
        self._index = int(index)
        self._m = float(system.quad_mass)
        self._J = np.asarray(system.quad_inertia, dtype=float)
        self._l = float(system.cable_lengths[index])
        self._r = np.asarray(system.attachments[index], dtype=float)
        self._g = float(system.gravity)
        self._ge3 = np.array([0.0, 0.0, self._g])
        self._k_xi = float(controller.k_xi)
        self._k_om = float(controller.k_omega)
        self._kR = np.asarray(controller.k_R, dtype=float)
        self._kW = np.asarray(controller.k_Omega, dtype=float)
        if np.any(np.abs(self._J - np.diag(np.diag(self._J))) > 0):
            raise ValueError("quad_inertia must be diagonal (principal axes = body axes)")
        # Plain-float copies for the hot path.
        self._r = tuple(self._r.tolist())
        self._Jt = tuple(np.diag(self._J).tolist())
        self._kRt = tuple(self._kR.tolist())
        self._kWt = tuple(self._kW.tolist())
        self.period = 1.0 / float(controller.rate_hz)
        self.hover_command = np.array([self._m * self._g + system.hover_tensions()[index], 0.0, 0.0, 0.0])

        self._cable = self.DeclareVectorInputPort("cable_command", CABLE_COMMAND_SIZE)
        self._quad = self.DeclareVectorInputPort("quad_state", 13)
        self._payload = self.DeclareVectorInputPort("payload_state", 13)
        self._state = self.DeclareDiscreteState(BasicVector(self.hover_command.copy()))
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self._command = self.DeclareStateOutputPort("command", self._state)

    @property
    def index(self) -> int:
        return self._index

    def _update(self, context, discrete_state) -> None:
        # Each input read once; the law on plain floats, without the diagnostics of control().
        cmd = self._law(self._cable.Eval(context).tolist(), self._quad.Eval(context).tolist(),
                        self._payload.Eval(context).tolist())[0]
        discrete_state.get_mutable_vector(self._state).SetFromVector(cmd)

    def control(self, cable_command: np.ndarray, quad_state: np.ndarray,
                payload_state: np.ndarray) -> tuple[np.ndarray, dict]:
        """One evaluation of the control law.

        Written with plain Python floats on 3-tuples: for one quadrotor that is about
        five times faster than small numpy calls (≈ 1 µs each on these machines).

        Args:
            cable_command: (15) the cable command (see the class docstring).
            quad_state: (13) ``[p, q, v, Ω]`` of this quadrotor.
            payload_state: (13) ``[p, q, v, Ω]`` of the payload.

        Returns:
            ``command`` (4) ``[f (N), M (N m)]`` and a dict of the errors and
            intermediate values (3-vectors as arrays): ``e_xi``, ``e_omega`` (cable),
            ``e_R``, ``e_Omega`` (attitude), ``u`` (control force, N), ``xi``,
            ``omega`` (cable direction and angular velocity), ``R_des``.
        """
        cmd, e_xi, e_om, e_R, W, u, xi, om, Rd = self._law(
            np.asarray(cable_command, dtype=float).tolist(), np.asarray(quad_state, dtype=float).tolist(),
            np.asarray(payload_state, dtype=float).tolist())
        info = {
            "e_xi": np.array(e_xi), "e_omega": np.array(e_om), "e_R": np.array(e_R), "e_Omega": np.array(W),
            "u": np.array(u), "xi": np.array(xi), "omega": np.array(om), "R_des": np.array(Rd).T,
        }
        return np.array(cmd), info

    def _law(self, c: list, qs: list, ps: list) -> tuple:
        """The law of :meth:`control` on plain lists; returns ``(command list, e_xi, e_omega,
        e_R, e_Omega, u, xi, omega, rows of R_desᵀ)``."""
        m, l = self._m, self._l
        mu_in, xi_d, om_d, om_d_dot, acc = c[0:3], c[3:6], c[6:9], c[9:12], c[12:15]
        xq, vq, W = qs[0:3], qs[7:10], qs[10:13]
        R = _rot(qs[3:7])
        RL = _rot(ps[3:7])
        a = _add(ps[0:3], _mul(RL, self._r))
        a_dot = _add(ps[7:10], _mul(RL, _cross(ps[10:13], self._r)))
        d = _sub(a, xq)
        inv = 1.0 / sqrt(_dot(d, d))
        xi = _scale(d, inv)
        om = _scale(_cross(xi, _sub(a_dot, vq)), inv)
        # Parallel part: realise μ_i and cancel the centripetal and attachment accelerations.
        k_par = _dot(xi, mu_in) + m * l * _dot(om, om) + m * _dot(xi, acc)
        # Perpendicular part: S² tracking of ξ_des.
        e_xi = _cross(xi_d, xi)
        xi_d_dot = _cross(om_d, xi_d)
        e_om = _add(om, _cross(xi, _cross(xi, om_d)))
        w_d = _dot(xi, om_d)
        t_dd = _cross(xi, _cross(xi, om_d_dot))
        kx, kw = self._k_xi, self._k_om
        inner = (-kx * e_xi[0] - kw * e_om[0] - w_d * xi_d_dot[0] - t_dd[0],
                 -kx * e_xi[1] - kw * e_om[1] - w_d * xi_d_dot[1] - t_dd[1],
                 -kx * e_xi[2] - kw * e_om[2] - w_d * xi_d_dot[2] - t_dd[2])
        ml_inner = _cross(xi, inner)
        xxa = _cross(xi, _cross(xi, acc))
        ml = m * l
        u = (k_par * xi[0] + ml * ml_inner[0] - m * xxa[0],
             k_par * xi[1] + ml * ml_inner[1] - m * xxa[1],
             k_par * xi[2] + ml * ml_inner[2] - m * xxa[2])
        f = u[0] * R[0][2] + u[1] * R[1][2] + u[2] * R[2][2]
        # Desired attitude: b3 along u, heading from yaw 0.
        nu = sqrt(_dot(u, u))
        b3 = _scale(u, 1.0 / nu) if nu > 1e-9 else (R[0][2], R[1][2], R[2][2])
        b2 = (0.0, b3[2], -b3[1])  # b3 × e1
        nb2 = sqrt(_dot(b2, b2))
        if nb2 < 1e-6:  # b3 along e1 (a sideways thrust): take the heading from e2 instead
            b1 = (b3[2], 0.0, -b3[0])  # e2 × b3
            b1 = _scale(b1, 1.0 / sqrt(_dot(b1, b1)))
            b2 = _cross(b3, b1)
        else:
            b2 = _scale(b2, 1.0 / nb2)
            b1 = _cross(b2, b3)
        # e_R = ½ (R_desᵀ R − Rᵀ R_des)^∨ with R_des = [b1 b2 b3] (columns); only the
        # off-diagonal entries of E = R_desᵀ R are needed (E[i][j] = b_i · column j of R).
        Rd = (b1, b2, b3)  # rows of R_desᵀ
        R0, R1, R2 = R
        E01 = b1[0] * R0[1] + b1[1] * R1[1] + b1[2] * R2[1]
        E02 = b1[0] * R0[2] + b1[1] * R1[2] + b1[2] * R2[2]
        E10 = b2[0] * R0[0] + b2[1] * R1[0] + b2[2] * R2[0]
        E12 = b2[0] * R0[2] + b2[1] * R1[2] + b2[2] * R2[2]
        E20 = b3[0] * R0[0] + b3[1] * R1[0] + b3[2] * R2[0]
        E21 = b3[0] * R0[1] + b3[1] * R1[1] + b3[2] * R2[1]
        e_R = (0.5 * (E21 - E12), 0.5 * (E02 - E20), 0.5 * (E10 - E01))
        J = self._Jt
        JW = (J[0] * W[0], J[1] * W[1], J[2] * W[2])
        WxJW = _cross(W, JW)
        kR, kW = self._kRt, self._kWt
        # Ω_des = Ω̇_des = 0 (see the module docstring), so e_Ω = Ω.
        cmd = [f, -kR[0] * e_R[0] - kW[0] * W[0] + WxJW[0], -kR[1] * e_R[1] - kW[1] * W[1] + WxJW[1],
               -kR[2] * e_R[2] - kW[2] * W[2] + WxJW[2]]
        return cmd, e_xi, e_om, e_R, W, u, xi, om, Rd


def _rot(q) -> tuple:
    """Rows of the rotation matrix of quaternion ``q`` (any norm), plain floats."""
    w, x, y, z = q
    k = 2.0 / (w * w + x * x + y * y + z * z)
    return (
        (1.0 - k * (y * y + z * z), k * (x * y - w * z), k * (x * z + w * y)),
        (k * (x * y + w * z), 1.0 - k * (x * x + z * z), k * (y * z - w * x)),
        (k * (x * z - w * y), k * (y * z + w * x), 1.0 - k * (x * x + y * y)),
    )


def _mul(R, v) -> tuple:
    return (_dot(R[0], v), _dot(R[1], v), _dot(R[2], v))


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b) -> tuple:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _add(a, b) -> tuple:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _sub(a, b) -> tuple:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _scale(a, k: float) -> tuple:
    return (a[0] * k, a[1] * k, a[2] * k)
