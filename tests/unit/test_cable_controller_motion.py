"""The cable (Lee) controllers in motion: swinging cables (ω ≠ 0), a rotating, accelerating
payload, quadrotors spinning (Ω ≠ 0), against the team plant and the closed-form law.

The state: the paper-circle team with the payload tilted and spinning, every cable taut at
its length and swinging (quadrotor velocity ``ȧ_i − l_i ω_i × ξ_i``, so no length error
or rate), commanded tensions away from hover and ``ξ_des, ω_des, ω̇_des`` off the
cable. Lee's law (DESIGN.md 3.4, module docstring of control/cable_controller.py) is exact
when ``a_i,c`` is the attachment point's true acceleration plus ``g e3`` and the thrust is
along the commanded force: then the cable's realised tension is the commanded ``−ξᵀμ_i``
and its realised angular acceleration is ``ω̇_i = (−k_ξ e_ξ − k_ω e_ω − (ξ·ω_des) ξ̇_des −
ξ̂² ω̇_des)⊥``. The realised numbers come from ``CableSuspendedPayloadPlant`` (checked
against a MultibodyPlant elsewhere), so these are independent of the controller's code;
the attachment acceleration is the payload's Newton–Euler under the commanded cable forces.
Tolerances are rounding (1e-9 relative): each term of the law moves the numbers by far more
(the centripetal ``m l |ω|²`` by 0.02–0.15 N on 0.46–0.67 N tensions; a 1 % error in the
quadrotor mass, cable length or attachment point by more than 1e-3 N).
"""
from __future__ import annotations

import numpy as np
import pytest

from drake_etnmpc.config.loading import load_scenario
from drake_etnmpc.control.allocation import CABLE_COMMAND_SIZE
from drake_etnmpc.control.cable_controller import QuadrotorCableController
from drake_etnmpc.core.rotations import cross, quat_from_axis_angle, quat_to_rot, rot_to_quat
from drake_etnmpc.plant.cable_plant import CableSuspendedPayloadPlant

E1 = np.array([1.0, 0.0, 0.0])
E3 = np.array([0.0, 0.0, 1.0])


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("paper-circle")


def swinging_state(sys):
    """Payload state (13), cable directions ξ (N, 3), cable rates ω (N, 3, ⊥ ξ) and the
    quadrotors' states (N, 13; level, spinning) of a taut, swinging team."""
    n = sys.n_quads
    p = np.array([0.3, -0.2, 0.6])
    q = quat_from_axis_angle(np.array([0.12, -0.08, 0.3]))
    v = np.array([0.4, -0.3, 0.15])
    W = np.array([0.35, -0.5, 0.8])  # payload body rates (rad/s)
    R = quat_to_rot(q)
    payload = np.concatenate([p, q, v, W])
    rng = np.random.default_rng(7)
    xi = np.array([_unit(-E3 + 0.25 * rng.standard_normal(3)) for _ in range(n)])
    om = np.array([cross(x, 0.3 * rng.standard_normal(3)) for x in xi])  # ⊥ ξ, |ω| ≈ 0.2–0.8 rad/s
    quads = np.zeros((n, 13))
    for i in range(n):
        r, l = sys.attachments[i], sys.cable_lengths[i]
        a = p + R @ r
        a_dot = v + R @ cross(W, r)
        quads[i, :3] = a - l * xi[i]
        quads[i, 7:10] = a_dot - l * cross(om[i], xi[i])
        quads[i, 3:7] = [1.0, 0.0, 0.0, 0.0]
        quads[i, 10:13] = [0.9 - 0.3 * i, 0.4 * i - 0.6, 1.2]  # body rates (rad/s)
    return payload, xi, om, quads


def attachment_accelerations(sys, payload, mu):
    """``ä_i`` (N, 3) of the payload under the cable forces ``mu`` (N, 3, world, on the payload)."""
    R, W = quat_to_rot(payload[3:7]), payload[10:13]
    J = sys.payload_inertia
    a_L = mu.sum(axis=0) / sys.payload_mass - sys.gravity * E3
    moment = sum(cross(r, R.T @ m) for r, m in zip(sys.attachments, mu))
    W_dot = np.linalg.solve(J, moment - cross(W, J @ W))
    return np.array([a_L + R @ (cross(W_dot, r) + cross(W, cross(W, r))) for r in sys.attachments])


