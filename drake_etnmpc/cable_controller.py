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
inside the cable loop's time scale (ω_n = √k_ξ ≈ 5 rad/s against ≈ 30 rad/s for the
attitude loop).
"""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from .allocation import ACCEL_SLICE, CABLE_COMMAND_SIZE, MU_SLICE, OMEGA_DES_SLICE, OMEGA_DOT_DES_SLICE, XI_DES_SLICE
from .rotations import cross, quat_to_rot, so3_error
from .scenario import ControllerParams, SystemParams

__all__ = ["QuadrotorCableController", "COMMAND_SIZE"]

#: Size of the ``command`` output ``[f, Mx, My, Mz]``.
COMMAND_SIZE = 4
_E1 = np.array([1.0, 0.0, 0.0])
_E2 = np.array([0.0, 1.0, 0.0])


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[0] + a[1] * b[1] + a[2] * b[2])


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
        cmd, _ = self.control(self._cable.Eval(context), self._quad.Eval(context), self._payload.Eval(context))
        discrete_state.get_mutable_vector(self._state).SetFromVector(cmd)

    def control(self, cable_command: np.ndarray, quad_state: np.ndarray,
                payload_state: np.ndarray) -> tuple[np.ndarray, dict]:
        """One evaluation of the control law.

        Args:
            cable_command: (15) the cable command (see the class docstring).
            quad_state: (13) ``[p, q, v, Ω]`` of this quadrotor.
            payload_state: (13) ``[p, q, v, Ω]`` of the payload.

        Returns:
            ``command`` (4) ``[f (N), M (N m)]`` and a dict of the errors and
            intermediate values: ``e_xi``, ``e_omega`` (cable), ``e_R``, ``e_Omega``
            (attitude), ``u`` (control force, N), ``xi``, ``omega`` (cable direction
            and angular velocity).
        """
        m, l = self._m, self._l
        c = np.asarray(cable_command, dtype=float)
        xi_d = c[XI_DES_SLICE]
        om_d = c[OMEGA_DES_SLICE]
        om_d_dot = c[OMEGA_DOT_DES_SLICE]
        acc = c[ACCEL_SLICE]
        xq, vq, W = quad_state[:3], quad_state[7:10], quad_state[10:13]
        R = quat_to_rot(quad_state[3:7])
        RL = quat_to_rot(payload_state[3:7])
        a = payload_state[:3] + RL @ self._r
        a_dot = payload_state[7:10] + RL @ cross(payload_state[10:13], self._r)
        d = a - xq
        dist = float(np.sqrt(_dot(d, d)))
        xi = d / dist
        om = cross(xi, a_dot - vq) / dist
        mu = xi * _dot(xi, c[MU_SLICE])
        # Parallel part: realise μ_i and cancel the centripetal and attachment accelerations.
        u_par = mu + (m * l * _dot(om, om) + m * _dot(xi, acc)) * xi
        # Perpendicular part: S² tracking of ξ_des.
        e_xi = cross(xi_d, xi)
        xi_d_dot = cross(om_d, xi_d)
        e_om = om + cross(xi, cross(xi, om_d))
        inner = (-self._k_xi * e_xi - self._k_om * e_om - _dot(xi, om_d) * xi_d_dot
                 - cross(xi, cross(xi, om_d_dot)))
        u_perp = m * l * cross(xi, inner) - m * cross(xi, cross(xi, acc))
        u = u_par + u_perp
        f = _dot(u, R[:, 2])
        # Desired attitude: b3 along u, heading from yaw 0.
        nu = float(np.sqrt(_dot(u, u)))
        b3 = u / nu if nu > 1e-9 else R[:, 2]
        b2 = cross(b3, _E1)
        nb2 = float(np.sqrt(_dot(b2, b2)))
        if nb2 < 1e-6:  # b3 along e1 (a sideways thrust): keep heading from e2 instead
            b1 = cross(_E2, b3)
            b1 /= np.sqrt(_dot(b1, b1))
            b2 = cross(b3, b1)
        else:
            b2 /= nb2
            b1 = cross(b2, b3)
        R_des = np.column_stack([b1, b2, b3])
        e_R = so3_error(R, R_des)
        e_W = W  # Ω_des = 0 (see the module docstring)
        M = -self._kR * e_R - self._kW * e_W + cross(W, self._J @ W)
        cmd = np.array([f, M[0], M[1], M[2]])
        info = {"e_xi": e_xi, "e_omega": e_om, "e_R": e_R, "e_Omega": e_W, "u": u, "xi": xi, "omega": om}
        return cmd, info
