"""The cable plant on a test bench: with fixed commands, or driven by a command source.
Used by tests/unit/test_cable_plant.py and tests/integration/test_cable_plant.py."""
from __future__ import annotations

from pydrake.systems.framework import DiagramBuilder

from drake_etnmpc.plant.cable_plant import CableSuspendedPayloadPlant


def fixed_plant(system, commands, **kw):
    """The plant and a context with ``commands`` (N x 4) fixed on its command ports."""
    plant = CableSuspendedPayloadPlant(system, **kw)
    ctx = plant.CreateDefaultContext()
    for port, u in zip(plant.command_ports, commands):
        port.FixValue(ctx, u)
    return plant, ctx


def driven_plant(system, source, **kw):
    """A diagram of the plant with ``source``'s output i on ``quad_i_command``; and the plant."""
    b = DiagramBuilder()
    plant = b.AddNamedSystem("plant", CableSuspendedPayloadPlant(system, **kw))
    src = b.AddNamedSystem("commands", source)
    for i in range(system.n_quads):
        b.Connect(src.get_output_port(i), plant.GetInputPort(f"quad_{i}_command"))
    return b.Build(), plant
