"""The controllers' models against the equations, with the scenario's physical parameters
(issue #17: a 1 % error in any of them must fail a test).

The NMPC's prediction model (nmpc/model.py) against Newton–Euler integrated here with RK4 (the
model's documented step), its stage rows (tensions, quadrotor separations) against the
minimum-norm cable forces and quadrotor positions computed here, a converged solve at hover
against the equilibrium (the plan holds the payload with its weight), and the geometric payload
controller's wrench against its law (DESIGN.md 3.2) off the reference with the payload spinning.
Tolerances are rounding or the converged solver's (1e-6 relative); a 1 % parameter error moves
every checked number by 1e-3 relative or more.
"""
from __future__ import annotations

import numpy as np
import pytest

from drake_etnmpc.config.loading import load_scenario
from drake_etnmpc.control.payload_controller import GeometricPayloadController
from drake_etnmpc.control.reference import make_reference
from drake_etnmpc.core.rotations import cross, hat, quat_from_axis_angle, quat_multiply, quat_to_rot
from drake_etnmpc.nmpc import PayloadNmpc
from drake_etnmpc.nmpc.et_nmpc import EtNmpcParams
from drake_etnmpc.nmpc.model import PayloadModel

E3 = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("paper-circle")


def _states_and_inputs(n_lambda, K=5, seed=3):
    rng = np.random.default_rng(seed)
    X = np.zeros((K, 13))
    X[:, :3] = rng.normal(0.0, 0.5, (K, 3))
    X[:, 3:7] = [quat_from_axis_angle(a) for a in rng.normal(0.0, 0.3, (K, 3))]
    X[:, 7:10] = rng.normal(0.0, 0.4, (K, 3))
    X[:, 10:13] = rng.normal(0.0, 1.0, (K, 3))
    U = np.zeros((K, 6 + n_lambda))
    U[:, :3] = [0.0, 0.0, 2.3] + rng.normal(0.0, 0.3, (K, 3))
    U[:, 3:6] = rng.normal(0.0, 0.02, (K, 3))
    return X, U


def _newton_euler(sys, x, F, M):
    """``ẋ`` of the payload (13) under the world force F and body moment M (gravity included)."""
    q, v, W = x[3:7], x[7:10], x[10:13]
    J = sys.payload_inertia
    q_dot = 0.5 * quat_multiply(q, np.r_[0.0, W])
    W_dot = np.linalg.solve(J, M - cross(W, J @ W))
    return np.concatenate([v, q_dot, F / sys.payload_mass - sys.gravity * E3, W_dot])


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
def test_prediction_step_is_rk4_of_newton_euler(scenario, compiled):
    sys = scenario.system
    model = PayloadModel(sys, scenario.nmpc, compiled=compiled)
    X, U = _states_and_inputs(model.n_lambda)
    h = model.dt
    got = model.step(X, U)
    for x, u, xn in zip(X, U, got):
        F, M = u[:3], u[3:6]
        k1 = _newton_euler(sys, x, F, M)
        k2 = _newton_euler(sys, x + 0.5 * h * k1, F, M)
        k3 = _newton_euler(sys, x + 0.5 * h * k2, F, M)
        k4 = _newton_euler(sys, x + h * k3, F, M)
        want = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        np.testing.assert_allclose(xn, want, rtol=1e-10, atol=1e-12)
        # The parts a parameter moves are well above the tolerance: gravity, F/m, J⁻¹(M − Ω × JΩ).
        assert abs(want[9] - x[9]) > 0.01 and np.linalg.norm(want[10:13] - x[10:13]) > 0.01


