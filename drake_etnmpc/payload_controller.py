"""Geometric payload controller: PD + feed-forward on SE(3), the baseline to the NMPC.

The payload is driven by the total cable wrench ``[F (world), M (body)]``; this
controller asks for the wrench that makes the payload track the scenario's reference
(Lee's geometric tracking controller applied to the payload as a rigid body):

    F = m_L (ẍ_d + g e3 − k_p e_x − k_d e_v − k_i ∫e_x dt)
    M = J_L (−k_r e_R − k_w e_Ω) + Ω × J_L Ω − J_L (Ω̂ Rᵀ R_d Ω_d − Rᵀ R_d Ω̇_d)

with ``e_x = x_L − x_d``, ``e_v = v_L − v_d``, ``e_R = ½ (R_dᵀ R − Rᵀ R_d)^∨`` and
``e_Ω = Ω − Rᵀ R_d Ω_d``. The gains are per unit mass (``k_p`` s⁻², ``k_d`` s⁻¹,
``k_i`` s⁻³) and per unit inertia (``k_r`` s⁻², ``k_w`` s⁻¹), so the closed loop of the
ideal wrench-driven payload is ``ë + k_d ė + k_p e (+ k_i ∫e) = 0``.
"""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from .allocation import allocation_matrices
from .reference import make_reference
from .rotations import cross, hat, quat_to_rot, so3_error
from .scenario import Scenario

__all__ = ["GeometricPayloadController"]


class GeometricPayloadController(LeafSystem):
    """PD + feed-forward payload controller that outputs the desired cable wrench.

    The reference is ``make_reference(scenario.reference)`` evaluated at the context's
    time. Stateless (direct feedthrough from ``payload_state`` to ``wrench``) unless
    ``scenario.controller.ki > 0``; then three continuous states hold ``∫ e_x dt``
    (m s), zero at the start. ``lambda`` is always zero (it does not depend on any
    input): the allocator, left with λ = 0, uses its minimum-norm forces, or its own
    tension-bound default when the ``lambda`` port is left unconnected.

    .. pydrake_system::

        name: GeometricPayloadController
        input_ports:
        - payload_state
        output_ports:
        - wrench
        - lambda

    Ports:
        payload_state (13): ``[p, q, v, Ω]`` of the payload.
        wrench (6): ``[F (N, world), M (N m, payload body)]``, the total cable force and
            moment about the payload's centre of mass.
        lambda (3N − 6): null-space coefficients, zeros.

    Args:
        scenario: the scenario; uses ``system`` (payload mass and inertia, gravity, N),
            ``reference`` and ``controller`` (``kp``, ``kd``, ``ki``, ``kr``, ``kw``).
    """

    def __init__(self, scenario: Scenario):
        super().__init__()
        sys, c = scenario.system, scenario.controller
        self._ref = make_reference(scenario.reference)
        self._mL = float(sys.payload_mass)
        self._JL = np.asarray(sys.payload_inertia, dtype=float)
        self._ge3 = np.array([0.0, 0.0, float(sys.gravity)])
        self._kp, self._kd, self._ki = float(c.kp), float(c.kd), float(c.ki)
        self._kr, self._kw = float(c.kr), float(c.kw)
        n_lambda = allocation_matrices(sys.attachments).n_lambda

        self._payload = self.DeclareVectorInputPort("payload_state", 13)
        if self._ki > 0.0:
            self.DeclareContinuousState(3)
        self._wrench = self.DeclareVectorOutputPort("wrench", 6, self.CalcWrench)
        self._lambda = self.DeclareVectorOutputPort("lambda", n_lambda, self.CalcLambda,
                                                    prerequisites_of_calc={self.nothing_ticket()})

    @property
    def has_integral(self) -> bool:
        return self._ki > 0.0

    def wrench(self, t: float, payload_state: np.ndarray, integral: np.ndarray | None = None) -> np.ndarray:
        """The control law at time ``t``.

        Args:
            t: time (s), for the reference.
            payload_state: (13) ``[p, q, v, Ω]``.
            integral: (3) ``∫ e_x dt`` (m s); ignored unless ``ki > 0``.

        Returns:
            (6) ``[F (N, world), M (N m, body)]``.
        """
        s = self._ref.evaluate(t)
        x = np.asarray(payload_state, dtype=float)
        R = quat_to_rot(x[3:7])
        R_d = quat_to_rot(s.quaternion)
        W = x[10:13]
        e_x = x[:3] - s.position
        e_v = x[7:10] - s.velocity
        acc = s.acceleration + self._ge3 - self._kp * e_x - self._kd * e_v
        if self._ki > 0.0 and integral is not None:
            acc = acc - self._ki * np.asarray(integral)
        F = self._mL * acc
        RtRd = R.T @ R_d
        W_d = RtRd @ s.omega
        e_R = so3_error(R, R_d)
        e_W = W - W_d
        J = self._JL
        M = (J @ (-self._kr * e_R - self._kw * e_W) + cross(W, J @ W)
             - J @ (hat(W) @ W_d - RtRd @ s.alpha))
        return np.concatenate([F, M])

    def CalcWrench(self, context, output) -> None:
        integral = context.get_continuous_state_vector().CopyToVector() if self._ki > 0.0 else None
        output.SetFromVector(self.wrench(context.get_time(), self._payload.Eval(context), integral))

    def CalcLambda(self, context, output) -> None:
        output.SetFromVector(np.zeros(output.size()))

    def DoCalcTimeDerivatives(self, context, derivatives) -> None:
        if self._ki <= 0.0:
            return
        s = self._ref.evaluate(context.get_time())
        e_x = self._payload.Eval(context)[:3] - s.position
        derivatives.get_mutable_vector().SetFromVector(e_x)
