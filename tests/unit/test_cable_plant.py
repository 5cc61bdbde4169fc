"""Tests of drake_etnmpc.plant (DESIGN.md section 2).

Physics checks with tolerances: hover as an exact fixed point, derivatives
against an independent loop-based implementation, cable length kept within
1e-4 m while swinging, momentum and energy conservation, free fall until the
cables tauten, inelastic jerks, many slack/taut events, and agreement with a
pydrake MultibodyPlant built with distance constraints (the last two in
tests/integration/test_cable_plant.py).
"""
from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from drake_etnmpc.core.state import PAYLOAD_SLICE, plant_state_size, quad_slice, split_state
from drake_etnmpc.plant import batched
from drake_etnmpc.plant.cable_plant import CableSuspendedPayloadPlant
from drake_etnmpc.plant.geometry import (
    cable_geometry,
    hover_commands,
    hover_state,
    solve_lcp,
    team_energy,
    team_momentum,
)
from drake_etnmpc.plant.payload_plant import PayloadWrenchPlant
from drake_etnmpc.plant.simulator import configure_simulator
from drake_etnmpc.analysis.plant_bench import plant_benchmark, team_system
from drake_etnmpc.core.rotations import cross, hat, quat_derivative, quat_from_axis_angle, quat_normalize, quat_to_rot
from drake_etnmpc.config.loading import load_scenario
from tests.plant_rigs import driven_plant, fixed_plant, random_state_and_commands

BAUMGARTE_OMEGA = 20.0  # the plant's default, passed explicitly where a test depends on it


@pytest.fixture(scope="module")
def system():
    return load_scenario("paper-circle").system


def _angular_momentum(system, x):
    pay, quads = split_state(x)
    RL = quat_to_rot(pay[3:7])
    h = system.payload_mass * np.cross(pay[0:3], pay[7:10]) + RL @ system.payload_inertia @ pay[10:13]
    Rq = quat_to_rot(quads[:, 3:7])
    h += system.quad_mass * np.cross(quads[:, 0:3], quads[:, 7:10]).sum(axis=0)
    h += np.einsum("kij,jl,kl->i", Rq, system.quad_inertia, quads[:, 10:13])
    return h


class _SineCommands(LeafSystem):
    """Hover commands plus seeded random sums of sines (bounded), one port per quadrotor."""

    def __init__(self, system, seed, amp_thrust=0.2, amp_moment=2e-5):
        super().__init__()
        rng = np.random.default_rng(seed)
        n = system.n_quads
        self._base = hover_commands(system)
        self._A = rng.uniform(0.5, 1.0, (n, 4, 3)) * np.array([amp_thrust, amp_moment, amp_moment, amp_moment])[None, :, None]
        self._w = rng.uniform(2.0, 12.0, (n, 4, 3))
        self._ph = rng.uniform(0.0, 2 * np.pi, (n, 4, 3))
        self.bound = self._base + self._A.sum(axis=-1)
        for i in range(n):
            self.DeclareVectorOutputPort(f"command_{i}", 4, lambda c, o, i=i: o.SetFromVector(self.value(c.get_time())[i]))

    def value(self, t):
        return self._base + (self._A * np.sin(self._w * t + self._ph)).sum(axis=-1)


class _ZohRandomCommands(LeafSystem):
    """Hover plus seeded uniform random commands, held for one period (a 256 Hz controller's output)."""

    def __init__(self, system, seed, period=1 / 256, amp=(0.15, 1e-5, 1e-5, 1e-5)):
        super().__init__()
        self._rng = np.random.default_rng(seed)
        self._base = hover_commands(system)
        self._amp = np.asarray(amp)
        n = system.n_quads
        self.DeclareDiscreteState(self._base.ravel())
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        for i in range(n):
            self.DeclareVectorOutputPort(
                f"command_{i}", 4, lambda c, o, i=i: o.SetFromVector(c.get_discrete_state_vector().value()[4 * i:4 * i + 4]),
                prerequisites_of_calc={self.xd_ticket()})

    def _update(self, context, xd):
        u = self._base + self._rng.uniform(-1.0, 1.0, self._base.shape) * self._amp
        xd.get_mutable_vector().SetFromVector(u.ravel())


# --------------------------------------------------------------------------- payload-only plant


def test_hover_commands_balance_weight(system):
    cmd = hover_commands(system)
    assert cmd.shape == (system.n_quads, 4)
    np.testing.assert_allclose(cmd[:, 1:], 0.0)
    np.testing.assert_allclose(cmd[:, 0], system.quad_mass * system.gravity + system.hover_tensions(), rtol=1e-15)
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
    np.testing.assert_allclose((R1 - R0) / h, R0 @ hat(w), atol=1e-5)


def test_wrench_plant_hover_and_free_fall(system):
    plant = PayloadWrenchPlant(system)
    ctx = plant.CreateDefaultContext()
    m, g = system.payload_mass, system.gravity
    plant.GetInputPort("wrench").FixValue(ctx, [0, 0, m * g, 0, 0, 0])
    Simulator(plant, ctx).AdvanceTo(2.0)
    np.testing.assert_allclose(plant.GetOutputPort("payload_state").Eval(ctx)[:3], 0.0, atol=1e-12)
    ctx2 = plant.CreateDefaultContext()  # unconnected wrench: free fall, an exact parabola
    Simulator(plant, ctx2).AdvanceTo(1.0)
    np.testing.assert_allclose(ctx2.get_continuous_state_vector().CopyToVector()[:3], [0, 0, -0.5 * g], atol=1e-9)


