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
  ``e_ξ = ξ_des × ξ_i`` and ``e_ω = ω_i + ξ̂_i² ω_des``. (The paper's eq. 41 prints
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

from drake_etnmpc.config.params import ControllerParams, SystemParams
from drake_etnmpc.control.allocation import CABLE_COMMAND_SIZE
from drake_etnmpc.core.compiled import compile_kernel
from drake_etnmpc.core.state import RIGID_BODY_STATE_SIZE

__all__ = ["QuadrotorCableController"]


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
            :class:`drake_etnmpc.control.allocation.TensionAllocator`.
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
        compiled: run the periodic update's law compiled with numba (the same source as
            :meth:`control`, which stays Python); False: Python only.
    """

    def __init__(self, system: SystemParams, controller: ControllerParams, index: int, *, compiled: bool = True):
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
        self._ml = self._m * self._l
        self._law_params = (self._m, self._ml, self._r, self._Jt, self._kRt, self._kWt, self._k_xi, self._k_om)
        # The 256 Hz update runs the law compiled (numba; the same source as control()),
        # compiled or loaded from numba's cache here, not in the first update.
        self._command_fn = _command
        if compiled:
            self._command_fn = _command_compiled
            level = np.eye(1, RIGID_BODY_STATE_SIZE, 3)[0]
            self._command_fn(np.eye(1, CABLE_COMMAND_SIZE, 5)[0], level + np.eye(1, RIGID_BODY_STATE_SIZE, 2)[0], level,
                             *self._law_params)
        self.period = 1.0 / float(controller.rate_hz)
        self.hover_command = np.array([self._m * self._g + system.hover_tensions()[index], 0.0, 0.0, 0.0])

        self._cable = self.DeclareVectorInputPort("cable_command", CABLE_COMMAND_SIZE)
        self._quad = self.DeclareVectorInputPort("quad_state", RIGID_BODY_STATE_SIZE)
        self._payload = self.DeclareVectorInputPort("payload_state", RIGID_BODY_STATE_SIZE)
        self._state = self.DeclareDiscreteState(BasicVector(self.hover_command.copy()))
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self._command = self.DeclareStateOutputPort("command", self._state)

    @property
    def index(self) -> int:
        return self._index

    def _update(self, context, discrete_state) -> None:
        # Each input read once; the law without the diagnostics of control(), compiled.
        cmd = self._command_fn(self._cable.Eval(context), self._quad.Eval(context), self._payload.Eval(context),
                               *self._law_params)
        discrete_state.set_value(self._state, cmd)

    def control(self, cable_command: np.ndarray, quad_state: np.ndarray,
                payload_state: np.ndarray) -> tuple[np.ndarray, dict]:
        """One evaluation of the control law.

        Written with plain Python floats (see :meth:`_law`): for one quadrotor that is
        about ten times faster than small numpy calls (≈ 1 µs each on these machines).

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

    def _law(self, c, qs, ps) -> tuple:
        """The law of :meth:`control` (:func:`_law_core` with this controller's parameters)."""
        return _law_core(c, qs, ps, *self._law_params)


