"""The payload alone as a rigid body driven by a wrench: the NMPC's own prediction model
(DESIGN.md section 2), which makes the NMPC loop testable fast."""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from drake_etnmpc.config.params import SystemParams
from drake_etnmpc.core.rotations import cross, quat_derivative
from drake_etnmpc.core.state import P_SLICE, Q_SLICE, RIGID_BODY_STATE_SIZE, V_SLICE, W_SLICE, WRENCH_SIZE

__all__ = ["PayloadWrenchPlant"]


class PayloadWrenchPlant(LeafSystem):
    """The payload alone as a free rigid body driven by a wrench and gravity.

    Dynamics (DESIGN.md section 2 with the cable forces replaced by the input)::

        ṗ = v,  q̇ = ½ q ⊗ [0, Ω],  m v̇ = F − m g e3,  J Ω̇ = M − Ω × J Ω

    The quaternion is normalised inside the derivative (``q / |q|`` is used
    for ``q̇``) and a stabilising term ``−k (|q|² − 1) q`` with
    ``k = 1 s⁻¹`` pulls the state's norm back to one, so integration error
    does not accumulate in ``|q|``.

    .. pydrake_system::

        name: PayloadWrenchPlant
        input_ports:
        - wrench
        output_ports:
        - payload_state

    Ports:
        wrench (6): ``[Fx, Fy, Fz]`` world frame force (N), ``[Mx, My, Mz]``
            body frame moment (N m) about the centre of mass. Zero when not
            connected.
        payload_state (13): ``[p (m), q wxyz, v world (m/s), Ω body (rad/s)]``.

    Continuous state: the 13-vector above; default state at the origin, level,
    at rest.
    """

    #: Gain (1/s) of the quaternion-norm stabilisation term.
    QUAT_NORM_GAIN = 1.0

    def __init__(self, system: SystemParams):
        super().__init__()
        self._mass = float(system.payload_mass)
        self._J = np.asarray(system.payload_inertia, dtype=float).copy()
        self._J_inv = np.linalg.inv(self._J)
        self._gravity = np.array([0.0, 0.0, -float(system.gravity)])
        x0 = np.zeros(RIGID_BODY_STATE_SIZE)
        x0[3] = 1.0
        self.DeclareContinuousState(BasicVector(x0))
        self.wrench_port = self.DeclareVectorInputPort("wrench", WRENCH_SIZE)
        self.state_port = self.DeclareVectorOutputPort(
            "payload_state", RIGID_BODY_STATE_SIZE, self.CalcPayloadState,
            prerequisites_of_calc={self.all_state_ticket()})

    def CalcPayloadState(self, context, output):
        output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

    def DoCalcTimeDerivatives(self, context, derivatives):
        x = context.get_continuous_state_vector().CopyToVector()
        if self.wrench_port.HasValue(context):
            u = self.wrench_port.Eval(context)
        else:
            u = np.zeros(WRENCH_SIZE)
        q = x[Q_SLICE]
        n2 = q @ q
        qn = q / np.sqrt(n2)
        w = x[W_SLICE]
        xdot = np.empty(RIGID_BODY_STATE_SIZE)
        xdot[P_SLICE] = x[V_SLICE]
        xdot[Q_SLICE] = quat_derivative(qn, w) - self.QUAT_NORM_GAIN * (n2 - 1.0) * qn
        xdot[V_SLICE] = u[:3] / self._mass + self._gravity
        xdot[W_SLICE] = self._J_inv @ (u[3:] - cross(w, self._J @ w))
        derivatives.get_mutable_vector().SetFromVector(xdot)
