"""Tests of drake_etnmpc.nmpc.payload_nmpc (PayloadNmpc, Plan) and drake_etnmpc.analysis.bench:
single solves and their plans. Constraint checks are independent of the NMPC's own code
(tests/nmpc_checks.py). The closed loops on the payload-only plant are in
tests/integration/test_payload_nmpc.py.
"""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from drake_etnmpc.analysis.bench import nmpc_benchmark
from drake_etnmpc.nmpc import Plan, PayloadNmpc
from drake_etnmpc.core.rotations import quat_error_vector, quat_from_axis_angle
from drake_etnmpc.config.loading import load_scenario, scenario_from_dict
from drake_etnmpc.config.params import CommParams
from tests.nmpc_checks import plan_violations, quad_positions

SOLVERS = ["snopt", "ipopt", "osqp"]


# --------------------------------------------------------------------------- unit tests


def test_plan_hold_and_interpolation():
    q1 = quat_from_axis_angle(np.array([0.0, 0.0, 0.4]))
    states = np.zeros((3, 13))
    states[:, 3] = 1.0
    states[2, 3:7] = q1
    states[:, 0] = [0.0, 1.0, 3.0]
    inputs = np.arange(2 * 12, dtype=float).reshape(2, 12)
    plan = Plan(t0=1.0, dt=0.5, states=states, inputs=inputs, horizon=2, cost=0.0, success=True,
                status="", iterations=1, solve_time_s=0.0, solver="snopt")
    np.testing.assert_array_equal(plan.input_at(0.0), inputs[0])  # clamped before t0
    np.testing.assert_array_equal(plan.input_at(1.49), inputs[0])
    np.testing.assert_array_equal(plan.input_at(1.5), inputs[1])
    np.testing.assert_array_equal(plan.input_at(9.0), inputs[1])  # clamped after the horizon
    x = plan.state_at(1.25)
    assert x[0] == pytest.approx(0.5)
    x = plan.state_at(1.75)
    assert x[0] == pytest.approx(2.0)
    assert np.linalg.norm(x[3:7]) == pytest.approx(1.0)
    np.testing.assert_allclose(plan.state_at(5.0), states[2])


def test_model_jacobians_match_finite_differences(obstacle):
    nmpc = PayloadNmpc(obstacle, solver="osqp", horizon=3)
    model = nmpc.model
    rng = np.random.default_rng(1)
    K = 4
    S = np.concatenate([quat_from_axis_angle(rng.normal(scale=0.3, size=(K, 3))), rng.normal(size=(K, 3))], 1)
    M = rng.normal(scale=0.05, size=(K, 3))
    _, G = model.rot_step(S, M)
    SM = np.concatenate([S, M], 1)
    eps = 1e-6
    for j in range(10):
        e = np.zeros(10)
        e[j] = eps
        a, b = SM + e, SM - e
        fd = (model.rot_step(a[:, :7], a[:, 7:], jac=False) - model.rot_step(b[:, :7], b[:, 7:], jac=False)) / (2 * eps)
        np.testing.assert_allclose(G[:, :, j], fd, atol=1e-7)
    Z = np.concatenate([rng.normal(size=(K, 3)), S[:, :4] * 1.001,
                        rng.normal(size=(K, 3)) + [0.0, 0.0, 2.3], rng.normal(scale=0.1, size=(K, 3)),
                        rng.normal(scale=0.3, size=(K, nmpc.n_lambda))], 1)
    _, J = model.stage(Z[:, :3], Z[:, 3:7], Z[:, 7:])
    for j in range(Z.shape[1]):
        e = np.zeros(Z.shape[1])
        e[j] = eps
        a, b = Z + e, Z - e
        fd = (model.stage(a[:, :3], a[:, 3:7], a[:, 7:], jac=False)
              - model.stage(b[:, :3], b[:, 3:7], b[:, 7:], jac=False)) / (2 * eps)
        np.testing.assert_allclose(J[:, :, j], fd, atol=1e-6)


