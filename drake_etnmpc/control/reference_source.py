"""``ReferenceSource``: the payload reference as a Drake signal (the numpy reference itself is
:mod:`drake_etnmpc.control.reference`, which stays free of pydrake so that loading a scenario does
not load Drake)."""
from __future__ import annotations

from pydrake.systems.framework import BasicVector, LeafSystem

from drake_etnmpc.config.params import ReferenceParams
from drake_etnmpc.control.reference import make_reference
from drake_etnmpc.core.state import RIGID_BODY_STATE_SIZE

__all__ = ["ReferenceSource"]


class ReferenceSource(LeafSystem):
    """A scenario's ``[reference]`` as a signal.

    .. pydrake_system::

        name: ReferenceSource
        output_ports:
        - payload_reference
        - reference_acceleration

    ``payload_reference`` (13): the reference as a state ``[p, q, v, Ω]``;
    ``reference_acceleration`` (3): its translational acceleration (m/s²).
    """

    def __init__(self, reference: ReferenceParams):
        super().__init__()
        self._ref = make_reference(reference)
        self.DeclareVectorOutputPort("payload_reference", RIGID_BODY_STATE_SIZE, self.CalcPayloadReference)
        self.DeclareVectorOutputPort("reference_acceleration", 3, self.CalcReferenceAcceleration)

    def CalcPayloadReference(self, context, output: BasicVector):
        output.SetFromVector(self._ref.state(context.get_time()))

    def CalcReferenceAcceleration(self, context, output: BasicVector):
        output.SetFromVector(self._ref.evaluate(context.get_time()).acceleration)
