"""``[mass_change]``'s inertia factor on a rotating payload (issue #17).

The payload spins (Ω about a tilted axis, so Ω × JΩ ≠ 0 for the box's Ixx = Iyy ≠ Izz) with
every cable slack (each quadrotor halfway down its cable), under a known disturbance wrench:
a free rigid body, so ``m(t) v̇ = F − m(t) g e3`` and ``J(t) Ω̇ = M − Ω × J(t) Ω`` with
``m = m_L, J = J_L`` before the change and ``m = 1.3 m_L, J = 2 J_L`` from it on (factors
chosen apart, so using one for the other fails). The cable jerk after the change is checked
through the angular momentum about the team's centre of mass, which it conserves.
"""
from __future__ import annotations

import numpy as np
import pytest

from drake_etnmpc.config.loading import load_scenario
from drake_etnmpc.config.params import MassChangeParams
from drake_etnmpc.core.rotations import cross, quat_from_axis_angle, quat_to_rot
from drake_etnmpc.plant.cable_plant import CableSuspendedPayloadPlant
from drake_etnmpc.plant.geometry import hover_commands

E3 = np.array([0.0, 0.0, 1.0])
MASS_FACTOR, INERTIA_FACTOR, T_CHANGE = 1.3, 2.0, 2.0
WRENCH = np.array([0.3, -0.2, 0.1, 0.02, -0.015, 0.03])  # [F world (N), M body (N m)]


@pytest.fixture(scope="module")
def system():
    return load_scenario("paper-circle").system


def spinning_state(system, *, slack=True):
    n = system.n_quads
    q = quat_from_axis_angle(np.array([0.1, 0.2, -0.3]))
    R = quat_to_rot(q)
    x = np.zeros(13 * (n + 1))
    x[0:3] = [0.0, 0.0, 1.0]
    x[3:7] = q
    x[7:10] = [0.1, 0.0, -0.05]
    x[10:13] = [1.5, -0.8, 2.5]  # rad/s, body
    for i in range(n):
        a = x[0:3] + R @ system.attachments[i]
        s = slice(13 * (i + 1), 13 * (i + 2))
        quad = x[s]
        quad[0:3] = a + (0.5 if slack else 1.0) * system.cable_lengths[i] * E3
        quad[3] = 1.0
        if not slack:  # taut and moving with the attachment point
            quad[7:10] = x[7:10] + R @ cross(x[10:13], system.attachments[i])
    return x


def test_inertia_factor_scales_the_spinning_payload_s_dynamics(system):
    plant = CableSuspendedPayloadPlant(system, mass_change=MassChangeParams(
        time=T_CHANGE, mass_factor=MASS_FACTOR, inertia_factor=INERTIA_FACTOR))
    ctx = plant.CreateDefaultContext()
    x = spinning_state(system)
    ctx.SetContinuousState(x)
    for port, u in zip(plant.command_ports, hover_commands(system)):
        port.FixValue(ctx, u)
    plant.disturbance_port.FixValue(ctx, WRENCH)
    W = x[10:13]
    for t, km, kJ in ((T_CHANGE - 0.01, 1.0, 1.0), (T_CHANGE, MASS_FACTOR, INERTIA_FACTOR)):
        ctx.SetTime(t)
        np.testing.assert_array_equal(plant.GetOutputPort("cable_tensions").Eval(ctx), 0.0)  # all slack
        xd = plant.EvalTimeDerivatives(ctx).CopyToVector()
        m, J = km * system.payload_mass, kJ * system.payload_inertia
        np.testing.assert_allclose(xd[7:10], WRENCH[:3] / m - system.gravity * E3, rtol=1e-12)
        want = np.linalg.solve(J, WRENCH[3:] - cross(W, J @ W))
        np.testing.assert_allclose(xd[10:13], want, rtol=1e-10, atol=1e-12)
        # The moment's share is what the factor changes: far above the tolerance.
        assert np.linalg.norm(np.linalg.solve(J, WRENCH[3:])) > 0.5


def team_angular_momentum(system, x, mL, JL):
    """Angular momentum (world) of payload and quadrotors about the team's centre of mass."""
    S = x.reshape(-1, 13)
    masses = np.r_[mL, np.full(system.n_quads, system.quad_mass)]
    c = masses @ S[:, 0:3] / masses.sum()
    H = np.zeros(3)
    for k, (m, s) in enumerate(zip(masses, S)):
        R = quat_to_rot(s[3:7])
        J = JL if k == 0 else system.quad_inertia
        H += m * cross(s[0:3] - c, s[7:10]) + R @ (J @ s[10:13])
    return H


def test_cable_jerk_after_the_change_conserves_angular_momentum_with_the_new_inertia(system):
    """Taut cables stretching (payload falling away from its quadrotors): the jerk's impulses
    are internal, so the team's angular momentum, with ``2 J_L`` and ``1.3 m_L``, is unchanged."""
    plant = CableSuspendedPayloadPlant(system, mass_change=MassChangeParams(
        time=T_CHANGE, mass_factor=MASS_FACTOR, inertia_factor=INERTIA_FACTOR))
    x = spinning_state(system, slack=False)
    x[7:10] += [0.0, 0.0, -0.6]
    x1 = plant.apply_cable_impulse(x, np.ones(system.n_quads, bool), phase=1)
    assert np.linalg.norm(x1[10:13] - x[10:13]) > 0.05  # the jerk changes the spin
    mL, JL = MASS_FACTOR * system.payload_mass, INERTIA_FACTOR * system.payload_inertia
    np.testing.assert_allclose(team_angular_momentum(system, x1, mL, JL), team_angular_momentum(system, x, mL, JL),
                               rtol=1e-9, atol=1e-12)