def test_reference_admissible_matches_an_independent_check(circle, obstacle):
    """``reference_admissible(t)``: the reference over the next horizon (reference wrench,
    λ = 0) satisfies the tension, separation and clearance bounds, computed here with the
    test's own allocation and quadrotor positions (``plan_violations``)."""
    from types import SimpleNamespace

    seen = set()
    d = obstacle.to_dict()
    sphere = scenario_from_dict({**d, "name": "sphere", "obstacles": [
        {**d["obstacles"][0], "kind": "sphere", "center": [0.0, 1.0, 1.73], "radius": 0.15}]})
    for scen in (circle, obstacle, sphere):
        nmpc = PayloadNmpc(scen, solver="osqp")
        H = nmpc.max_horizon
        for t in np.arange(0.0, 8.0, 0.1):
            Xref, Uref = nmpc.references(t, H)
            U = np.concatenate([Uref, np.zeros((H, nmpc.n_lambda))], axis=1)
            v = plan_violations(scen, SimpleNamespace(states=Xref, inputs=U, horizon=H, dt=nmpc.dt), Xref[0])
            worst = max(v["tension"], v["separation"], v["obstacle"])
            if 0.0 < worst < 1e-6:
                continue  # on the boundary: rounding decides
            assert nmpc.reference_admissible(t) == (worst == 0.0), (scen.name, t, v)
            seen.add((scen.name, worst == 0.0))
    # paper-circle is admissible throughout; the obstacle's reference runs through the cylinder,
    # so its look-ahead is not admissible for a while, and is again once the team is past it.
    # (The sphere, centred at the quadrotors' height above the circle, is met by them only.)
    assert seen == {("paper-circle", True), ("obstacle", True), ("obstacle", False), ("sphere", True),
                    ("sphere", False)}
    nmpc = PayloadNmpc(obstacle, solver="osqp")
    assert nmpc.reference_admissible(0.0) and not nmpc.reference_admissible(3.75)
    assert nmpc.reference_admissible(7.0)
    # a shorter look-ahead sees the cylinder later
    assert not nmpc.reference_admissible(1.0) and nmpc.reference_admissible(1.0, horizon=5)


# --------------------------------------------------------------------------- single problems


def _tight_circle():
    """paper-circle with t_max = 0.75 N so that tension bounds are active."""
    return scenario_from_dict({"name": "tight", "nmpc": {"tension_max": 0.75}})


def _offset_state(scenario, t=0.0):
    ref = PayloadNmpc(scenario, solver="osqp", horizon=1).reference
    x0 = ref.state(t)
    x0[0:3] += [0.25, -0.15, 0.1]
    x0[3:7] = quat_from_axis_angle(np.array([0.1, -0.05, 0.2]))
    x0[7:10] = 0.0
    x0[10:13] = [0.2, 0.0, -0.1]
    return x0


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("case", ["tight-circle", "obstacle"])
def test_solution_satisfies_its_constraints(circle, obstacle, solver, case):
    if case == "tight-circle":
        scenario, t, x0 = _tight_circle(), 0.0, _offset_state(_tight_circle())
    else:  # 0.31 m before the cylinder, moving towards it
        scenario, t = obstacle, 3.0
        x0 = PayloadNmpc(obstacle, solver="osqp", horizon=1).reference.state(t)
    nmpc = PayloadNmpc(scenario, solver=solver, horizon=10)
    plan = nmpc.solve(t, x0, converge=True)
    assert plan.success, plan.status
    assert plan.states.shape == (11, 13) and plan.inputs.shape == (10, 12) and plan.horizon == 10
    v = plan_violations(scenario, plan, x0)
    assert v["initial_state"] < 1e-9
    assert v["dynamics"] < 1e-6, v
    assert v["allocation"] < 1e-9, v
    assert v["tension"] < 1e-4 and v["separation"] < 1e-4 and v["obstacle"] < 1e-4, v
    assert np.isfinite(plan.cost) and plan.solve_time_s > 0 and plan.iterations >= 1
    if case == "tight-circle":  # the comparison below is about an active tension bound
        mats = nmpc.model.mats
        t_max = max(np.linalg.norm(quad_positions(scenario.system, mats, x, u)[0], axis=1).max()
                    for x, u in zip(plan.states, plan.inputs))
        assert t_max == pytest.approx(0.75, abs=1e-3)


