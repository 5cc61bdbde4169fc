"""Tests of drake_etnmpc.control.payload_controller (geometric PD + feed-forward baseline)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_etnmpc.control.payload_controller import GeometricPayloadController
from drake_etnmpc.plant.payload_plant import PayloadWrenchPlant
from drake_etnmpc.control.reference import make_reference
from drake_etnmpc.core.rotations import quat_from_axis_angle, quat_to_rot, so3_error
from drake_etnmpc.config.loading import load_scenario

E3 = np.array([0.0, 0.0, 1.0])


def wrench_at(ctrl, x, t=0.0):
    ctx = ctrl.CreateDefaultContext()
    ctx.SetTime(t)
    ctrl.GetInputPort("payload_state").FixValue(ctx, x)
    return ctrl.GetOutputPort("wrench").Eval(ctx).copy(), ctx


@pytest.mark.parametrize("name", ["paper-circle", "triangle-3", "hexagon-6"])
def test_ports(name):
    sc = load_scenario(name)
    ctrl = GeometricPayloadController(sc.system, sc.controller, sc.reference)
    assert ctrl.num_input_ports() == 1 and ctrl.get_input_port(0).get_name() == "payload_state"
    assert ctrl.get_input_port(0).size() == 13
    assert [ctrl.get_output_port(k).get_name() for k in range(2)] == ["wrench", "lambda"]
    assert ctrl.GetOutputPort("wrench").size() == 6
    assert ctrl.GetOutputPort("lambda").size() == 3 * sc.n_quads - 6
    ctx = ctrl.CreateDefaultContext()
    assert ctx.num_total_states() == 0  # stateless with ki = 0
    assert ctrl.HasDirectFeedthrough(0, 0) and not ctrl.HasDirectFeedthrough(0, 1)
    np.testing.assert_array_equal(ctrl.GetOutputPort("lambda").Eval(ctx), np.zeros(3 * sc.n_quads - 6))


def test_hover_reference_gives_the_weight():
    sc = load_scenario("hover")
    sys = sc.system
    ctrl = GeometricPayloadController(sc.system, sc.controller, sc.reference)
    for t in (0.0, 3.7):
        w, _ = wrench_at(ctrl, make_reference(sc.reference).state(t), t)
        np.testing.assert_allclose(w[:3], sys.payload_mass * sys.gravity * E3, atol=1e-12)
        np.testing.assert_allclose(w[3:], 0.0, atol=1e-12)


def test_moving_reference_gives_the_feed_forward():
    sc = load_scenario("paper-circle")
    sys = sc.system
    ctrl = GeometricPayloadController(sc.system, sc.controller, sc.reference)
    ref = make_reference(sc.reference)
    for t in (0.0, 2.5, 11.0):
        s = ref.evaluate(t)
        w, _ = wrench_at(ctrl, s.state(), t)
        np.testing.assert_allclose(w[:3], sys.payload_mass * (s.acceleration + sys.gravity * E3), atol=1e-12)
        np.testing.assert_allclose(w[3:], 0.0, atol=1e-12)
        assert np.linalg.norm(s.acceleration) > 0.1  # the feed-forward is really there


def test_errors_push_back():
    sc = load_scenario("hover")
    sys, c = sc.system, sc.controller
    ctrl = GeometricPayloadController(sc.system, sc.controller, sc.reference)
    x_ref = make_reference(sc.reference).state(0.0)
    w0, _ = wrench_at(ctrl, x_ref)
    mL, J = sys.payload_mass, sys.payload_inertia
    for k in range(3):
        # Position and velocity errors: the force change opposes them, with the set gains.
        x = x_ref.copy()
        x[k] += 0.1
        dF = wrench_at(ctrl, x)[0][:3] - w0[:3]
        np.testing.assert_allclose(dF, -mL * c.kp * 0.1 * np.eye(3)[k], atol=1e-12)
        x = x_ref.copy()
        x[7 + k] += 0.1
        dF = wrench_at(ctrl, x)[0][:3] - w0[:3]
        np.testing.assert_allclose(dF, -mL * c.kd * 0.1 * np.eye(3)[k], atol=1e-12)
        # Attitude error: a small rotation about axis k gets a restoring moment about k.
        x = x_ref.copy()
        x[3:7] = quat_from_axis_angle(0.05 * np.eye(3)[k])
        M = wrench_at(ctrl, x)[0][3:]
        e_R = so3_error(quat_to_rot(x[3:7]), np.eye(3))
        assert e_R[k] > 0.0 and M[k] < 0.0
        np.testing.assert_allclose(M, -c.kr * J @ e_R, atol=1e-12)
        # Body rate: damped, plus the gyroscopic term Ω × J Ω (zero about a principal axis).
        x = x_ref.copy()
        x[10 + k] = 0.2
        M = wrench_at(ctrl, x)[0][3:]
        np.testing.assert_allclose(M, -c.kw * J @ x[10:13], atol=1e-12)


def test_closed_loop_with_the_wrench_plant_converges():
    """Ideal wrench-driven payload: a 0.3 m offset and a 0.2 rad tilt decay to the reference."""
    sc = load_scenario("hover")
    b = DiagramBuilder()
    plant = b.AddSystem(PayloadWrenchPlant(sc.system))
    ctrl = b.AddSystem(GeometricPayloadController(sc.system, sc.controller, sc.reference))
    b.Connect(plant.GetOutputPort("payload_state"), ctrl.GetInputPort("payload_state"))
    b.Connect(ctrl.GetOutputPort("wrench"), plant.GetInputPort("wrench"))
    log = LogVectorOutput(plant.GetOutputPort("payload_state"), b, 0.05)
    sim = Simulator(b.Build())
    x0 = make_reference(sc.reference).state(0.0)
    x0[:3] += [0.3, -0.2, 0.1]
    x0[3:7] = quat_from_axis_angle(np.array([0.2, -0.1, 0.1]))
    plant.GetMyMutableContextFromRoot(sim.get_mutable_context()).SetContinuousState(x0)
    sim.AdvanceTo(6.0)
    X = log.FindLog(sim.get_context()).data().T
    ref = make_reference(sc.reference).state(0.0)
    pos_err = np.linalg.norm(X[:, :3] - ref[:3], axis=1)
    att_err = np.array([np.linalg.norm(so3_error(quat_to_rot(q), np.eye(3))) for q in X[:, 3:7]])
    assert pos_err[-1] < 1e-3 * pos_err[0] and att_err[-1] < 1e-3 * att_err[0]


def test_integral_state_and_term():
    sc = load_scenario("hover")
    sc = sc.replace(controller=dataclasses.replace(sc.controller, ki=4.0))
    ctrl = GeometricPayloadController(sc.system, sc.controller, sc.reference)
    ctx = ctrl.CreateDefaultContext()
    assert ctx.num_continuous_states() == 3
    x = make_reference(sc.reference).state(0.0)
    x[0] += 0.1
    ctrl.GetInputPort("payload_state").FixValue(ctx, x)
    np.testing.assert_allclose(ctrl.EvalTimeDerivatives(ctx).CopyToVector(), [0.1, 0.0, 0.0], atol=1e-12)
    ctx.SetContinuousState([0.05, 0.0, 0.0])
    w = ctrl.GetOutputPort("wrench").Eval(ctx)
    mL, c = sc.system.payload_mass, sc.controller
    assert w[0] == pytest.approx(-mL * (c.kp * 0.1 + c.ki * 0.05), rel=1e-12)
