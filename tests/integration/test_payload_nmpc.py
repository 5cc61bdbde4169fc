"""The payload NMPC in closed loop on the payload-only plant (PayloadWrenchPlant, Drake Simulator,
ZOH wrench every 0.1 s): onto the circle from 0.3 m off, and around the cylinder with its
margin, for every solver. Single solves are in tests/unit/test_payload_nmpc.py.
"""
from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_etnmpc.nmpc import PayloadNmpc
from drake_etnmpc.plant.payload_plant import PayloadWrenchPlant
from tests.nmpc_checks import clearance, quad_positions

SOLVERS = ["snopt", "ipopt", "osqp"]


def closed_loop(scenario, solver, horizon, x0, t0, duration):
    """Receding horizon on the payload-only plant (Drake Simulator, ZOH wrench)."""
    nmpc = PayloadNmpc(scenario, solver=solver, horizon=horizon)
    plant = PayloadWrenchPlant(scenario.system)
    sim = Simulator(plant)
    ctx = sim.get_mutable_context()
    ctx.SetTime(t0)
    ctx.SetContinuousState(x0)
    sim.get_mutable_integrator().set_target_accuracy(1e-8)
    ts, xs, plans = [], [], []
    for k in range(int(round(duration / nmpc.dt))):
        t = t0 + k * nmpc.dt
        x = plant.get_output_port(0).Eval(ctx).copy()
        plan = nmpc.solve(t, x)
        plant.get_input_port(0).FixValue(ctx, plan.input_at(t)[:6])
        sim.AdvanceTo(t + nmpc.dt)
        ts.append(t)
        xs.append(x)
        plans.append(plan)
    return nmpc, np.array(ts), np.array(xs), plans




@pytest.mark.parametrize("solver", SOLVERS)
def test_receding_horizon_converges_onto_circle(circle, solver):
    """From 0.3 m off the circle (at rest) onto it; 10 s of 0.1 s solves."""
    ref = PayloadNmpc(circle, solver="osqp", horizon=1).reference
    x0 = ref.state(0.0)
    x0[0] += 0.3
    x0[7:10] = 0.0
    nmpc, ts, xs, plans = closed_loop(circle, solver, horizon=10, x0=x0, t0=0.0, duration=10.0)
    err = np.linalg.norm(xs[:, :3] - ref.evaluate_many(ts).position, axis=1)
    assert err[0] == pytest.approx(0.3)
    last = ts >= ts[-1] + nmpc.dt - 5.0 - 1e-9
    assert last.sum() == 50
    rmse = float(np.sqrt(np.mean(err[last] ** 2)))
    assert rmse <= 0.01, f"{solver}: position RMSE over the last 5 s {rmse:.4f} m"
    assert all(p.success for p in plans), [p.status for p in plans if not p.success][:3]


@pytest.mark.parametrize("solver", SOLVERS)
def test_cylinder_on_the_circle_is_avoided_with_margin(obstacle, solver):
    """The reference runs through the cylinder at t = 3.75 s; the team goes around it."""
    o = obstacle.obstacles[0]
    rho = o.radius + max(o.margin, obstacle.nmpc.obstacle_margin)
    nmpc, ts, xs, plans = closed_loop(obstacle, solver, horizon=10,
                                      x0=PayloadNmpc(obstacle, solver="osqp", horizon=1).reference.state(2.5),
                                      t0=2.5, duration=3.0)
    ref_clear = clearance(o, nmpc.reference.evaluate_many(ts).position)
    assert ref_clear.min() < 0.05  # the reference really runs through the obstacle
    pay = clearance(o, xs[:, :3])
    quads = np.array([clearance(o, quad_positions(obstacle.system, nmpc.model.mats, x, p.inputs[0])[1]).min()
                      for x, p in zip(xs, plans)])
    # Stage-wise constraint: checked at the control instants (the RTI plan is a QP solution).
    tol = 1e-3 if solver == "osqp" else 1e-4
    assert pay.min() >= rho - tol, f"payload clearance {pay.min():.4f} < {rho}"
    assert quads.min() >= rho - tol, f"quadrotor clearance {quads.min():.4f} < {rho}"
    assert pay.min() <= rho + 0.02  # it went around closely, not far away
    assert all(p.success for p in plans), [p.status for p in plans if not p.success][:3]