def cable_commands(sys, payload, xi):
    """Cable commands (N, 15): tensions away from hover, ``ξ_des`` off the cable, ``ω_des``
    and ``ω̇_des`` nonzero, ``a_c = ä_i + g e3`` exact for these tensions."""
    n = sys.n_quads
    tension = sys.hover_tensions() * (1.0 + 0.2 * np.cos(np.arange(n) + 0.4))
    mu = -tension[:, None] * xi
    acc = attachment_accelerations(sys, payload, mu)
    cmds = np.zeros((n, CABLE_COMMAND_SIZE))
    for i in range(n):
        xi_des = _unit(xi[i] + np.array([0.03, -0.02, 0.01]) * (i + 1))
        cmds[i, 0:3] = mu[i]
        cmds[i, 3:6] = xi_des
        cmds[i, 6:9] = cross(xi_des, np.array([0.15, 0.1 * i, -0.2]))  # ⊥ ξ_des
        cmds[i, 9:12] = np.array([0.3, -0.4, 0.1 * i])
        cmds[i, 12:15] = acc[i] + sys.gravity * E3
    return cmds, tension


def law_force(sys, ctrl_params, i, cmd, xi, om):
    """Lee's control force ``u_i`` (DESIGN.md 3.4) written out on numpy vectors."""
    m, l = sys.quad_mass, sys.cable_lengths[i]
    kx, kw = ctrl_params.k_xi, ctrl_params.k_omega
    mu, xd, wd, wdd, ac = cmd[0:3], cmd[3:6], cmd[6:9], cmd[9:12], cmd[12:15]
    H = np.array([[0, -xi[2], xi[1]], [xi[2], 0, -xi[0]], [-xi[1], xi[0], 0]])
    e_xi = cross(xd, xi)
    e_om = om + H @ H @ wd
    inner = -kx * e_xi - kw * e_om - (xi @ wd) * cross(wd, xd) - H @ H @ wdd
    u_par = np.outer(xi, xi) @ mu + m * l * (om @ om) * xi + m * np.outer(xi, xi) @ ac
    u_perp = m * l * H @ inner - m * H @ H @ ac
    return u_par + u_perp, inner


def law_moment(sys, ctrl_params, u, quad):
    """``M = −k_R e_R − k_Ω Ω + Ω × J Ω`` with ``R_des = [b1 b2 b3]``, ``b3 = u/|u|``, yaw 0."""
    R, W = quat_to_rot(quad[3:7]), quad[10:13]
    b3 = _unit(u)
    b2 = _unit(cross(b3, E1))
    b1 = cross(b2, b3)
    Rd = np.column_stack([b1, b2, b3])
    E = Rd.T @ R - R.T @ Rd
    e_R = 0.5 * np.array([E[2, 1], E[0, 2], E[1, 0]])
    J = sys.quad_inertia
    return (-np.asarray(ctrl_params.k_R) * e_R - np.asarray(ctrl_params.k_Omega) * W + cross(W, J @ W)), R, Rd


def test_the_state_is_taut_swinging_and_spinning(scenario):
    sys = scenario.system
    payload, xi, om, quads = swinging_state(sys)
    R = quat_to_rot(payload[3:7])
    for i in range(sys.n_quads):
        d = payload[:3] + R @ sys.attachments[i] - quads[i, :3]
        assert np.linalg.norm(d) == pytest.approx(sys.cable_lengths[i], rel=1e-14)
        assert 0.15 < np.linalg.norm(om[i]) < 1.0
    assert np.linalg.norm(payload[10:13]) > 0.5 and np.all(np.linalg.norm(quads[:, 10:13], axis=1) > 1.0)


