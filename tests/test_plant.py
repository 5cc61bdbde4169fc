"""Tests of drake_etnmpc.plant (DESIGN.md section 2)."""
from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_etnmpc.plant import PayloadWrenchPlant, hover_commands
from drake_etnmpc.rotations import quat_from_axis_angle, quat_to_rot
from drake_etnmpc.scenario import load_scenario


@pytest.fixture(scope="module")
def system():
    return load_scenario("paper-circle").system


def test_hover_commands_balance_weight(system):
    cmd = hover_commands(system)
    assert cmd.shape == (system.n_quads, 4)
    np.testing.assert_allclose(cmd[:, 1:], 0.0)
    np.testing.assert_allclose(cmd[:, 0].sum(), system.total_mass * system.gravity, rtol=1e-12)


def test_wrench_plant_ports(system):
    plant = PayloadWrenchPlant(system)
    assert plant.num_input_ports() == 1 and plant.num_output_ports() == 1
    assert plant.get_input_port(0).get_name() == "wrench"
    assert plant.get_input_port(0).size() == 6
    assert plant.get_output_port(0).get_name() == "payload_state"
    assert plant.get_output_port(0).size() == 13
    ctx = plant.CreateDefaultContext()
    assert ctx.num_continuous_states() == 13
    with pytest.raises(RuntimeError, match="wrench"):
        plant.GetInputPort("wrench").FixValue(ctx, np.zeros(3))


def test_wrench_plant_derivatives_match_hand_values(system):
    plant = PayloadWrenchPlant(system)
    ctx = plant.CreateDefaultContext()
    rng = np.random.default_rng(0)
    q = quat_from_axis_angle(rng.normal(size=3) * 0.5)
    x = np.concatenate([rng.normal(size=3), q, rng.normal(size=3), rng.normal(size=3)])
    u = rng.normal(size=6)
    ctx.SetContinuousState(x)
    plant.GetInputPort("wrench").FixValue(ctx, u)
    xdot = plant.EvalTimeDerivatives(ctx).CopyToVector()
    m, J, g = system.payload_mass, system.payload_inertia, system.gravity
    w = x[10:13]
    np.testing.assert_allclose(xdot[0:3], x[7:10])
    np.testing.assert_allclose(xdot[7:10], u[:3] / m - [0, 0, g])
    np.testing.assert_allclose(xdot[10:13], np.linalg.solve(J, u[3:] - np.cross(w, J @ w)))
    # q̇ = ½ q ⊗ [0, Ω]  ⇔  Ṙ = R hat(Ω): check against a finite difference of R.
    h = 1e-7
    R0 = quat_to_rot(q)
    R1 = quat_to_rot(q + h * xdot[3:7])
    np.testing.assert_allclose((R1 - R0) / h, R0 @ np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]),
                               atol=1e-5)


def test_wrench_plant_hover_and_free_fall(system):
    plant = PayloadWrenchPlant(system)
    ctx = plant.CreateDefaultContext()
    m, g = system.payload_mass, system.gravity
    plant.GetInputPort("wrench").FixValue(ctx, [0, 0, m * g, 0, 0, 0])
    sim = Simulator(plant, ctx)
    sim.AdvanceTo(2.0)
    x = plant.GetOutputPort("payload_state").Eval(ctx)
    np.testing.assert_allclose(x[:3], 0.0, atol=1e-12)
    # Unconnected wrench: free fall, an exact parabola.
    ctx2 = plant.CreateDefaultContext()
    sim2 = Simulator(plant, ctx2)
    sim2.AdvanceTo(1.0)
    x = ctx2.get_continuous_state_vector().CopyToVector()
    np.testing.assert_allclose(x[:3], [0, 0, -0.5 * g], atol=1e-9)
