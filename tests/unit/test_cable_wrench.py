"""CableWrenchSensor (drake_etnmpc.plant.cable_wrench): the cables' wrench on the payload is what,
with the external wrench and gravity, the plant's payload accelerates by (DESIGN.md section 2)."""
from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

from drake_etnmpc.config.loading import load_scenario
from drake_etnmpc.plant import kernel
from drake_etnmpc.plant.cable_plant import CableSuspendedPayloadPlant
from drake_etnmpc.plant.cable_wrench import CableWrenchSensor, cable_wrench
from drake_etnmpc.plant.geometry import hover_state
from tests.plant_rigs import fixed_plant, random_state_and_commands


@pytest.fixture(scope="module")
def system():
    return load_scenario("paper-circle").system


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_the_payload_accelerates_by_the_cables_wrench(system, seed):
    """Newton-Euler of the payload, m v̇ = F + F_ext − m g e3 and J Ω̇ = M + M_ext − Ω × JΩ, with the
    plant's derivative and tensions (seeds with a slack cable among them)."""
    x, U, rng = random_state_and_commands(system, seed)
    external = rng.normal(size=6) * [0.3, 0.3, 0.3, 0.01, 0.01, 0.01]
    plant, ctx = fixed_plant(system, U)
    plant.GetInputPort("payload_disturbance").FixValue(ctx, external)
    ctx.SetContinuousState(x)
    xdot = plant.EvalTimeDerivatives(ctx).CopyToVector()
    w = cable_wrench(system, x, plant.GetOutputPort("cable_tensions").Eval(ctx))
    m, J, Om = system.payload_mass, system.payload_inertia, x[10:13]
    np.testing.assert_allclose(m * xdot[7:10], w[:3] + external[:3] - [0, 0, m * system.gravity], atol=1e-9)
    np.testing.assert_allclose(J @ xdot[10:13], w[3:] + external[3:] - np.cross(Om, J @ Om), atol=1e-9)


def test_at_hover_the_cables_hold_the_weight(system):
    """Vertical cables at hover, each with a share of the weight: the weight up, no moment."""
    x = hover_state(system)
    t = np.full(system.n_quads, system.payload_mass * system.gravity / system.n_quads)
    w = cable_wrench(system, x, t)
    np.testing.assert_allclose(w, [0, 0, system.payload_mass * system.gravity, 0, 0, 0], atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compiled_kernel_agrees_with_the_numpy_form(system, seed):
    x, _, rng = random_state_and_commands(system, seed)
    t = rng.uniform(0.0, 2.0, system.n_quads)
    t[seed % system.n_quads] = 0.0  # a slack cable
    out = np.empty(6)
    kernel.cable_wrench_on_payload(x, t, np.ascontiguousarray(system.attachments), out)
    np.testing.assert_allclose(out, cable_wrench(system, x, t), rtol=0, atol=1e-14)
    # Not a copy of the same slip: the wrench written out from the definition.
    n = (x[13:].reshape(-1, 13)[:, :3] - x[:3] - system.attachments @ _rot(x).T)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    F = (t[:, None] * n).sum(axis=0)
    M = sum(np.cross(system.attachments[i], _rot(x).T @ n[i]) * t[i] for i in range(system.n_quads))
    np.testing.assert_allclose(out, np.r_[F, M], atol=1e-13)


def _rot(x):
    w, a, b, c = x[3:7] / np.linalg.norm(x[3:7])
    return np.array([[1 - 2 * (b * b + c * c), 2 * (a * b - w * c), 2 * (a * c + w * b)],
                     [2 * (a * b + w * c), 1 - 2 * (a * a + c * c), 2 * (b * c - w * a)],
                     [2 * (a * c - w * b), 2 * (b * c + w * a), 1 - 2 * (a * a + b * b)]])


@pytest.mark.parametrize("compiled", [True, False])
def test_sensor_in_a_diagram_reads_the_plant(system, compiled):
    x, U, _ = random_state_and_commands(system, 1)
    b = DiagramBuilder()
    plant = b.AddNamedSystem("plant", CableSuspendedPayloadPlant(system, initial_state=x))
    sensor = b.AddNamedSystem("sensor", CableWrenchSensor(system, compiled=compiled))
    b.Connect(plant.GetOutputPort("cable_tensions"), sensor.GetInputPort("cable_tensions"))
    b.Connect(plant.GetOutputPort("payload_state"), sensor.GetInputPort("payload_state"))
    for i in range(system.n_quads):
        b.Connect(plant.GetOutputPort(f"quad_{i}_state"), sensor.GetInputPort(f"quad_{i}_state"))
        b.ExportInput(plant.GetInputPort(f"quad_{i}_command"), f"u{i}")
    b.ExportInput(plant.GetInputPort("payload_disturbance"), "ext")
    d = b.Build()
    ctx = d.CreateDefaultContext()
    for i in range(system.n_quads):
        d.GetInputPort(f"u{i}").FixValue(ctx, U[i])
    d.GetInputPort("ext").FixValue(ctx, np.zeros(6))
    xdot = plant.EvalTimeDerivatives(plant.GetMyContextFromRoot(ctx)).CopyToVector()
    got = sensor.GetOutputPort("cable_wrench").Eval(sensor.GetMyContextFromRoot(ctx))
    # The wrench that accelerates the plant's payload (no external wrench here).
    m, J, Om = system.payload_mass, system.payload_inertia, x[10:13]
    np.testing.assert_allclose(got[:3], m * xdot[7:10] + [0, 0, m * system.gravity], atol=1e-9)
    np.testing.assert_allclose(got[3:], J @ xdot[10:13] + np.cross(Om, J @ Om), atol=1e-9)
    assert np.linalg.norm(got[:3]) > 0.5 and np.linalg.norm(got[3:]) > 1e-4  # the cables carry the payload
