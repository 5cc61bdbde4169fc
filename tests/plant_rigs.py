"""The cable plant on a test bench: with fixed commands, or driven by a command source.
Used by tests/unit/test_cable_plant.py, tests/unit/test_cable_wrench.py and
tests/integration/test_cable_plant.py."""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import DiagramBuilder

from drake_etnmpc.core.rotations import quat_from_axis_angle, quat_to_rot
from drake_etnmpc.plant.cable_plant import CableSuspendedPayloadPlant
from drake_etnmpc.plant.geometry import hover_commands, hover_state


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


def random_state_and_commands(system, seed):
    """A seeded swinging state near the cable lengths and perturbed hover commands.

    Returns the state, the commands and the generator (for further draws), so every test
    that uses a seed sees the same state and commands.
    """
    rng = np.random.default_rng(seed)
    n = system.n_quads
    x = hover_state(system, (0.1, -0.2, 0.5))
    S = x.reshape(-1, 13)
    S[:, 3:7] = quat_from_axis_angle(rng.normal(size=(1 + n, 3)) * 0.3)
    S[:, 7:10] = rng.normal(size=(1 + n, 3)) * 0.4
    S[:, 10:13] = rng.normal(size=(1 + n, 3)) * 0.6
    RL = quat_to_rot(S[0, 3:7])
    dirs = np.array([0, 0, 1.0]) + 0.3 * rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    lengths = system.cable_lengths + rng.uniform(-5e-4, 5e-4, n)  # small errors: Baumgarte terms matter
    S[1:, 0:3] = S[0, 0:3] + system.attachments @ RL.T + dirs * lengths[:, None]
    U = hover_commands(system) + rng.normal(size=(n, 4)) * [0.6, 1e-3, 1e-3, 1e-3]
    return x, U, rng