def test_realised_tension_and_cable_acceleration_are_the_commanded_ones(scenario):
    """With the thrust along Lee's force ``u_i`` the team plant realises the commanded
    tensions and the S² law's cable acceleration: each term of the force law counts."""
    sys, cp = scenario.system, scenario.controller
    payload, xi, om, quads = swinging_state(sys)
    cmds, tension = cable_commands(sys, payload, xi)
    commands = []
    for i in range(sys.n_quads):
        ctrl = QuadrotorCableController(sys, cp, i)
        u, _ = law_force(sys, cp, i, cmds[i], xi[i], om[i])
        # Level the quadrotor's thrust axis on u (the law's R_des): the thrust is then u itself.
        quads[i, 3:7] = rot_to_quat(law_moment(sys, cp, u, quads[i])[2])
        command, info = ctrl.control(cmds[i], quads[i], payload)
        np.testing.assert_allclose(info["xi"], xi[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(info["omega"], om[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(info["u"], u, rtol=1e-10, atol=1e-12)
        assert command[0] == pytest.approx(np.linalg.norm(u), rel=1e-10)
        assert sys.thrust_min < command[0] < sys.thrust_max  # not saturated by the plant
        commands.append(command)

    x = np.concatenate([payload, quads.ravel()])
    plant = CableSuspendedPayloadPlant(sys, initial_state=x)
    ctx = plant.CreateDefaultContext()
    for port, c in zip(plant.command_ports, commands):
        port.FixValue(ctx, c)
    plant.disturbance_port.FixValue(ctx, np.zeros(6))
    realised = plant.GetOutputPort("cable_tensions").Eval(ctx)
    np.testing.assert_allclose(realised, tension, rtol=1e-9)

    xdot = plant.EvalTimeDerivatives(ctx).CopyToVector().reshape(-1, 13)
    acc = attachment_accelerations(sys, payload, -realised[:, None] * xi)
    np.testing.assert_allclose(xdot[0, 7:10], (-realised[:, None] * xi).sum(0) / sys.payload_mass - sys.gravity * E3,
                               rtol=1e-9, atol=1e-12)
    for i in range(sys.n_quads):
        xi_ddot = (acc[i] - xdot[1 + i, 7:10]) / sys.cable_lengths[i]
        om_dot = cross(xi[i], xi_ddot)
        _, inner = law_force(sys, cp, i, cmds[i], xi[i], om[i])
        expected = inner - xi[i] * (xi[i] @ inner)
        assert np.linalg.norm(expected) > 1.0  # the S² law's terms are not small here
        np.testing.assert_allclose(om_dot, expected, rtol=1e-8, atol=1e-9)


def test_attitude_moment_is_the_formula_with_every_term(scenario):
    """``M = −k_R e_R − k_Ω e_Ω + Ω × J Ω`` with ``e_R = ½(R_desᵀR − RᵀR_des)^∨``, for tilted,
    spinning quadrotors; and the terms are all of a size a test can see."""
    sys, cp = scenario.system, scenario.controller
    payload, xi, om, quads = swinging_state(sys)
    cmds, _ = cable_commands(sys, payload, xi)
    for i in range(sys.n_quads):
        quads[i, 3:7] = quat_from_axis_angle(np.array([0.2, -0.15 + 0.1 * i, 0.4 - 0.2 * i]))
        ctrl = QuadrotorCableController(sys, cp, i)
        command, info = ctrl.control(cmds[i], quads[i], payload)
        u, _ = law_force(sys, cp, i, cmds[i], xi[i], om[i])
        M, R, Rd = law_moment(sys, cp, u, quads[i])
        np.testing.assert_allclose(info["R_des"], Rd, atol=1e-12)
        np.testing.assert_allclose(command[0], u @ R[:, 2], rtol=1e-10)
        np.testing.assert_allclose(command[1:], M, rtol=1e-9, atol=1e-12)
        W = quads[i, 10:13]
        gyro = cross(W, sys.quad_inertia @ W)
        # Each term is well above the tolerance: dropping one (or halving e_R) fails.
        assert np.linalg.norm(gyro) > 1e-4 * np.linalg.norm(M) > 1e-9
        assert np.linalg.norm(info["e_R"]) > 0.05
    # The compiled update (the one simulations run) gives the same command.
    ctx = ctrl.CreateDefaultContext()
    ctrl.GetInputPort("cable_command").FixValue(ctx, cmds[-1])
    ctrl.GetInputPort("quad_state").FixValue(ctx, quads[-1])
    ctrl.GetInputPort("payload_state").FixValue(ctx, payload)
    xd = ctrl.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector().CopyToVector()
    np.testing.assert_allclose(xd, command, rtol=1e-12, atol=1e-14)