# --------------------------------------------------------------------------- helpers


def test_constant_tensor_helpers_match_rotations():
    rng = np.random.default_rng(1)
    q = quat_normalize(rng.normal(size=(7, 4)))
    w = rng.normal(size=(7, 3))
    a = rng.normal(size=(7, 3))
    np.testing.assert_allclose(batched.rotations(q), quat_to_rot(q), atol=1e-14)
    np.testing.assert_allclose(batched.quat_rates(q, w), quat_derivative(q, w), atol=1e-14)
    np.testing.assert_allclose(batched.cross_rows(a, w), cross(a, w), atol=1e-14)
    np.testing.assert_allclose((a[0] @ batched.HAT).reshape(3, 3), hat(a[0]), atol=1e-15)


def _lcp_brute_force(G, b):
    k = b.size
    for active in itertools.product([False, True], repeat=k):
        act = np.array(active)
        t = np.zeros(k)
        if act.any():
            t[act] = np.linalg.solve(G[np.ix_(act, act)], b[act])
        w = G @ t - b
        if t.min() >= -1e-12 and w.min() >= -1e-12:
            return t
    raise AssertionError("no LCP solution")


@pytest.mark.parametrize("k", [1, 3, 4, 6, 8, 16])
def test_solve_lcp_complementarity(k):
    rng = np.random.default_rng(k)
    for _ in range(30):
        A = rng.normal(size=(k, k))
        G = A @ A.T + 0.1 * np.eye(k)
        b = rng.normal(size=k)
        t = solve_lcp(G, b)
        w = G @ t - b
        scale = np.abs(b).max()
        assert t.min() >= 0.0
        assert w.min() >= -1e-10 * scale
        assert abs(t @ w) <= 1e-10 * scale * (1 + np.abs(t).max())
        if k <= 8:
            np.testing.assert_allclose(t, _lcp_brute_force(G, b), atol=1e-10 * scale)


def test_state_layout_helpers(system):
    n = system.n_quads
    x = np.arange(plant_state_size(n), dtype=float)
    pay, quads = split_state(x)
    np.testing.assert_array_equal(pay, x[PAYLOAD_SLICE])
    for i in range(n):
        np.testing.assert_array_equal(quads[i], x[quad_slice(i)])
    x0 = hover_state(system, (1.0, 2.0, 3.0))
    geo = cable_geometry(system, x0)
    np.testing.assert_allclose(geo.length_error, 0.0, atol=1e-15)
    np.testing.assert_allclose(geo.n, np.tile([0, 0, 1.0], (n, 1)), atol=1e-15)
    np.testing.assert_allclose(geo.a, np.array([1.0, 2.0, 3.0]) + system.attachments)


# --------------------------------------------------------------------------- ports


def test_initial_state_is_the_default_state(system):
    """``initial_state=`` is the plant's default continuous state, so a default context starts a
    run there: hover 1.2 m away from the origin, held by the hover commands, stays put exactly
    (an equilibrium, as at the origin) through the initialisation event and 0.5 s of simulation.
    A state of the wrong size is refused with a message naming it."""
    x0 = hover_state(system, (1.2, -0.4, 0.5))
    plant = CableSuspendedPayloadPlant(system, initial_state=x0)
    ctx = plant.CreateDefaultContext()
    np.testing.assert_array_equal(ctx.get_continuous_state_vector().CopyToVector(), x0)
    for port, u in zip(plant.command_ports, hover_commands(system)):
        port.FixValue(ctx, u)
    sim = Simulator(plant, ctx)
    configure_simulator(sim)
    sim.AdvanceTo(0.5)
    np.testing.assert_allclose(ctx.get_continuous_state_vector().CopyToVector(), x0, rtol=0.0, atol=1e-12)
    assert plant.impulse_count(ctx) == 0 and plant.cable_taut_flags(ctx).all()
    with pytest.raises(ValueError, match="initial_state"):
        CableSuspendedPayloadPlant(system, initial_state=x0[:-1])


def test_configure_simulator_refuses_a_scheme_without_error_control():
    plant = PayloadWrenchPlant(load_scenario("paper-circle").system)
    with pytest.raises(ValueError, match="runge_kutta2 has no error control; give fixed_step"):
        configure_simulator(Simulator(plant), integrator="runge_kutta2")
    integ = configure_simulator(Simulator(plant), integrator="runge_kutta2", fixed_step=1 / 256)
    assert integ.get_fixed_step_mode() and integ.get_maximum_step_size() == 1 / 256