def stated_cost(scenario, plan, ref):
    """The objective of DESIGN.md 3.1 evaluated on a plan (attitude error: quaternion vector part)."""
    p, s = scenario.nmpc, scenario.system
    r = ref.evaluate_many(plan.t0 + plan.dt * np.arange(plan.horizon + 1))
    F_ref = s.payload_mass * (r.acceleration + [0.0, 0.0, s.gravity])
    M_ref = r.alpha @ s.payload_inertia.T + np.cross(r.omega, r.omega @ s.payload_inertia.T)
    X = plan.states

    def state_cost(k):
        e_q = quat_error_vector(X[k, 3:7], r.quaternion[k])
        return (p.q_position * np.sum((X[k, :3] - r.position[k]) ** 2) + p.q_attitude * e_q @ e_q
                + p.q_velocity * np.sum((X[k, 7:10] - r.velocity[k]) ** 2)
                + p.q_angular_velocity * np.sum((X[k, 10:13] - r.omega[k]) ** 2))

    total = p.terminal_scale * state_cost(plan.horizon)
    w_rate = np.r_[np.full(3, p.r_force_rate), np.full(3, p.r_moment_rate), np.full(plan.inputs.shape[1] - 6,
                                                                                   p.r_lambda_rate)]
    for k in range(plan.horizon):
        u = plan.inputs[k]
        u_before = plan.u_prev if k == 0 else plan.inputs[k - 1]
        total += state_cost(k) + p.r_force * np.sum((u[:3] - F_ref[k]) ** 2) \
            + p.r_moment * np.sum((u[3:6] - M_ref[k]) ** 2) + p.r_lambda * np.sum(u[6:] ** 2) \
            + np.sum(w_rate * (u - u_before) ** 2)
    return float(total)


def test_plan_cost_is_the_stated_objective(circle):
    nmpc = PayloadNmpc(circle, solver="osqp", horizon=8)
    plan = nmpc.solve(0.3, _offset_state(circle, 0.3), converge=True)
    assert plan.success, plan.status
    assert plan.cost == pytest.approx(stated_cost(circle, plan, nmpc.reference), rel=1e-9)


@pytest.mark.parametrize("solver", SOLVERS)
def test_plan_cost_with_input_rate_is_the_stated_objective(solver):
    """The rate term |U_k - U_(k-1)|², U_(-1) = u_prev (the input applied before the solve)."""
    scenario = scenario_from_dict({"nmpc": {"r_force_rate": 3.0, "r_moment_rate": 400.0, "r_lambda_rate": 1.0}})
    nmpc = PayloadNmpc(scenario, solver=solver, horizon=8)
    u_prev = np.r_[0.3, -0.2, 2.0, 0.01, -0.02, 0.005, np.linspace(-0.1, 0.1, nmpc.n_lambda)]
    plan = nmpc.solve(0.3, _offset_state(scenario, 0.3), converge=True, u_prev=u_prev)
    assert plan.success, plan.status
    np.testing.assert_array_equal(plan.u_prev, u_prev)
    assert plan.cost == pytest.approx(stated_cost(scenario, plan, nmpc.reference), rel=1e-9)
    # The rate term pulls U_0 towards u_prev: without it the first force is further away.
    free = PayloadNmpc(load_scenario("paper-circle"), solver=solver, horizon=8).solve(
        0.3, _offset_state(scenario, 0.3), converge=True)
    assert np.linalg.norm(plan.inputs[0, :3] - u_prev[:3]) < np.linalg.norm(free.inputs[0, :3] - u_prev[:3])


