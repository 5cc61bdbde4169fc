"""CableWrenchSensor: the wrench the cables apply to the payload, from tensions and cable directions.

What a team with a tension sensor on each cable (a load cell at the attachment, or each
quadrotor's own tension estimate) and its cable directions knows of the wrench its cables deliver
(DESIGN.md section 2): ``F = Σ t_i n_i`` (world) and ``M = Σ r_i × (R_Lᵀ n_i) t_i`` (body). The
robust variant's external-wrench estimator is fed it, and the plant's ``cable_impulse`` for the
cable jerks between the sampled forces (docs/robust.md), so that its disturbance is what pushes
the payload besides the cables, not what the NMPC's model misses. The directions and lever arms
are the team's model's (its attachment points): an error there shows as an external wrench.
"""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from drake_etnmpc.config.params import SystemParams
from drake_etnmpc.core.rotations import cross
from drake_etnmpc.core.state import RIGID_BODY_STATE_SIZE, WRENCH_SIZE
from drake_etnmpc.plant import kernel
from drake_etnmpc.plant.geometry import cable_geometry, hover_state

__all__ = ["CableWrenchSensor", "cable_wrench"]


def cable_wrench(system: SystemParams, x: np.ndarray, tensions: np.ndarray) -> np.ndarray:
    """The cables' wrench on the payload ``[F world (N), M body (N m)]`` (6,) in team state ``x``
    (13 (1 + n), unit quaternions) under the n cable ``tensions`` (newtons, ≥ 0), with the
    directions of :func:`~drake_etnmpc.plant.geometry.cable_geometry`."""
    geo = cable_geometry(system, x)
    force = geo.n * np.asarray(tensions, dtype=float)[:, None]
    body = force @ geo.R_L  # each row R_Lᵀ (t_i n_i)
    return np.concatenate([force.sum(axis=0), cross(system.attachments, body).sum(axis=0)])


class CableWrenchSensor(LeafSystem):
    """The cables' wrench on the payload from the tensions it is given (the plant's, or through
    ``faults.TensionNoise`` with ``[noise] tension_std``) and the states' cable directions.

    .. pydrake_system::

        name: CableWrenchSensor
        input_ports:
        - cable_tensions
        - payload_state
        - quad_0_state
        - ...
        - quad_{N-1}_state
        output_ports:
        - cable_wrench

    Ports:
        cable_tensions (N): the tensions ``t_i`` (N).
        payload_state, quad_i_state (13 each): ``[p, q, v, Ω]``; they set the directions ``n_i``.
        cable_wrench (6): ``[Σ t_i n_i (world, N), Σ r_i × (R_Lᵀ n_i) t_i (body, N m)]``.

    Args:
        system: the team (attachment points).
        compiled: the compiled kernel (:func:`~drake_etnmpc.plant.kernel.cable_wrench_on_payload`)
            or its numpy form :func:`cable_wrench`.
    """

    def __init__(self, system: SystemParams, *, compiled: bool = True):
        super().__init__()
        self._system = system
        self._compiled = compiled
        self._r = np.ascontiguousarray(system.attachments, dtype=float)
        n = system.n_quads
        if compiled:  # compiled (or loaded from numba's cache) here, not in the first step
            kernel.cable_wrench_on_payload(hover_state(system), np.ones(n), self._r, np.empty(WRENCH_SIZE))
        self._tensions = self.DeclareVectorInputPort("cable_tensions", n)
        self._bodies = [self.DeclareVectorInputPort("payload_state", RIGID_BODY_STATE_SIZE)]
        self._bodies += [self.DeclareVectorInputPort(f"quad_{i}_state", RIGID_BODY_STATE_SIZE) for i in range(n)]
        self._wrench = self.DeclareVectorOutputPort("cable_wrench", WRENCH_SIZE, self.CalcCableWrench)

    def CalcCableWrench(self, context, output: BasicVector):
        x = np.concatenate([port.Eval(context) for port in self._bodies])
        t = self._tensions.Eval(context)
        if self._compiled:
            out = np.empty(WRENCH_SIZE)
            kernel.cable_wrench_on_payload(x, np.array(t, dtype=float), self._r, out)
            output.SetFromVector(out)
        else:
            output.SetFromVector(cable_wrench(self._system, x, t))
