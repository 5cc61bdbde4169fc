"""The NMPC's optional cable-lag model (``[nmpc] cable_lag_wn > 0``, nmpc.CableLag).

References are independent of the code under test: the lag ODE
``f = ω² / ((s² + 2ζωs + ω²)(τs + 1)) u`` and the payload's translation are
integrated here with scipy's ``solve_ivp``; the force the plant's cables
actually apply comes from the logged tensions and cable directions.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from drake_etnmpc.nmpc import CableLag, PayloadNmpc, wrench_reference
from drake_etnmpc.config.params import ScenarioError
from drake_etnmpc.config.loading import scenario_from_dict

def _ode(wn, zeta, tau, m, u):
    """Right-hand side of one axis' (p, v, f, f', g) under the constant command u."""

    def rhs(_t, s):
        p, v, f, fd, g = s
        drive = g if tau > 0 else u
        return [v, f / m, fd, wn * wn * (drive - f) - 2 * zeta * wn * fd, (u - g) / tau if tau > 0 else 0.0]

    return rhs


@pytest.mark.parametrize("tau", [0.0, 0.067])
def test_lag_step_matches_an_ode_integration(tau):
    lag = CableLag(9.8, 0.785, 0.232, tau)
    rng = np.random.default_rng(3)
    Phi, Gam = lag.matrices(0.1)
    for _ in range(5):
        s0 = rng.normal(size=2 + lag.n)
        u = rng.normal()
        full = np.concatenate([s0, [0.0] if lag.n == 2 else []])
        sol = solve_ivp(_ode(9.8, 0.785, tau, 0.232, u), (0.0, 0.1), full, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Phi @ s0 + Gam * u, sol.y[: 2 + lag.n, -1], rtol=1e-9, atol=1e-11)


def test_rest_state_is_a_fixed_point_with_unit_gain():
    lag = CableLag(9.8, 0.785, 0.232, 0.067)
    u = np.array([0.03, -0.02])
    y = lag.steady(u)
    np.testing.assert_allclose(lag.propagate(y, u, 0.1), y, atol=1e-15)
    # From rest at 0, a held command is reached (unit DC gain) after a few group delays.
    z = lag.steady(np.zeros(2))
    for _ in range(40):
        z = lag.propagate(z, u, 0.1)
    np.testing.assert_allclose(z[:2], u, rtol=1e-6)
    assert lag.group_delay == pytest.approx(2 * 0.785 / 9.8 + 0.067)


@pytest.mark.parametrize("solver", ["osqp", "snopt"])
def test_plan_obeys_the_lag_model_from_the_given_lag_state(lag_circle, solver):
    nmpc = PayloadNmpc(lag_circle, solver=solver, horizon=10)
    x0 = nmpc.reference.state(0.0)
    x0[0:2] += [0.02, -0.01]
    y0 = np.array([0.01, -0.02, 0.1, 0.05, 0.02, 0.01])  # [f, f', g] per axis, state-major
    plan = nmpc.solve(0.0, x0, converge=True, lag_state=y0)
    assert plan.success, plan.status
    m, dt = lag_circle.system.payload_mass, nmpc.dt
    for a in range(2):  # independent integration of each horizontal axis, command held per stage
        s = np.array([x0[a], x0[7 + a], y0[a], y0[2 + a], y0[4 + a]])
        for k in range(plan.horizon):
            s = solve_ivp(_ode(9.8, 0.785, 0.067, m, plan.inputs[k, a]), (0.0, dt), s,
                          rtol=1e-12, atol=1e-12).y[:, -1]
            assert s[0] == pytest.approx(plan.states[k + 1, a], abs=1e-9)
            assert s[1] == pytest.approx(plan.states[k + 1, 7 + a], abs=1e-9)
    # The lag state matters: from rest the first stages' velocities differ.
    rest = PayloadNmpc(lag_circle, solver=solver, horizon=10).solve(0.0, x0, converge=True)
    assert np.abs(rest.states[1:4, 7:9] - plan.states[1:4, 7:9]).max() > 1e-3


def test_reference_command_leads_the_reference_force_by_the_group_delay(lag_circle):
    nmpc = PayloadNmpc(lag_circle, solver="osqp", horizon=5)
    _, Uref = nmpc.references(2.0, 5)
    ts = 2.0 + nmpc.dt * np.arange(5)
    lead = wrench_reference(lag_circle.system, nmpc.reference.evaluate_many(ts + nmpc.cable_lag.group_delay))
    now = wrench_reference(lag_circle.system, nmpc.reference.evaluate_many(ts))
    np.testing.assert_allclose(Uref[:, :2], lead[:, :2], atol=1e-12)
    np.testing.assert_allclose(Uref[:, 2:], now[:, 2:], atol=1e-12)


def test_bad_lag_inputs_are_named(lag_circle, cable_lag_nmpc):
    with pytest.raises(ScenarioError, match="cable_lag_wn.*input_delay"):
        scenario_from_dict({"nmpc": {"cable_lag_wn": 9.8, "input_delay": 0.2}})
    with pytest.raises(ScenarioError, match="cable_lag_zeta"):
        scenario_from_dict({"nmpc": {**cable_lag_nmpc, "cable_lag_zeta": 0.0}})
    nmpc = PayloadNmpc(lag_circle, solver="osqp", horizon=5)
    with pytest.raises(ValueError, match="lag_state: 4 values, 6"):
        nmpc.solve(0.0, nmpc.reference.state(0.0), lag_state=np.zeros(4))