@pytest.mark.parametrize("solver", SOLVERS)
def test_committed_stages_are_fixed_and_predicted(circle, solver):
    """u_committed fixes the delayed channels of the first floor(L/dt) stages; the plan's states follow
    from x0 under them (an independent RK4), the other channels stay free."""
    nmpc = PayloadNmpc(circle, solver=solver, horizon=10)
    d = nmpc.committed_stages
    assert d == int(circle.nmpc.input_delay // circle.nmpc.dt) >= 1
    mask = nmpc.delayed_channels
    assert list(np.flatnonzero(~mask)) == [2, 3, 4]  # F_z, M_x, M_y are realised at once
    x0 = _offset_state(circle)
    mg = circle.system.payload_mass * circle.system.gravity
    committed = np.zeros((d, nmpc.n_inputs))
    committed[:, 0] = 0.05 * (1 + np.arange(d))  # already sent sideways
    committed[:, 2] = 123.0  # not a delayed channel: must be ignored
    committed[:, 5] = 1e-3
    committed[:, 6:] = 0.02
    plan = nmpc.solve(0.0, x0, converge=True, u_committed=committed)
    assert plan.success, plan.status
    np.testing.assert_allclose(plan.inputs[:d][:, mask], committed[:, mask], atol=1e-5)
    assert np.all(np.abs(plan.inputs[:d, 2] - mg) < 0.5 * mg)  # F_z free, far from 123 N
    v = plan_violations(circle, plan, x0)
    assert v["initial_state"] < 1e-9 and v["dynamics"] < 1e-6 and v["tension"] < 1e-4, v
    # Different committed inputs give a different prediction of the first stages.
    other = PayloadNmpc(circle, solver=solver, horizon=10).solve(0.0, x0, converge=True)
    assert np.abs(other.states[d, 7:9] - plan.states[d, 7:9]).max() > 1e-3


@pytest.mark.parametrize("solver", SOLVERS)
def test_under_a_modelled_comm_delay_the_stages_before_the_plan_arrives_are_fixed_in_every_channel(circle, solver):
    """Robust, [comm] delay 0.2 s: the plan reaches the team 2 stages late, so every channel of
    U_0, U_1 is what the team applies then; the delayed channels are fixed over floor((L + 0.2) /
    dt) = 4 stages, F_z, M_x, M_y of U_2, U_3 stay free. The states follow from x0 under them."""
    scen = circle.replace(comm=CommParams(delay=0.2), nmpc=dataclasses.replace(circle.nmpc, robust=True))
    nmpc = PayloadNmpc(scen, solver=solver, horizon=10)
    assert (nmpc.arrival_stages, nmpc.committed_stages) == (2, 4)
    assert PayloadNmpc(circle.replace(comm=CommParams(delay=0.2)), solver=solver, horizon=10).arrival_stages == 0
    x0 = _offset_state(scen)
    mg = scen.system.payload_mass * scen.system.gravity
    committed = np.zeros((4, nmpc.n_inputs))
    committed[:, 0] = 0.05 * (1 + np.arange(4))
    committed[:, 2] = [1.02 * mg, 0.98 * mg, 123.0, 123.0]  # F_z: fixed at stages 0 and 1 only
    committed[:, 3] = [2e-3, -1e-3, 5.0, 5.0]
    committed[:, 6:] = 0.02
    plan = nmpc.solve(0.0, x0, converge=True, u_committed=committed)
    assert plan.success, plan.status
    np.testing.assert_allclose(plan.inputs[:2], committed[:2], atol=1e-5)
    mask = nmpc.delayed_channels
    np.testing.assert_allclose(plan.inputs[2:4][:, mask], committed[2:4][:, mask], atol=1e-5)
    assert np.all(np.abs(plan.inputs[2:4, 2] - mg) < 0.5 * mg) and np.all(np.abs(plan.inputs[2:4, 3]) < 1.0)
    v = plan_violations(scen, plan, x0)
    assert v["initial_state"] < 1e-9 and v["dynamics"] < 1e-6 and v["tension"] < 1e-4, v


@pytest.mark.parametrize("solver", SOLVERS)
def test_committed_stages_are_exempt_from_clearances_they_cannot_change(obstacle, solver, monkeypatch):
    """2 mm outside the cylinder's margin, drifting in at 5 cm/s, with no sideways force in flight:
    X_1 and X_2 are decided and violate the margin. Imposing it there made the problem infeasible
    (checked below with the exemption switched off); the plan keeps the margin from X_3 on."""
    o = obstacle.obstacles[0]
    rho = o.radius + max(o.margin, obstacle.nmpc.obstacle_margin)

    def setup():
        nmpc = PayloadNmpc(obstacle, solver=solver, horizon=10)
        x0 = nmpc.reference.state(0.0)
        c = np.array([o.center[0], o.center[1]])
        x0[:2] = c + [rho + 0.002, 0.0]
        x0[7:10] = [-0.05, 0.0, 0.0]
        committed = np.zeros((nmpc.committed_stages, nmpc.n_inputs))
        committed[:, 2] = obstacle.system.payload_mass * obstacle.system.gravity
        return nmpc, x0, c, committed

    nmpc, x0, c, committed = setup()
    d = nmpc.committed_stages
    plan = nmpc.solve(0.0, x0, converge=True, u_committed=committed)
    assert plan.success, plan.status
    clr = np.linalg.norm(plan.states[:, :2] - c, axis=1)
    assert np.all(clr[1:d + 1] < rho)  # decided by the inputs in flight
    assert clr[d + 1:].min() >= rho - 1e-4
    v = plan_violations(obstacle, plan, x0)
    assert v["dynamics"] < 1e-6 and v["tension"] < 1e-4, v
    # Without the exemption the same problem is infeasible.
    nmpc, x0, c, committed = setup()
    monkeypatch.setattr(type(nmpc.program(10)), "set_relaxed", lambda self, d: None)
    assert not nmpc.solve(0.0, x0, converge=True, u_committed=committed).success


def test_globalised_sqp_does_not_stall_on_a_forced_cold_start():
    """Regression (closed-loop capture, ET-NMPC forced solve at 5.5 s, previous plan used up):
    a cold start whose committed inputs disagree with the reference rolled out. With the linear
    constraints outside the ℓ1 merit the line search stalled at α ≈ 6e-5 for 200 QPs (2.6 s) and
    the solve failed; it converges in a couple of QPs."""
    scenario = scenario_from_dict({"nmpc": {"r_force": 25.0, "q_velocity": 10.0, "r_moment": 1000.0,
                                            "input_delay": 0.2}})
    nmpc = PayloadNmpc(scenario, solver="osqp")
    x0 = np.array([-0.670508, 0.742609, 0.4999636, 0.9999985, 7.1311e-4, -1.57495e-3, -2.8767e-5,
                   -0.310060, -0.280551, -4.6457e-5, 1.44518e-3, 1.5470e-4, -1.2062e-5])
    committed = np.zeros((2, 12))
    committed[:, 0], committed[:, 1], committed[:, 5] = 0.0251847, -0.0313616, -8.509e-7
    committed[:, 6:] = [-1.51985e-5, 1.84684e-5, -2.53748e-5, 1.04982e-5, -1.5565e-6, 4.0292e-6]
    plan = nmpc.solve(5.5, x0, 6, u_committed=committed)
    assert plan.success, plan.status
    assert plan.iterations <= 10, plan.status
    v = plan_violations(scenario, plan, x0)
    assert v["dynamics"] < 1e-6 and v["tension"] < 1e-4, v


def test_solvers_reach_the_same_optimal_cost():
    scenario = _tight_circle()
    x0 = _offset_state(scenario)
    costs = {s: PayloadNmpc(scenario, solver=s, horizon=10).solve(0.0, x0, converge=True) for s in SOLVERS}
    assert all(p.success for p in costs.values()), {s: p.status for s, p in costs.items()}
    c = {s: p.cost for s, p in costs.items()}
    assert c["snopt"] > 1.0  # a nontrivial problem
    assert abs(c["ipopt"] - c["snopt"]) <= 0.01 * c["snopt"], c
    assert abs(c["osqp"] - c["snopt"]) <= 0.01 * c["snopt"], c


def test_snopt_with_lifted_input_rates_reaches_ipopts_optimum():
    """SNOPT's program writes the input-rate term with auxiliary variables D_k = U_k − U_(k−1)
    (transcription.ProgramBase, lifted_rates); IPOPT's keeps it on [U_(k−1), U_k]. Both are the
    same problem: the same optimal cost and the same inputs, with every rate weight on and the
    tension bounds active."""
    scenario = scenario_from_dict({"name": "tight-rates", "nmpc": {
        "tension_max": 0.75, "r_force_rate": 3.0, "r_moment_rate": 400.0, "r_lambda_rate": 3000.0}})
    x0 = _offset_state(scenario)
    u_prev = np.r_[0.3, -0.2, 2.0, 0.01, -0.02, 0.005, np.zeros(PayloadNmpc(scenario, solver="osqp").n_lambda)]
    plans = {s: PayloadNmpc(scenario, solver=s, horizon=10).solve(0.0, x0, converge=True, u_prev=u_prev)
             for s in ("snopt", "ipopt")}
    assert all(p.success for p in plans.values()), {s: p.status for s, p in plans.items()}
    c = {s: p.cost for s, p in plans.items()}
    assert c["snopt"] > 1.0
    # Measured: costs 6.5e-10 apart (relative), inputs 8.6e-7; the auxiliary variables' scale
    # doubled in their equality (the rate term weighted 1/4) gives 1.5e-4 and 0.01.
    assert c["snopt"] == pytest.approx(c["ipopt"], rel=1e-7), c
    np.testing.assert_allclose(plans["snopt"].inputs, plans["ipopt"].inputs, atol=1e-5)


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_problem_reports_failure_without_raising(solver):
    """t_max below the hover share and a wrench bound that forbids letting the payload sink.

    (Without the lower bound on F_z the problem is feasible: the plan lets the
    payload sink, which is what a weak team would have to do.)
    """
    base = load_scenario("paper-circle")
    share = base.system.hover_tensions().max()
    scenario = scenario_from_dict({"nmpc": {"tension_max": 0.8 * share}})
    mg = base.system.payload_mass * base.system.gravity
    lo = np.array([-np.inf, -np.inf, mg, -np.inf, -np.inf, -np.inf])
    hi = np.full(6, np.inf)
    nmpc = PayloadNmpc(scenario, solver=solver, horizon=5, wrench_bounds=(lo, hi))
    x0 = nmpc.reference.state(0.0)
    plan = nmpc.solve(0.0, x0)
    assert not plan.success
    assert plan.status
    assert plan.states.shape == (6, 13) and np.all(np.isfinite(plan.states))
    # The next solve still works (no exception, warm start from the failed plan).
    plan2 = nmpc.solve(0.1, plan.states[1])
    assert not plan2.success


def test_bad_initial_state_does_not_raise(circle):
    nmpc = PayloadNmpc(circle, solver="osqp", horizon=5)
    x0 = np.full(13, np.nan)
    plan = nmpc.solve(0.0, x0)
    assert not plan.success and "invalid" in plan.status
    with pytest.raises(ValueError):
        nmpc.solve(0.0, nmpc.reference.state(0.0), horizon=6)


@pytest.mark.parametrize("solver", ["snopt", "osqp"])
def test_shrinking_horizon_uses_one_cached_program_per_length(circle, solver):
    nmpc = PayloadNmpc(circle, solver=solver, horizon=12)
    x = _offset_state(circle)
    t = 0.0
    for H in (12, 9, 9, 6, 12):
        plan = nmpc.solve(t, x, horizon=H)
        assert plan.success, plan.status
        assert plan.horizon == H and plan.states.shape == (H + 1, 13)
        v = plan_violations(circle, plan, x)
        assert v["dynamics"] < 1e-4 and v["tension"] < 1e-4
        x, t = plan.states[1], t + nmpc.dt
    assert sorted(nmpc._programs) == [6, 9, 12]
    # A solve off the dt grid (half a step later) still warm-starts from the interpolated plan.
    plan = nmpc.solve(t - 0.5 * nmpc.dt, plan.state_at(t - 0.5 * nmpc.dt), horizon=9)
    assert plan.success, plan.status
    if solver == "osqp":
        assert plan.iterations == 1  # a real-time iteration, not a cold start


def test_a_plan_that_has_just_run_out_still_warm_starts(circle):
    """The ET-NMPC's forced trigger under the lag model comes at k_j + N_kj, at the end of the
    plan: the solve there is a real-time iteration from the plan's last state, not a converged
    SQP from a cold start (3 QPs with tight tolerances, 21 ms against 3 ms measured)."""
    nmpc = PayloadNmpc(circle, solver="osqp", horizon=9)
    plan = nmpc.solve(0.0, nmpc.reference.state(0.0), horizon=9, converge=True)
    assert plan.success, plan.status
    t_end = plan.t0 + plan.horizon * plan.dt
    nxt = nmpc.solve(t_end, plan.state_at(t_end), horizon=9)
    assert nxt.success and nxt.iterations == 1, (nxt.iterations, nxt.status)
    # Later than the end is a cold start again.
    nmpc2 = PayloadNmpc(circle, solver="osqp", horizon=9)
    plan = nmpc2.solve(0.0, nmpc2.reference.state(0.0), horizon=9, converge=True)
    late = nmpc2.solve(t_end + plan.dt, plan.state_at(t_end), horizon=9)
    assert late.success and late.iterations > 1, (late.iterations, late.status)


def test_benchmark_reports_times_per_solver():
    r = nmpc_benchmark(None, ["snopt", "osqp"], 5, 3, 3)
    json.dumps(r)  # the CLI prints it as JSON
    assert r["n_quads"] == 3 and r["horizon"] == 5 and r["repeats"] == 3
    for s in ("snopt", "osqp"):
        d = r["solvers"][s]
        st = d["solve_time_ms"]
        assert 0 < st["median"] <= st["p95"] <= st["max"]
        assert d["build_time_ms"] > 0 and d["failures"] == 0
        assert d["iterations"]["median"] >= 1