@pytest.mark.parametrize("name", ["paper-circle", "triangle-3", "hexagon-6"])
def test_ports_and_state_layout(name):
    system = load_scenario(name).system
    n = system.n_quads
    plant = CableSuspendedPayloadPlant(system)
    assert [plant.get_input_port(i).get_name() for i in range(plant.num_input_ports())] == (
        [f"quad_{i}_command" for i in range(n)] + ["payload_disturbance"])
    assert [plant.get_input_port(i).size() for i in range(plant.num_input_ports())] == [4] * n + [6]
    assert [plant.get_output_port(i).get_name() for i in range(plant.num_output_ports())] == (
        ["payload_state"] + [f"quad_{i}_state" for i in range(n)] + ["cable_tensions", "applied_commands",
                                                                     "cable_impulse"])
    assert [plant.get_output_port(i).size() for i in range(plant.num_output_ports())] == (
        [13] * (1 + n) + [n, 4 * n, 6])
    ctx = plant.CreateDefaultContext()
    assert ctx.num_continuous_states() == 13 * (1 + n) == plant_state_size(n)
    np.testing.assert_array_equal(ctx.get_continuous_state_vector().CopyToVector(), hover_state(system))
    # State outputs have no direct feedthrough (safe to feed back without a loop).
    for i in range(1 + n):
        for j in range(plant.num_input_ports()):
            assert not plant.HasDirectFeedthrough(j, i)
    # Outputs are the state blocks.
    rng = np.random.default_rng(2)
    x = hover_state(system) + 0.01 * rng.normal(size=13 * (1 + n))
    ctx.SetContinuousState(x)
    y = plant.GetOutputPort("quad_1_state").Eval(ctx)
    np.testing.assert_allclose(y[[0, 1, 2, 7, 8, 9, 10, 11, 12]], x[quad_slice(1)][[0, 1, 2, 7, 8, 9, 10, 11, 12]])
    np.testing.assert_allclose(y[3:7], quat_normalize(x[quad_slice(1)][3:7]))


def test_wrong_size_and_unconnected_inputs_raise(system):
    plant = CableSuspendedPayloadPlant(system)
    ctx = plant.CreateDefaultContext()
    with pytest.raises(RuntimeError, match="quad_2_command"):
        plant.GetInputPort("quad_2_command").FixValue(ctx, np.zeros(3))
    with pytest.raises(RuntimeError, match="payload_disturbance"):
        plant.GetInputPort("payload_disturbance").FixValue(ctx, np.zeros(3))
    with pytest.raises(RuntimeError, match="quad_0_command"):
        plant.EvalTimeDerivatives(ctx)
    b = DiagramBuilder()
    p = b.AddSystem(CableSuspendedPayloadPlant(system))
    wrong = b.AddSystem(PayloadWrenchPlant(system))
    with pytest.raises(RuntimeError, match="quad_0_command"):
        b.Connect(wrong.get_output_port(0), p.GetInputPort("quad_0_command"))


def test_thrust_saturation_and_applied_commands(system):
    cmds = hover_commands(system)
    cmds[0, 0] = 100.0
    cmds[1, 0] = -3.0
    plant, ctx = fixed_plant(system, cmds)
    applied = plant.GetOutputPort("applied_commands").Eval(ctx).reshape(-1, 4)
    expected = cmds.copy()
    expected[0, 0] = system.thrust_max
    expected[1, 0] = system.thrust_min
    np.testing.assert_allclose(applied, expected)
    # Same derivative as with the saturated commands given directly.
    plant2, ctx2 = fixed_plant(system, expected)
    np.testing.assert_allclose(plant.EvalTimeDerivatives(ctx).CopyToVector(),
                               plant2.EvalTimeDerivatives(ctx2).CopyToVector(), rtol=1e-14, atol=1e-14)


# --------------------------------------------------------------------------- derivatives


