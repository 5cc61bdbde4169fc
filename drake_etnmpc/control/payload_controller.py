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

from drake_etnmpc.config.params import ControllerParams, ReferenceParams, SystemParams
from drake_etnmpc.control.allocation import allocation_matrices
from drake_etnmpc.control.reference import make_reference
from drake_etnmpc.core.state import RIGID_BODY_STATE_SIZE, WRENCH_SIZE

__all__ = ["GeometricPayloadController"]


class GeometricPayloadController(LeafSystem):
    """PD + feed-forward payload controller that outputs the desired cable wrench.

    The reference is ``make_reference(reference)`` evaluated at the context's
    time. Stateless (direct feedthrough from ``payload_state`` to ``wrench``) unless
    ``controller.ki > 0``; then three continuous states hold ``∫ e_x dt``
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
        system: the team's model (payload mass and inertia, gravity, attachment points).
        controller: the gains ``kp``, ``kd``, ``ki``, ``kr``, ``kw``.
        reference: the payload's reference.
    """

    def __init__(self, system: SystemParams, controller: ControllerParams, reference: ReferenceParams):
        super().__init__()
        sys, c = system, controller
        self._ref = make_reference(reference)
        self._mL = float(sys.payload_mass)
        self._JL = np.asarray(sys.payload_inertia, dtype=float)
        self._ge3 = np.array([0.0, 0.0, float(sys.gravity)])
        # Plain-float copies for the hot path (``wrench``).
        self._ge3t = tuple(self._ge3.tolist())
        self._JLt = tuple(tuple(row) for row in self._JL.tolist())
        self._kp, self._kd, self._ki = float(c.kp), float(c.kd), float(c.ki)
        self._kr, self._kw = float(c.kr), float(c.kw)
        n_lambda = allocation_matrices(sys.attachments).n_lambda

        self._payload = self.DeclareVectorInputPort("payload_state", RIGID_BODY_STATE_SIZE)
        if self._ki > 0.0:
            self.DeclareContinuousState(3)
        self._wrench = self.DeclareVectorOutputPort("wrench", WRENCH_SIZE, self.CalcWrench)
        self._lambda = self.DeclareVectorOutputPort("lambda", n_lambda, self.CalcLambda,
                                                    prerequisites_of_calc={self.nothing_ticket()})

    @property
    def has_integral(self) -> bool:
        return self._ki > 0.0

    def wrench(self, t: float, payload_state: np.ndarray, integral: np.ndarray | None = None) -> np.ndarray:
        """The control law at time ``t``.

        Written with plain Python floats on 3-tuples (the reference from
        :meth:`~drake_etnmpc.control.reference.Reference.sample`): ≈ 10 µs against ≈ 75 µs for
        the same law in small numpy calls (≈ 1 µs each on these machines).

        Args:
            t: time (s), for the reference.
            payload_state: (13) ``[p, q, v, Ω]``.
            integral: (3) ``∫ e_x dt`` (m s); ignored unless ``ki > 0``.

        Returns:
            (6) ``[F (N, world), M (N m, body)]``.
        """
        p_d, v_d, a_d, _, q_d, w_d, al_d = self._ref.sample(t)
        x = np.asarray(payload_state, dtype=float).tolist()
        R = _rot(x[3:7])
        R_d = _rot(q_d)
        W = x[10:13]
        kp, kd, mL = self._kp, self._kd, self._mL
        ge3 = self._ge3t
        acc = [a_d[k] + ge3[k] - kp * (x[k] - p_d[k]) - kd * (x[7 + k] - v_d[k]) for k in range(3)]
        if self._ki > 0.0 and integral is not None:
            ig = np.asarray(integral, dtype=float).tolist()
            acc = [acc[k] - self._ki * ig[k] for k in range(3)]
        # E = R_dᵀ R (so Rᵀ R_d = Eᵀ); e_R = ½ (E − Eᵀ)^∨.
        E = [[R_d[0][i] * R[0][j] + R_d[1][i] * R[1][j] + R_d[2][i] * R[2][j] for j in range(3)] for i in range(3)]
        e_R = (0.5 * (E[2][1] - E[1][2]), 0.5 * (E[0][2] - E[2][0]), 0.5 * (E[1][0] - E[0][1]))
        W_d = tuple(E[0][k] * w_d[0] + E[1][k] * w_d[1] + E[2][k] * w_d[2] for k in range(3))  # Rᵀ R_d Ω_d
        al_b = tuple(E[0][k] * al_d[0] + E[1][k] * al_d[1] + E[2][k] * al_d[2] for k in range(3))  # Rᵀ R_d Ω̇_d
        J = self._JLt
        kr, kw = self._kr, self._kw
        JW = _mul(J, W)
        WxJW = _cross(W, JW)
        WxWd = _cross(W, W_d)
        # M = J (−k_r e_R − k_w e_Ω − Ω × Ω_d + Rᵀ R_d Ω̇_d) + Ω × J Ω, with e_Ω = Ω − Ω_d.
        inner = tuple(-kr * e_R[k] - kw * (W[k] - W_d[k]) - WxWd[k] + al_b[k] for k in range(3))
        Jin = _mul(J, inner)
        return np.array([mL * acc[0], mL * acc[1], mL * acc[2],
                         Jin[0] + WxJW[0], Jin[1] + WxJW[1], Jin[2] + WxJW[2]])

    def CalcWrench(self, context, output) -> None:
        integral = context.get_continuous_state_vector().CopyToVector() if self._ki > 0.0 else None
        output.SetFromVector(self.wrench(context.get_time(), self._payload.Eval(context), integral))

    def CalcLambda(self, context, output) -> None:
        output.SetFromVector(np.zeros(output.size()))

    def DoCalcTimeDerivatives(self, context, derivatives) -> None:
        if self._ki <= 0.0:
            return
        p_d = self._ref.sample(context.get_time())[0]
        x = self._payload.Eval(context)
        derivatives.get_mutable_vector().SetFromVector([x[0] - p_d[0], x[1] - p_d[1], x[2] - p_d[2]])


def _rot(q) -> tuple:
    """Rows of the rotation matrix of quaternion ``q`` (any norm; normalised like
    :func:`~drake_etnmpc.core.rotations.quat_to_rot`), plain floats."""
    w, x, y, z = q
    k = 2.0 / (w * w + x * x + y * y + z * z)
    return (
        (1.0 - k * (y * y + z * z), k * (x * y - w * z), k * (x * z + w * y)),
        (k * (x * y + w * z), 1.0 - k * (x * x + z * z), k * (y * z - w * x)),
        (k * (x * z - w * y), k * (y * z + w * x), 1.0 - k * (x * x + y * y)),
    )


def _mul(A, v) -> tuple:
    return tuple(A[i][0] * v[0] + A[i][1] * v[1] + A[i][2] * v[2] for i in range(3))


def _cross(a, b) -> tuple:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
