"""Tests of drake_etnmpc.control.cable_controller (Lee 2014 on S² × SO(3), DESIGN.md 3.4).

The closed-loop tests fly one quadrotor on one taut cable tied to a FIXED point (the
payload's attachment point held still), with the test-only plant below.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from drake_etnmpc.control.allocation import CABLE_COMMAND_SIZE
from drake_etnmpc.control.cable_controller import QuadrotorCableController
from drake_etnmpc.core.rotations import cross, exp_so3, quat_derivative, quat_from_axis_angle, quat_to_rot
from drake_etnmpc.config.loading import load_scenario
from drake_etnmpc.diagram import initial_state

E3 = np.array([0.0, 0.0, 1.0])


class TetheredQuadrotor(LeafSystem):
    """Test-only plant: quadrotor ``index`` on a massless taut cable to a fixed point.

    The anchor is the attachment point ``a = x_L + R_L r_i`` of a payload held still at
    ``payload_state``. Quadrotor dynamics (DESIGN.md section 2) with ``n = d/|d|``,
    ``d = x − a``:

        m v̇ = f R e3 − m g e3 − t n,   J Ω̇ = M − Ω × J Ω,   q̇ = ½ q ⊗ [0, Ω],

    thrust clipped to ``[thrust_min, thrust_max]`` as the team plant does. The tension
    is the constraint force of ``C = ½(|d|² − l²) = 0``: from
    ``C̈ = dᵀ(f R e3/m − g e3) − t|d|/m + |v|² = −2α Ċ − α² C`` (Baumgarte, α = 20 s⁻¹),
    and a cable cannot push, so ``t = max(0, ·)``; the raw value is on ``tension``.

    Ports: input ``command`` (4); outputs ``quad_state`` (13), ``payload_state`` (13,
    constant), ``tension`` (1, N, before clipping).
    """

    def __init__(self, system, index, payload_state, alpha=20.0):
        super().__init__()
        self._m = system.quad_mass
        self._J = system.quad_inertia
        self._Jinv = np.linalg.inv(self._J)
        self._g = system.gravity
        self._l = system.cable_lengths[index]
        self._fmin, self._fmax = system.thrust_min, system.thrust_max
        self._pay = np.asarray(payload_state, dtype=float).copy()
        self.anchor = self._pay[:3] + quat_to_rot(self._pay[3:7]) @ system.attachments[index]
        self._alpha = alpha
        self._cmd = self.DeclareVectorInputPort("command", 4)
        self.DeclareContinuousState(13)
        self.DeclareVectorOutputPort("quad_state", 13, self.CalcQuadState, prerequisites_of_calc={self.xc_ticket()})
        self.DeclareVectorOutputPort("payload_state", 13, self.CalcPayloadState,
                                     prerequisites_of_calc={self.nothing_ticket()})
        self.DeclareVectorOutputPort("tension", 1, self.CalcTension)

    def CalcQuadState(self, context, output):
        output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

    def CalcPayloadState(self, context, output):
        output.SetFromVector(self._pay)

    def CalcTension(self, context, output):
        output.SetFromVector([self._tension(context)[1]])

    def _tension(self, context):
        x = context.get_continuous_state_vector().CopyToVector()
        u = self._cmd.Eval(context)
        thrust = np.clip(u[0], self._fmin, self._fmax) * quat_to_rot(x[3:7])[:, 2]
        d, v = x[:3] - self.anchor, x[7:10]
        L = np.linalg.norm(d)
        C, Cd, a = 0.5 * (L * L - self._l**2), d @ v, self._alpha
        t = self._m / L * (d @ (thrust / self._m - self._g * E3) + v @ v + 2 * a * Cd + a * a * C)
        return x, t, thrust, d / L, u

    def DoCalcTimeDerivatives(self, context, derivatives):
        x, t, thrust, n, u = self._tension(context)
        W = x[10:13]
        acc = thrust / self._m - self._g * E3 - max(t, 0.0) * n / self._m
        Wd = self._Jinv @ (u[1:] - cross(W, self._J @ W))
        derivatives.get_mutable_vector().SetFromVector(np.concatenate([x[7:10], quat_derivative(x[3:7], W), acc, Wd]))


class CableCommandSource(LeafSystem):
    """A cable command from a function of time ``f(t) -> (15,)``."""

    def __init__(self, f):
        super().__init__()
        self._f = f
        self.DeclareVectorOutputPort("cable_command", CABLE_COMMAND_SIZE, self.CalcCommand)

    def CalcCommand(self, context, output):
        output.SetFromVector(self._f(context.get_time()))


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("paper-circle")


def cable_command(system, xi_des, om_des=np.zeros(3), om_des_dot=np.zeros(3), tension=None, index=0):
    """Command for a fixed attachment point: a_c = g e3, μ_des = −t ξ_des."""
    t = system.hover_tensions()[index] if tension is None else tension
    return np.concatenate([-t * np.asarray(xi_des), xi_des, om_des, om_des_dot, system.gravity * E3])


def fly(scenario, source, x0, duration, index=0):
    """Closed loop of the tethered quadrotor; returns time, quad states, tensions, commands, plant."""
    sys = scenario.system
    b = DiagramBuilder()
    plant = b.AddSystem(TetheredQuadrotor(sys, index, initial_state(scenario)[:13]))
    ctrl = b.AddSystem(QuadrotorCableController(sys, scenario.controller, index))
    src = b.AddSystem(source)
    b.Connect(src.get_output_port(), ctrl.GetInputPort("cable_command"))
    b.Connect(plant.GetOutputPort("quad_state"), ctrl.GetInputPort("quad_state"))
    b.Connect(plant.GetOutputPort("payload_state"), ctrl.GetInputPort("payload_state"))
    b.Connect(ctrl.GetOutputPort("command"), plant.GetInputPort("command"))
    dt = ctrl.period
    logs = [LogVectorOutput(p, b, dt) for p in
            (plant.GetOutputPort("quad_state"), plant.GetOutputPort("tension"), ctrl.GetOutputPort("command"))]
    diagram = b.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    x0 = initial_state(scenario)[13 * (index + 1):13 * (index + 2)] if x0 is None else x0
    plant.GetMyMutableContextFromRoot(ctx).SetContinuousState(x0)
    sim.get_mutable_integrator().set_target_accuracy(1e-6)
    sim.AdvanceTo(duration)
    q, t, c = (lg.FindLog(ctx) for lg in logs)
    return q.sample_times(), q.data().T, t.data()[0], c.data().T, plant


def cable_directions(plant, X):
    d = plant.anchor - X[:, :3]
    return d / np.linalg.norm(d, axis=1, keepdims=True), np.linalg.norm(d, axis=1)


def angle_deg(a, b):
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))


# --------------------------------------------------------------------------- structure


def test_ports_state_and_period(scenario):
    sys = scenario.system
    ctrl = QuadrotorCableController(sys, scenario.controller, 2)
    assert [ctrl.get_input_port(k).get_name() for k in range(3)] == ["cable_command", "quad_state", "payload_state"]
    assert [ctrl.get_input_port(k).size() for k in range(3)] == [CABLE_COMMAND_SIZE, 13, 13]
    assert ctrl.num_output_ports() == 1 and ctrl.get_output_port(0).get_name() == "command"
    assert ctrl.get_output_port(0).size() == 4
    ctx = ctrl.CreateDefaultContext()
    assert ctx.num_discrete_state_groups() == 1 and ctx.num_continuous_states() == 0
    # The output is the held state: no feedthrough, so upstream is evaluated only at updates.
    assert not any(ctrl.HasDirectFeedthrough(k, 0) for k in range(3))
    hover = sys.quad_mass * sys.gravity + sys.hover_tensions()[2]
    np.testing.assert_array_equal(ctrl.get_output_port(0).Eval(ctx), [hover, 0.0, 0.0, 0.0])
    assert ctrl.period == 1.0 / 256.0  # exact in binary
    attr = ctrl.GetUniquePeriodicDiscreteUpdateAttribute()
    assert attr.period_sec() == 1.0 / 256.0 and attr.offset_sec() == 0.0
    with pytest.raises(ValueError, match="index"):
        QuadrotorCableController(sys, scenario.controller, sys.n_quads)


@pytest.mark.parametrize("name", ["paper-circle", "triangle-3", "hexagon-6"])
def test_hover_is_a_fixed_point_of_the_law(name):
    sc = load_scenario(name)
    sys = sc.system
    x = initial_state(sc)
    pay = x[:13]
    for i in range(sys.n_quads):
        ctrl = QuadrotorCableController(sys, sc.controller, i)
        cmd, info = ctrl.control(cable_command(sys, -E3, index=i), x[13 * (i + 1):13 * (i + 2)], pay)
        np.testing.assert_allclose(cmd, ctrl.hover_command, atol=1e-12)
        np.testing.assert_allclose(ctrl.hover_command[0], sys.quad_mass * sys.gravity + sys.hover_tensions()[i])
        for key in ("e_xi", "e_omega", "e_R", "e_Omega"):
            np.testing.assert_allclose(info[key], 0.0, atol=1e-15)


def test_hover_is_an_equilibrium_of_the_closed_loop(scenario):
    sys = scenario.system
    plant = TetheredQuadrotor(sys, 0, initial_state(scenario)[:13])
    pctx = plant.CreateDefaultContext()
    x0 = initial_state(scenario)[13:26]
    pctx.SetContinuousState(x0)
    plant.GetInputPort("command").FixValue(pctx, QuadrotorCableController(sys, scenario.controller, 0).hover_command)
    np.testing.assert_allclose(plant.EvalTimeDerivatives(pctx).CopyToVector(), 0.0, atol=1e-12)
    assert plant.GetOutputPort("tension").Eval(pctx)[0] == pytest.approx(sys.hover_tensions()[0], rel=1e-12)
    t, X, _, C, _ = fly(scenario, ConstantVectorSource(cable_command(sys, -E3)), x0, 1.0)
    np.testing.assert_allclose(X - x0, 0.0, atol=1e-9)
    np.testing.assert_allclose(C - C[0], 0.0, atol=1e-9)


# --------------------------------------------------------------------------- closed loop


def test_tracks_a_20_degree_step_in_cable_direction(scenario):
    sys = scenario.system
    step = np.radians(20.0)
    xi_des = exp_so3(np.array([step, 0.0, 0.0])) @ -E3
    t, X, tension, C, plant = fly(scenario, ConstantVectorSource(cable_command(sys, xi_des)), None, 4.0)
    xi, length = cable_directions(plant, X)
    err = angle_deg(xi, np.tile(xi_des, (len(t), 1)))
    assert err[0] == pytest.approx(20.0, abs=1e-9)
    assert err[t >= 3.0].max() < 0.01 * 20.0  # within 1 % of the step after 3 s
    assert err.max() < 20.0 * 1.02  # it does not run away the other way first
    assert tension.min() > 0.1  # the cable stays taut all along
    assert np.abs(length - sys.cable_lengths[0]).max() < 1e-6  # the test plant keeps its constraint
    # At the new static equilibrium the cable carries the commanded tension (u∥ realises μ).
    assert tension[-1] == pytest.approx(sys.hover_tensions()[0], abs=1e-4)
    assert C[:, 0].max() < sys.thrust_max  # a physically flyable step: no thrust saturation


def test_feed_forward_terms_track_a_cone(scenario):
    """ξ_des sweeping a 15° cone at 2 rad/s: the ω_des, ω̇_des feed-forward removes the lag."""
    sys = scenario.system
    th, w = np.radians(15.0), 2.0

    def desired(t):
        s, c = np.sin(th), np.cos(th)
        xi = np.array([s * np.cos(w * t), s * np.sin(w * t), -c])
        xi_dot = np.array([-s * w * np.sin(w * t), s * w * np.cos(w * t), 0.0])
        xi_ddot = np.array([-s * w * w * np.cos(w * t), -s * w * w * np.sin(w * t), 0.0])
        return xi, cross(xi, xi_dot), cross(xi, xi_ddot)

    anchor = TetheredQuadrotor(sys, 0, initial_state(scenario)[:13]).anchor
    xi0, om0, _ = desired(0.0)
    x0 = np.zeros(13)
    x0[:3] = anchor - sys.cable_lengths[0] * xi0
    x0[3] = 1.0
    x0[7:10] = -sys.cable_lengths[0] * cross(om0, xi0)  # moving with the cone
    errors = {}
    for ff in (True, False):
        def f(t, ff=ff):
            xi, om, om_dot = desired(t)
            return cable_command(sys, xi, om if ff else 0 * om, om_dot if ff else 0 * om_dot)

        t, X, tension, _, plant = fly(scenario, CableCommandSource(f), x0, 5.0)
        xi, _ = cable_directions(plant, X)
        ref = np.stack([desired(tk)[0] for tk in t])
        errors[ff] = angle_deg(xi, ref)[t > 3.0].max()
        assert tension.min() > 0.0
    assert errors[True] < 0.5
    assert errors[False] > 3.0  # the feed-forward is what does it


def test_thrust_follows_tilted_quadrotor(scenario):
    """f = uᵀ R e3: a tilted quadrotor gets the projection of the same control force."""
    sys = scenario.system
    ctrl = QuadrotorCableController(sys, scenario.controller, 0)
    x = initial_state(scenario)
    quad = x[13:26].copy()
    cmd_level, info = ctrl.control(cable_command(sys, -E3), quad, x[:13])
    quad[3:7] = quat_from_axis_angle(np.array([0.3, 0.0, 0.0]))
    cmd_tilt, info_tilt = ctrl.control(cable_command(sys, -E3), quad, x[:13])
    np.testing.assert_allclose(info_tilt["u"], info["u"], atol=1e-12)
    assert cmd_tilt[0] == pytest.approx(cmd_level[0] * np.cos(0.3), rel=1e-12)
    assert cmd_tilt[1] < 0.0  # rolled +x: the moment rolls it back
    R_des = info_tilt["R_des"]
    np.testing.assert_allclose(R_des.T @ R_des, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R_des[:, 2], info["u"] / np.linalg.norm(info["u"]), atol=1e-12)


def test_gains_scale_the_cable_loop(scenario):
    """Linearised cable loop θ̈ + k_ω θ̇ + k_ξ θ = 0: the perpendicular force is m l k_ξ θ."""
    sys = scenario.system
    x = initial_state(scenario)
    eps = 1e-4
    xi_des = exp_so3(np.array([eps, 0.0, 0.0])) @ -E3
    for k_xi in (10.0, 40.0):
        params = dataclasses.replace(scenario.controller, k_xi=k_xi)
        ctrl = QuadrotorCableController(sys, params, 0)
        _, info = ctrl.control(cable_command(sys, xi_des), x[13:26], x[:13])
        # ξ_des = R_x(eps)(−e3) = (0, sin eps, −cos eps) puts the desired quadrotor at
        # a − l ξ_des, towards −y: the force pushes it there.
        assert info["u"][1] == pytest.approx(-sys.quad_mass * sys.cable_lengths[0] * k_xi * eps, rel=1e-3)


def test_compiled_update_is_the_law_of_control(scenario):
    """The 256 Hz update runs the law compiled (cable_controller._command_compiled,
    the same source as control()): equal commands on seeded inputs, through the system's own
    update; compiled=False runs the Python law."""
    from drake_etnmpc.control import cable_controller as cc

    rng = np.random.default_rng(3)
    for compiled in (True, False):
        ctrl = QuadrotorCableController(scenario.system, scenario.controller, 1, compiled=compiled)
        assert (ctrl._command_fn is cc._command_compiled) == compiled
        ctx = ctrl.CreateDefaultContext()
        for _ in range(6):
            c = rng.normal(size=CABLE_COMMAND_SIZE)
            c[3:6] /= np.linalg.norm(c[3:6])
            qs = np.r_[rng.normal(size=3), quat_from_axis_angle(rng.normal(size=3) * 0.5), rng.normal(size=6)]
            ps = np.r_[rng.normal(size=3), quat_from_axis_angle(rng.normal(size=3) * 0.5), rng.normal(size=6)]
            ctrl.GetInputPort("cable_command").FixValue(ctx, c)
            ctrl.GetInputPort("quad_state").FixValue(ctx, qs)
            ctrl.GetInputPort("payload_state").FixValue(ctx, ps)
            state = ctrl.AllocateDiscreteVariables()
            ctrl._update(ctx, state)  # the periodic update's handler
            expected, _ = ctrl.control(c, qs, ps)
            np.testing.assert_allclose(state.get_vector(0).CopyToVector(), expected, rtol=1e-13, atol=1e-13)