def _reference_dynamics(system, x, U, wrench, kp, kd):
    """An independent, loop-based implementation of DESIGN.md section 2 (all cables taut).

    Accelerations are affine in the tensions; the stabilised constraint
    ``ë_i + kd ė_i + kp e_i`` is probed for each unit tension, and the LCP
    over it is solved by enumerating active sets.
    """
    n = system.n_quads
    pay, quads = split_state(x)
    mL, JL, mq, Jq = system.payload_mass, system.payload_inertia, system.quad_mass, system.quad_inertia
    g = np.array([0.0, 0.0, -system.gravity])
    RL = quat_to_rot(pay[3:7])
    wL = pay[10:13]
    f = np.clip(U[:, 0], system.thrust_min, system.thrust_max)

    def accelerations(t):
        a_pay = wrench[:3] / mL + g
        moment = wrench[3:] - np.cross(wL, JL @ wL)
        a_quads, al_quads, cdd = [], [], []
        n_dirs = []
        for i in range(n):
            a_i = pay[0:3] + RL @ system.attachments[i]
            d = quads[i, 0:3] - a_i
            ni = d / np.linalg.norm(d)
            n_dirs.append(ni)
            a_pay = a_pay + t[i] * ni / mL
            moment = moment + np.cross(system.attachments[i], RL.T @ ni) * t[i]
        al_pay = np.linalg.solve(JL, moment)
        for i in range(n):
            Ri = quat_to_rot(quads[i, 3:7])
            a_quads.append(f[i] * Ri[:, 2] / mq + g - t[i] * n_dirs[i] / mq)
            wi = quads[i, 10:13]
            al_quads.append(np.linalg.solve(Jq, U[i, 1:] - np.cross(wi, Jq @ wi)))
            r_w = RL @ system.attachments[i]
            w_w = RL @ wL
            d = quads[i, 0:3] - pay[0:3] - r_w
            dd = quads[i, 7:10] - pay[7:10] - np.cross(w_w, r_w)
            ddd = a_quads[i] - a_pay - np.cross(RL @ al_pay, r_w) - np.cross(w_w, np.cross(w_w, r_w))
            L = np.linalg.norm(d)
            e = L - system.cable_lengths[i]
            edot = d @ dd / L
            eddot = (d @ ddd + dd @ dd - edot**2) / L
            cdd.append(eddot + kd * edot + kp * e)
        return np.array(cdd), a_pay, al_pay, np.array(a_quads), np.array(al_quads)

    c0 = accelerations(np.zeros(n))[0]
    A = np.stack([accelerations(np.eye(n)[j])[0] - c0 for j in range(n)], axis=1)
    t = None
    for active in itertools.product([False, True], repeat=n):
        act = np.array(active)
        tt = np.zeros(n)
        if act.any():
            tt[act] = np.linalg.solve(A[np.ix_(act, act)], -c0[act])
        w = -(c0 + A @ tt)  # w ≥ 0: the stabilised cable length accelerates inwards
        if tt.min() >= -1e-10 and w.min() >= -1e-10:
            t = tt
            break
    assert t is not None
    _, a_pay, al_pay, a_quads, al_quads = accelerations(t)
    return t, a_pay, al_pay, a_quads, al_quads


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_derivatives_match_independent_implementation(system, seed):
    x, U, rng = random_state_and_commands(system, seed)
    S = x.reshape(-1, 13)
    wrench = rng.normal(size=6) * [0.3, 0.3, 0.3, 0.01, 0.01, 0.01]
    plant, ctx = fixed_plant(system, U, baumgarte_omega=BAUMGARTE_OMEGA)
    plant.GetInputPort("payload_disturbance").FixValue(ctx, wrench)
    ctx.SetContinuousState(x)
    xdot = plant.EvalTimeDerivatives(ctx).CopyToVector().reshape(-1, 13)
    tensions = plant.GetOutputPort("cable_tensions").Eval(ctx)
    t, a_pay, al_pay, a_quads, al_quads = _reference_dynamics(
        system, x, U, wrench, BAUMGARTE_OMEGA**2, 2 * BAUMGARTE_OMEGA)
    np.testing.assert_allclose(tensions, t, atol=1e-9)
    np.testing.assert_allclose(xdot[:, 0:3], S[:, 7:10], atol=1e-15)
    np.testing.assert_allclose(xdot[:, 3:7], quat_derivative(S[:, 3:7], S[:, 10:13]), atol=1e-12)
    np.testing.assert_allclose(xdot[0, 7:10], a_pay, atol=1e-9)
    np.testing.assert_allclose(xdot[0, 10:13], al_pay, atol=1e-9)
    np.testing.assert_allclose(xdot[1:, 7:10], a_quads, atol=1e-9)
    np.testing.assert_allclose(xdot[1:, 10:13], al_quads, atol=1e-9)


def test_seeded_states_exercise_both_lcp_branches(system):
    # The derivative test above is only meaningful if some seeds have a zero tension.
    zero = []
    for seed in range(4):
        x, U, _ = random_state_and_commands(system, seed)
        plant, ctx = fixed_plant(system, U)
        ctx.SetContinuousState(x)
        zero.append(bool((plant.GetOutputPort("cable_tensions").Eval(ctx) == 0.0).any()))
    assert any(zero) and not all(zero)