def test_stage_rows_are_the_minimum_norm_tensions_and_quadrotor_separations(scenario):
    """With λ = 0 the cable forces are the minimum-norm solution of ``Σ m_i = RᵀF``,
    ``Σ r_i × m_i = M``; quadrotor i sits at ``r_i + l_i m_i/|m_i|`` in the payload frame."""
    sys = scenario.system
    model = PayloadModel(sys, scenario.nmpc)
    X, U = _states_and_inputs(model.n_lambda, seed=5)
    g = model.stage(X[:, :3], X[:, 3:7], U, jac=False)
    n = sys.n_quads
    P = np.vstack([np.tile(np.eye(3), n), np.hstack([hat(r) for r in sys.attachments])])
    for x, u, row in zip(X, U, g):
        w = np.r_[quat_to_rot(x[3:7]).T @ u[:3], u[3:6]]
        m = np.linalg.lstsq(P, w, rcond=None)[0].reshape(n, 3)
        np.testing.assert_allclose(row[:n], np.linalg.norm(m, axis=1), rtol=1e-10)
        b = sys.attachments + sys.cable_lengths[:, None] * m / np.linalg.norm(m, axis=1)[:, None]
        sep = [np.linalg.norm(b[i] - b[j]) for i in range(n) for j in range(i + 1, n)]
        np.testing.assert_allclose(row[n:n + len(sep)], sep, rtol=1e-10)


def test_converged_hover_plan_holds_the_weight():
    """At rest on the hover reference the optimal plan is the equilibrium: ``F = m_L g e3``,
    ``M = 0`` at every stage and the payload stays where it is (converged SQP, OSQP)."""
    sc = load_scenario("hover")
    sys = sc.system
    x0 = np.zeros(13)
    x0[:3] = make_reference(sc.reference).evaluate(0.0).position
    x0[3] = 1.0
    plan = PayloadNmpc(sc, solver="osqp", horizon=8).solve(0.0, x0, converge=True)
    assert plan.success, plan.status
    weight = sys.payload_mass * sys.gravity
    np.testing.assert_allclose(plan.inputs[:, :3], np.tile(weight * E3, (plan.horizon, 1)), rtol=0,
                               atol=1e-6 * weight)
    np.testing.assert_allclose(plan.inputs[:, 3:6], 0.0, atol=1e-7)
    np.testing.assert_allclose(plan.states[:, :3] - x0[:3], 0.0, atol=1e-6)
    np.testing.assert_array_equal(EtNmpcParams.from_scenario(sc).hover_wrench, [0.0, 0.0, weight, 0.0, 0.0, 0.0])


def test_geometric_wrench_is_its_law_off_the_reference(scenario):
    """``F = m_L(a_d + g e3 − k_p e_x − k_d e_v)``, ``M = J_L(−k_r e_R − k_w e_Ω − Ω × Ω_d +
    RᵀR_d Ω̇_d) + Ω × J_L Ω`` (DESIGN.md 3.2) with position, velocity, attitude and rate errors."""
    sys, c = scenario.system, scenario.controller
    ctrl = GeometricPayloadController(sys, c, scenario.reference)
    ref = make_reference(scenario.reference)
    J = sys.payload_inertia
    for t in (1.3, 7.9):
        s = ref.evaluate(t)
        x = np.concatenate([s.position + [0.05, -0.03, 0.02], quat_multiply(s.quaternion, quat_from_axis_angle(
            np.array([0.04, -0.06, 0.1]))), s.velocity + [0.1, 0.05, -0.08], [0.6, -0.4, 0.9]])
        R, Rd = quat_to_rot(x[3:7]), quat_to_rot(s.quaternion)
        E = Rd.T @ R - R.T @ Rd
        e_R = 0.5 * np.array([E[2, 1], E[0, 2], E[1, 0]])
        W = x[10:13]
        W_d = R.T @ Rd @ s.omega
        F = sys.payload_mass * (s.acceleration + sys.gravity * E3 - c.kp * (x[:3] - s.position)
                                - c.kd * (x[7:10] - s.velocity))
        M = J @ (-c.kr * e_R - c.kw * (W - W_d) - cross(W, W_d) + R.T @ Rd @ s.alpha) + cross(W, J @ W)
        np.testing.assert_allclose(ctrl.wrench(t, x), np.r_[F, M], rtol=1e-10, atol=1e-13)
        assert np.linalg.norm(cross(W, J @ W)) > 1e-3 * np.linalg.norm(M)