def _law_core(c, qs, ps, m, ml, r, Jt, kRt, kWt, kx, kw):
    """The control law on plain floats: ``c`` (15) the cable command, ``qs``, ``ps`` (13) the
    quadrotor's and the payload's states (lists, tuples or arrays); returns ``(command (4),
    e_xi, e_omega, e_R, e_Omega, u, xi, omega, rows of R_desᵀ)``, tuples.

    ``m``, ``ml``: quadrotor mass and mass times cable length; ``r``: attachment point
    (payload frame); ``Jt``, ``kRt``, ``kWt``: the diagonal inertia and attitude gains;
    ``kx``, ``kw``: the S² gains. Fully unrolled scalar code (every helper call costs
    ≈ 0.1 µs in Python): ≈ 8 µs in Python. The same source is compiled with numba
    (:data:`_command_compiled`, ≈ 1 µs) for the 256 Hz update; :meth:`QuadrotorCableController.control`
    runs it as Python. The double cross products use ``ξ̂² v = ξ (ξ·v) − v`` for the unit ``ξ``.
    """
    mx, my, mz, dx_, dy_, dz_, wdx, wdy, wdz, adx, ady, adz, cx, cy, cz = c
    W0, W1, W2 = qs[10], qs[11], qs[12]
    # Quadrotor attitude R (rows R0, R1, R2) and payload attitude R_L.
    w, x, y, z = qs[3], qs[4], qs[5], qs[6]
    k = 2.0 / (w * w + x * x + y * y + z * z)
    R00, R01, R02 = 1.0 - k * (y * y + z * z), k * (x * y - w * z), k * (x * z + w * y)
    R10, R11, R12 = k * (x * y + w * z), 1.0 - k * (x * x + z * z), k * (y * z - w * x)
    R20, R21, R22 = k * (x * z - w * y), k * (y * z + w * x), 1.0 - k * (x * x + y * y)
    w, x, y, z = ps[3], ps[4], ps[5], ps[6]
    k = 2.0 / (w * w + x * x + y * y + z * z)
    L00, L01, L02 = 1.0 - k * (y * y + z * z), k * (x * y - w * z), k * (x * z + w * y)
    L10, L11, L12 = k * (x * y + w * z), 1.0 - k * (x * x + z * z), k * (y * z - w * x)
    L20, L21, L22 = k * (x * z - w * y), k * (y * z + w * x), 1.0 - k * (x * x + y * y)
    rx, ry, rz = r
    # Attachment point a = x_L + R_L r and its velocity v_L + R_L (Ω_L × r); d = a − x_i.
    px, py, pz = ps[10], ps[11], ps[12]
    sx, sy, sz = py * rz - pz * ry, pz * rx - px * rz, px * ry - py * rx
    dx = ps[0] + L00 * rx + L01 * ry + L02 * rz - qs[0]
    dy = ps[1] + L10 * rx + L11 * ry + L12 * rz - qs[1]
    dz = ps[2] + L20 * rx + L21 * ry + L22 * rz - qs[2]
    vx = ps[7] + L00 * sx + L01 * sy + L02 * sz - qs[7]
    vy = ps[8] + L10 * sx + L11 * sy + L12 * sz - qs[8]
    vz = ps[9] + L20 * sx + L21 * sy + L22 * sz - qs[9]
    inv = 1.0 / sqrt(dx * dx + dy * dy + dz * dz)
    xx, xy, xz = dx * inv, dy * inv, dz * inv  # ξ
    ox, oy, oz = (xy * vz - xz * vy) * inv, (xz * vx - xx * vz) * inv, (xx * vy - xy * vx) * inv  # ω
    # Parallel part: realise μ_i and cancel the centripetal and attachment accelerations.
    xa = xx * cx + xy * cy + xz * cz
    k_par = xx * mx + xy * my + xz * mz + ml * (ox * ox + oy * oy + oz * oz) + m * xa
    # Perpendicular part: S² tracking of ξ_des.
    ex, ey, ez = dy_ * xz - dz_ * xy, dz_ * xx - dx_ * xz, dx_ * xy - dy_ * xx  # e_ξ = ξ_des × ξ
    w_d = xx * wdx + xy * wdy + xz * wdz
    eox, eoy, eoz = ox + xx * w_d - wdx, oy + xy * w_d - wdy, oz + xz * w_d - wdz  # ω + ξ̂² ω_des
    tdd = xx * adx + xy * ady + xz * adz  # ξ̂² ω̇_des = ξ tdd − ω̇_des
    # ξ̇_des = ω_des × ξ_des
    ix = -kx * ex - kw * eox - w_d * (wdy * dz_ - wdz * dy_) - (xx * tdd - adx)
    iy = -kx * ey - kw * eoy - w_d * (wdz * dx_ - wdx * dz_) - (xy * tdd - ady)
    iz = -kx * ez - kw * eoz - w_d * (wdx * dy_ - wdy * dx_) - (xz * tdd - adz)
    # u = k_par ξ + m l ξ × inner − m ξ̂² a_c
    ux = k_par * xx + ml * (xy * iz - xz * iy) - m * (xx * xa - cx)
    uy = k_par * xy + ml * (xz * ix - xx * iz) - m * (xy * xa - cy)
    uz = k_par * xz + ml * (xx * iy - xy * ix) - m * (xz * xa - cz)
    f = ux * R02 + uy * R12 + uz * R22
    # Desired attitude: b3 along u, heading from yaw 0.
    nu = sqrt(ux * ux + uy * uy + uz * uz)
    if nu > 1e-9:
        b3x, b3y, b3z = ux / nu, uy / nu, uz / nu
    else:
        b3x, b3y, b3z = R02, R12, R22
    nb2 = sqrt(b3z * b3z + b3y * b3y)  # |b3 × e1|
    if nb2 < 1e-6:  # b3 along e1 (a sideways thrust): take the heading from e2 instead
        nb1 = sqrt(b3z * b3z + b3x * b3x)
        b1x, b1y, b1z = b3z / nb1, 0.0, -b3x / nb1  # e2 × b3, normalised
        b2x, b2y, b2z = b3y * b1z - b3z * b1y, b3z * b1x - b3x * b1z, b3x * b1y - b3y * b1x
    else:
        b2x, b2y, b2z = 0.0, b3z / nb2, -b3y / nb2
        b1x, b1y, b1z = b2y * b3z - b2z * b3y, b2z * b3x - b2x * b3z, b2x * b3y - b2y * b3x
    # e_R = ½ (R_desᵀ R − Rᵀ R_des)^∨ with R_des = [b1 b2 b3] (columns); only the
    # off-diagonal entries of E = R_desᵀ R are needed (E[i][j] = b_i · column j of R).
    E01 = b1x * R01 + b1y * R11 + b1z * R21
    E02 = b1x * R02 + b1y * R12 + b1z * R22
    E10 = b2x * R00 + b2y * R10 + b2z * R20
    E12 = b2x * R02 + b2y * R12 + b2z * R22
    E20 = b3x * R00 + b3y * R10 + b3z * R20
    E21 = b3x * R01 + b3y * R11 + b3z * R21
    e_R = (0.5 * (E21 - E12), 0.5 * (E02 - E20), 0.5 * (E10 - E01))
    J0, J1, J2 = Jt
    kR0, kR1, kR2 = kRt
    kW0, kW1, kW2 = kWt
    # Ω_des = Ω̇_des = 0 (see the module docstring), so e_Ω = Ω; plus Ω × J Ω.
    cmd = (f, -kR0 * e_R[0] - kW0 * W0 + (J2 - J1) * W1 * W2, -kR1 * e_R[1] - kW1 * W1 + (J0 - J2) * W2 * W0,
           -kR2 * e_R[2] - kW2 * W2 + (J1 - J0) * W0 * W1)
    return (cmd, (ex, ey, ez), (eox, eoy, eoz), e_R, (W0, W1, W2), (ux, uy, uz), (xx, xy, xz), (ox, oy, oz),
            ((b1x, b1y, b1z), (b2x, b2y, b2z), (b3x, b3y, b3z)))


def _command(c, qs, ps, m, ml, r, Jt, kRt, kWt, kx, kw):
    return np.array(_law_core(c, qs, ps, m, ml, r, Jt, kRt, kWt, kx, kw)[0])


_law_core_compiled = compile_kernel(_law_core)


@compile_kernel
def _command_compiled(c, qs, ps, m, ml, r, Jt, kRt, kWt, kx, kw):
    """The command (4) of :func:`_law_core`, compiled."""
    return np.array(_law_core_compiled(c, qs, ps, m, ml, r, Jt, kRt, kWt, kx, kw)[0])