@pytest.mark.parametrize("name", ["paper-circle", "triangle-3", "hexagon-6"])
def test_compiled_derivative_agrees_with_numpy(name):
    """plant_kernel.taut_dynamics (the compiled fast path) against the numpy derivative (and the
    compiled cable length errors of the witness functions against theirs), on
    seeded swinging states with every cable pulling, before and after a payload mass change,
    and with slack cables (a cleared flag, a cable short of its taut band, one stretched past the
    missed-event stretch with its flag cleared); it declines (the numpy path runs) only where a
    taut cable's tension would be negative."""
    from drake_etnmpc.plant import kernel as plant_kernel
    from drake_etnmpc.config.params import MassChangeParams

    system = load_scenario(name).system
    n = system.n_quads
    plant = CableSuspendedPayloadPlant(system, mass_change=MassChangeParams(time=1.0, mass_factor=1.4,
                                                                            inertia_factor=1.3))
    assert plant._kernel is not None

    def kernel(x, U, w, flags, phase=0):
        out = np.empty(x.size), np.empty(n), np.empty(n)
        ok = plant_kernel.taut_dynamics(x, U, w, *plant._payload_sets[phase], *plant._kernel_params, flags, *out)
        return ok, out

    def mild(seed):  # near hover: cables at length, the team translating, thrusts ± 10 %: all pulling
        rng = np.random.default_rng(100 + seed)
        x = hover_state(system, (0.1, -0.2, 0.5)).reshape(-1, 13)
        x[:, 7:10] = rng.normal(size=3) * 0.3
        x[1:, 10:13] = rng.normal(size=(n, 3)) * 0.2
        U = hover_commands(system) * (1.0 + 0.1 * rng.uniform(-1, 1, size=(n, 1)) * [1, 0, 0, 0])
        return x.ravel(), U, rng.normal(size=6) * [0.05, 0.05, 0.05, 1e-4, 1e-4, 1e-4]

    def swinging(seed):
        x, U, rng = random_state_and_commands(system, seed)
        return x, U, rng.normal(size=6) * [0.3, 0.3, 0.3, 0.01, 0.01, 0.01]

    used = 0
    for x, U, w in [swinging(seed) for seed in range(12)] + [mild(seed) for seed in range(6)]:
        flags = np.ones(n, dtype=bool)
        for phase in (0, 1):
            ok, (xd, t, f) = kernel(x, U, w, flags, phase)
            ref = plant._dynamics_numpy(x, U, w, flags, phase)
            if ok:
                used += 1
                np.testing.assert_allclose(xd, ref[0], rtol=1e-12, atol=1e-12)
                np.testing.assert_allclose(t, ref[1], rtol=1e-12, atol=1e-13)
                np.testing.assert_array_equal(f, ref[2])
                assert (t > 0).all()
            else:  # it only declines where the LCP has a zero tension
                assert (ref[1] == 0.0).any()
            np.testing.assert_allclose(plant._length_errors(x), plant._length_errors_numpy(x), atol=1e-15)
            got = plant._dynamics(x, U, w, flags, phase)  # whichever path: the same numbers
            for a, b in zip(got, ref):
                np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    assert used >= 12, used  # 18 states x 2 phases; the swinging ones often have a zero tension
    # Slack cables: the same numbers as the numpy path (which has exact zeros for them).
    def same_as_numpy(x, U, w, flags):
        ok, (xd, t, f) = kernel(x, U, w, flags)
        ref = plant._dynamics_numpy(x, U, w, flags)
        assert ok
        np.testing.assert_allclose(xd, ref[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(t, ref[1], rtol=1e-12, atol=1e-13)
        np.testing.assert_array_equal(f, ref[2])
        return t

    hover, U0 = hover_state(system), hover_commands(system)
    for seed in range(6):
        x, U, w = mild(seed)
        for slack in range(n):
            flags = np.ones(n, dtype=bool)
            flags[slack] = False  # a cleared flag: no tension, whatever its length
            t = same_as_numpy(x, U, w, flags)
            assert t[slack] == 0.0 and (np.delete(t, slack) > 0).all()
        short = x.copy().reshape(-1, 13)  # cable 0 shorter than its taut band, its flag set
        short[1, 0:3] = short[0, 0:3] + (short[1, 0:3] - short[0, 0:3]) * 0.9
        assert same_as_numpy(short.ravel(), U, w, np.ones(n, dtype=bool))[0] == 0.0
        long = x.copy().reshape(-1, 13)  # cable 0 stretched past MISSED_EVENT_STRETCH, flag cleared
        long[1, 2] += 2 * plant.MISSED_EVENT_STRETCH
        flags = np.ones(n, dtype=bool)
        flags[0] = False
        assert same_as_numpy(long.ravel(), U, w, flags)[0] > 0.0
    assert (same_as_numpy(hover, U0, np.zeros(6), np.zeros(n, dtype=bool)) == 0.0).all()  # all slack
    # Declines: the payload pushed up (the unconstrained tensions are negative).
    w = np.zeros(6)
    assert kernel(hover, U0, w, np.ones(n, dtype=bool))[0]
    up = np.array([0.0, 0.0, 3.0 * system.payload_mass * system.gravity, 0.0, 0.0, 0.0])
    assert not kernel(hover, U0, up, np.ones(n, dtype=bool))[0]
    assert (plant._dynamics(hover, U0, up, np.ones(n, dtype=bool))[1] == 0.0).all()
    # compiled=False: the numpy path only.
    assert CableSuspendedPayloadPlant(system, compiled=False)._kernel is None


def test_slack_cable_carries_no_tension(system):
    x = hover_state(system)
    x[quad_slice(2)][2] -= 0.05  # quad 2 five cm low: its cable is slack
    plant, ctx = fixed_plant(system, hover_commands(system))
    ctx.SetContinuousState(x)
    t = plant.GetOutputPort("cable_tensions").Eval(ctx)
    assert t[2] == 0.0 and t.min() >= 0.0 and t.sum() > 0.0
    xdot = plant.EvalTimeDerivatives(ctx).CopyToVector()
    f2 = hover_commands(system)[2, 0]
    np.testing.assert_allclose(xdot[quad_slice(2)][7:10], [0, 0, f2 / system.quad_mass - system.gravity], atol=1e-12)


# --------------------------------------------------------------------------- simulations


@pytest.mark.parametrize("name", ["paper-circle", "triangle-3", "hexagon-6", "16-ring"])
def test_hover_is_an_exact_equilibrium(name):
    system = team_system(16) if name == "16-ring" else load_scenario(name).system
    plant, ctx = fixed_plant(system, hover_commands(system))
    x0 = hover_state(system, (0.3, -0.4, 1.0))
    ctx.SetContinuousState(x0)
    sim = Simulator(plant, ctx)
    configure_simulator(sim)
    sim.AdvanceTo(2.0)
    x = ctx.get_continuous_state_vector().CopyToVector()
    pay, quads = split_state(x)
    assert np.abs(pay[0:3] - x0[0:3]).max() < 1e-6
    assert np.abs(quads[:, 0:3] - split_state(x0)[1][:, 0:3]).max() < 1e-6
    np.testing.assert_allclose(plant.GetOutputPort("cable_tensions").Eval(ctx), system.hover_tensions(), atol=1e-6)
    assert plant.impulse_count(ctx) == 0 and plant.slack_count(ctx) == 0


def _swing_initial_state(system):
    x = hover_state(system, (0.0, 0.0, 1.0))
    x[7:10] = [0.3, 0.2, 0.0]  # payload swings sideways; vertical cables: stretch rates stay zero
    x[10:13] = [0.0, 0.0, 0.2]
    return x


@pytest.mark.parametrize("settings", [
    dict(integrator="runge_kutta3", accuracy=1e-4),
    dict(integrator="runge_kutta2", fixed_step=1 / 256),
], ids=["rk3-1e-4", "rk2-fixed-256Hz"])
@pytest.mark.parametrize("zoh", [False, True], ids=["sines", "zoh-256Hz"])
def test_swinging_with_random_commands_keeps_cables_at_length(system, settings, zoh):
    source = _ZohRandomCommands(system, seed=11) if zoh else _SineCommands(system, seed=7)
    diagram, plant = driven_plant(system, source)
    sim = Simulator(diagram)
    root = sim.get_mutable_context()
    pctx = plant.GetMyMutableContextFromRoot(root)
    pctx.SetContinuousState(_swing_initial_state(system))
    configure_simulator(sim, **settings)
    worst = {"err": 0.0, "t_min": np.inf, "slack": 0, "angle": 0.0}

    def monitor(root_context):
        c = plant.GetMyContextFromRoot(root_context)
        x = c.get_continuous_state_vector().CopyToVector()
        taut = plant.cable_taut_flags(c)
        geo = cable_geometry(system, x)
        err = geo.length_error
        worst["angle"] = max(worst["angle"], np.degrees(np.arccos(geo.n[:, 2].min())))
        worst["slack"] += int((~taut).sum())
        if taut.any():
            worst["err"] = max(worst["err"], np.abs(err[taut]).max())
        worst["t_min"] = min(worst["t_min"], plant.GetOutputPort("cable_tensions").Eval(c).min())

    sim.set_monitor(monitor)
    sim.AdvanceTo(5.0)
    x = pctx.get_continuous_state_vector().CopyToVector()
    assert worst["err"] <= 1e-4, worst
    # Every cable pulls the whole time, not just stays taut with zero tension: measured minimum
    # 0.350-0.386 N over the four cases (hover 0.569 N); 0.1 N is the scenario's tension_min.
    assert worst["t_min"] > 0.1, worst
    assert worst["slack"] == 0 and plant.impulse_count(pctx) == 0  # this swing never slackens a cable
    assert worst["angle"] > 3.0, worst  # it did swing
    q = x[3::13]
    np.testing.assert_allclose(np.linalg.norm(x.reshape(-1, 13)[:, 3:7], axis=1), 1.0, atol=1e-6)
    assert np.all(np.isfinite(q))


def _spinning_state(system, rng):
    """The team spinning about a slightly tilted axis, cables near the attachment plane, and translating.

    Without gravity, cables pointing radially outwards in the payload's plane
    and a spin about the payload's z axis are a relative equilibrium; the
    inclinations and the axis are perturbed so that the tensions vary. A
    rigid motion keeps every distance, so every stretch rate is exactly zero.
    """
    n = system.n_quads
    x = hover_state(system)
    pay, quads = split_state(x)
    radial = system.attachments * [1.0, 1.0, 0.0]
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    incl = np.radians(np.resize([75.0, 90.0, 85.0, 100.0], n))  # from the payload's z axis
    dirs = radial * np.sin(incl)[:, None] + np.array([0, 0, 1.0]) * np.cos(incl)[:, None]
    quads[:, 0:3] = system.attachments + dirs * system.cable_lengths[:, None]
    omega = np.array([0.3, 0.2, 4.0])  # world frame
    v0 = np.array([0.5, -0.2, 0.3])
    pay[7:10] = v0
    pay[10:13] = omega  # payload level: body = world
    quads[:, 7:10] = v0 + np.cross(omega, quads[:, 0:3])
    quads[:, 10:13] = rng.normal(size=(n, 3))  # spinning quadrotors: decoupled, no thrust
    return x


def test_momentum_and_energy_conserved_without_gravity_and_thrust(system):
    sys0 = dataclasses.replace(system, gravity=0.0, thrust_min=0.0)
    rng = np.random.default_rng(5)
    x0 = _spinning_state(sys0, rng)
    np.testing.assert_allclose(cable_geometry(sys0, x0).stretch_rate, 0.0, atol=1e-14)
    plant, ctx = fixed_plant(sys0, np.zeros((sys0.n_quads, 4)))
    ctx.SetContinuousState(x0)
    sim = Simulator(plant, ctx)
    configure_simulator(sim, accuracy=1e-6)
    P0, H0, E0 = team_momentum(sys0, x0), _angular_momentum(sys0, x0), team_energy(sys0, x0)
    t_min, dP, dH, dE, err = np.inf, 0.0, 0.0, 0.0, 0.0
    for t in np.linspace(0.1, 3.0, 30):
        sim.AdvanceTo(t)
        x = ctx.get_continuous_state_vector().CopyToVector()
        assert plant.cable_taut_flags(ctx).all()
        t_min = min(t_min, plant.GetOutputPort("cable_tensions").Eval(ctx).min())
        dP = max(dP, np.linalg.norm(team_momentum(sys0, x) - P0) / np.linalg.norm(P0))
        dH = max(dH, np.linalg.norm(_angular_momentum(sys0, x) - H0) / np.linalg.norm(H0))
        dE = max(dE, abs(team_energy(sys0, x) - E0) / E0)
        err = max(err, np.abs(cable_geometry(sys0, x).length_error).max())
    assert t_min > 2.0  # every cable pulls hard the whole time
    assert plant.impulse_count(ctx) == 0
    assert dP < 1e-9, dP
    assert dH < 1e-6, dH
    assert dE < 1e-6, dE
    assert err < 1e-6, err


def test_cable_impulse_is_an_inelastic_momentum_conserving_jerk(system):
    rng = np.random.default_rng(9)
    plant = CableSuspendedPayloadPlant(system)
    tested = 0
    for _ in range(40):
        x = _spinning_state(system, rng)
        S = x.reshape(-1, 13)
        S[:, 7:10] += rng.normal(size=S[:, 7:10].shape) * 0.5
        S[0, 10:13] += rng.normal(size=3)
        if cable_geometry(system, x).stretch_rate.max() <= 0.0:
            continue
        tested += 1
        x1 = plant.apply_cable_impulse(x, np.ones(system.n_quads, bool))
        s1 = cable_geometry(system, x1).stretch_rate
        assert s1.max() <= 1e-12  # no cable stretches afterwards
        lam_nonzero = np.abs(s1) < 1e-12
        assert lam_nonzero.any()
        np.testing.assert_allclose(team_momentum(system, x1), team_momentum(system, x), atol=1e-12)
        np.testing.assert_allclose(_angular_momentum(system, x1), _angular_momentum(system, x), atol=1e-12)
        assert team_energy(system, x1) <= team_energy(system, x) + 1e-12
        np.testing.assert_array_equal(x1.reshape(-1, 13)[:, 0:3], S[:, 0:3])  # positions untouched
    assert tested >= 10


def _dropped_state(system, height=0.2, payload_velocity=(0.0, 0.0, 0.0)):
    x = hover_state(system, (0.0, 0.0, 1.0))
    x[2] += height
    x[7:10] = payload_velocity
    return x


@pytest.mark.parametrize("settings", [
    dict(integrator="runge_kutta3", accuracy=1e-4),
    dict(integrator="runge_kutta2", fixed_step=1 / 256),
], ids=["rk3-1e-4", "rk2-fixed-256Hz"])
def test_slack_payload_falls_as_a_parabola_then_jerks(system, settings):
    n, g, height = system.n_quads, system.gravity, 0.2
    U = np.zeros((n, 4))
    U[:, 0] = system.quad_mass * g  # each quadrotor holds only itself
    plant, ctx = fixed_plant(system, U)
    x0 = _dropped_state(system, height)
    ctx.SetContinuousState(x0)
    sim = Simulator(plant, ctx)
    configure_simulator(sim, **settings)
    sim.Initialize()
    assert not plant.cable_taut_flags(ctx).any()
    t_hit = np.sqrt(2 * height / g)
    for t in np.linspace(0.02, t_hit - 1e-3, 10):
        sim.AdvanceTo(t)
        x = ctx.get_continuous_state_vector().CopyToVector()
        assert abs(x[2] - (x0[2] - 0.5 * g * t * t)) < 1e-9
        np.testing.assert_allclose(x[13:].reshape(-1, 13)[:, 0:3], x0[13:].reshape(-1, 13)[:, 0:3], atol=1e-12)
        np.testing.assert_allclose(plant.GetOutputPort("cable_tensions").Eval(ctx), 0.0)
        assert plant.impulse_count(ctx) == 0
    # Through the jerk: total external force is constant (thrusts vertical, quadrotors do not turn),
    # so the team's momentum is exactly P0 − mL g t e3 before and after it.
    P0 = team_momentum(system, x0)
    sim.AdvanceTo(t_hit + 1e-4)
    assert plant.impulse_count(ctx) == 1
    assert plant.cable_taut_flags(ctx).all()
    x = ctx.get_continuous_state_vector().CopyToVector()
    geo = cable_geometry(system, x)
    assert np.abs(geo.stretch_rate).max() < 1e-4
    # Overshoot before the jerk ≤ speed × isolation window (2 m/s × 1e-5 s), then Baumgarte pulls it back.
    assert np.abs(geo.length_error).max() < 2e-5
    tt = ctx.get_time()
    P_expected = P0 - system.payload_mass * g * tt * np.array([0, 0, 1.0])
    assert np.linalg.norm(team_momentum(system, x) - P_expected) < 1e-9 * system.total_mass * g * tt
    # Perfectly inelastic, symmetric jerk. The drop is vertical, the cables hang vertically and the
    # layout is a square about the payload's centre (equal lengths, diagonal inertia), so the four
    # cables jerk taut together at t_hit with equal vertical impulses and nothing turns. Momentum
    # through the jerk: mL v0 = (mL + N mq) v+ with v0 = -g t_hit, so v+ = mL v0 / (mL + N mq) (the
    # payload keeps a fifth of its speed). After it the taut team falls together under the net
    # external force -mL g e3 (each thrust holds its own quadrotor):
    #     v(tt) = v+ - mL g (tt - t_hit) / (mL + N mq) = -mL g tt / (mL + N mq),
    # whenever in [t_hit, tt] the jerk was located (here v+ = -0.37303 m/s, v(tt) = -0.37321 m/s).
    # Tolerance from the impulse model: the jerk sets every stretch rate to zero, then Baumgarte
    # (the plant's default ω = 20 rad/s, ζ = 1) pulls the overshoot e0 <= 2e-5 m back, so after
    # Δ <= 1e-4 s, ė = -e0 ω² Δ exp(-ω Δ), |ė| <= 2e-5 * 400 * 1e-4 = 8e-7 m/s. With vertical cables
    # ė = vz_quad - vz_payload, and by momentum the payload is off v(tt) by N mq/(mL + N mq) |ė|.
    # Measured: |vz_quad - vz_payload| 6.6e-7 (rk3) / 4.1e-7 (rk2), payload off v(tt) 5.4e-7 / 3.3e-7.
    M = system.payload_mass + n * system.quad_mass
    v_jerk = system.payload_mass * -np.sqrt(2 * g * height) / M
    v_now = v_jerk - system.payload_mass * g * (tt - t_hit) / M
    assert x[9] == pytest.approx(v_now, abs=8e-7)
    np.testing.assert_allclose(x[13:].reshape(-1, 13)[:, 9], x[9], rtol=0.0, atol=8e-7)  # every quadrotor
    # The jerk's impulse on the payload (cable_impulse): its momentum change mL (v+ − v0), upward,
    # nothing sideways and no moment. Tolerance: the jerk is located within 1e-5 s, where the
    # payload's speed changes by g 1e-5, of which the jerk takes back N mq/M: mL g 1e-5 N mq/M.
    impulse = plant.GetOutputPort("cable_impulse").Eval(ctx)
    v0 = -np.sqrt(2 * g * height)
    assert impulse[2] == pytest.approx(system.payload_mass * (v_jerk - v0),
                                       abs=system.payload_mass * g * 1e-5 * n * system.quad_mass / M)
    np.testing.assert_allclose(impulse[[0, 1, 3, 4, 5]], 0.0, atol=1e-12)


def test_slack_to_taut_jerk_conserves_momentum_without_gravity(system):
    sys0 = dataclasses.replace(system, gravity=0.0, thrust_min=0.0)
    plant, ctx = fixed_plant(sys0, np.zeros((sys0.n_quads, 4)))
    x0 = _dropped_state(sys0, 0.1, payload_velocity=(0.1, 0.0, -1.0))
    ctx.SetContinuousState(x0)
    sim = Simulator(plant, ctx)
    configure_simulator(sim)
    sim.AdvanceTo(0.15)  # taut after ~0.1 s
    x = ctx.get_continuous_state_vector().CopyToVector()
    assert plant.impulse_count(ctx) >= 1
    np.testing.assert_allclose(team_momentum(sys0, x), team_momentum(sys0, x0), rtol=1e-9, atol=1e-12)
    assert team_energy(sys0, x) < team_energy(sys0, x0) - 1e-3  # inelastic
    geo = cable_geometry(sys0, x)
    taut = plant.cable_taut_flags(ctx)
    assert np.abs(geo.length_error[taut]).max() < 1e-4


# --------------------------------------------------------------------------- MultibodyPlant cross-check


# --------------------------------------------------------------------------- benchmark entry point


def test_plant_benchmark_reports_its_numbers():
    r = plant_benchmark((4,), duration=0.3, repeats=1, settings=("rk3_1e-4",), cases=("swing",))
    run = r["teams"]["4"]["runs"]["swing"]["rk3_1e-4"]
    assert run["realtime_factor"] > 0 and run["derivative_evaluations"] > 0
    assert run["max_cable_length_error_m"] < 1e-4
    assert r["teams"]["4"]["derivative"]["dynamics_numpy_us"] > 0
    assert set(r["lcp"]) == {"4", "8", "16"}
    for row in r["lcp"].values():
        for case in row.values():
            assert case["max_abs_difference"] is not None and case["max_abs_difference"] < 1e-9
