"""The event trigger against a plan that predicts motion (issue #17): at check ``k`` the
measurement ``ξ(t_k)`` is compared with the plan's prediction ``ξ*(t_k|k_j)`` (paper eq. 16),
not with the prediction of another check.

The fake NMPC plans a payload moving at a constant velocity ``v`` from the measured state
(``x*(t) = x0 + v (t − t_j)``, exact under the plan's linear interpolation) and the payload's
state is a source moving the same way, either exactly on the plan or one check period ``h``
behind it. On the plan the error is 0 at every check and only the first solve happens; one
period behind it is ``|v h|`` in the weighted norm (position weight 1: 0.1 m against the bound
``α|ξ|_W + β ≈ 0.06``), so the threshold fires at ``k = σ`` with that error. A trigger that
compares with the prediction one check late (or early) swaps the two outcomes.
"""
from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from drake_etnmpc.nmpc.et_nmpc import EventTriggeredNmpc
from drake_etnmpc.nmpc.plan import Plan
from tests.unit.test_et_nmpc import FakeNmpc, hover, ref_state  # noqa: F401 (hover: fixture)

V = np.array([1.0, -0.5, 0.0])  # m/s, along the plan


class LinearPlanNmpc(FakeNmpc):
    """The fake NMPC with a plan that moves: ``x*(t_j + i dt) = x0 + v i dt``, velocity ``v``."""

    def plan_for(self, t, x0, horizon=None):
        plan = super().plan_for(t, x0, horizon)
        states = plan.states.copy()
        i = np.arange(plan.horizon + 1)[:, None]
        states[:, :3] = np.asarray(x0)[:3] + V * i * plan.dt
        states[:, 7:10] = V
        return Plan(t0=plan.t0, dt=plan.dt, states=states, inputs=plan.inputs, horizon=plan.horizon,
                    cost=plan.cost, success=plan.success, status=plan.status, iterations=plan.iterations,
                    solve_time_s=plan.solve_time_s, solver=plan.solver)


class MovingPayload(LeafSystem):
    """``payload_state`` (13): ``x_start`` moving at ``V``, ``delay`` seconds behind."""

    def __init__(self, x_start, delay=0.0):
        super().__init__()
        self._x, self._delay = np.asarray(x_start, float), float(delay)
        self.DeclareVectorOutputPort("payload_state", 13, self._calc)

    def _calc(self, context, output):
        x = self._x.copy()
        x[:3] += V * max(context.get_time() - self._delay, 0.0)
        x[7:10] = V
        output.SetFromVector(x)


def run(scenario, delay, duration):
    fake = LinearPlanNmpc(scenario, tag=False)
    builder = DiagramBuilder()
    et = builder.AddSystem(EventTriggeredNmpc.from_scenario(scenario, nmpc=fake))
    x_start = ref_state(scenario)
    x_start[7:10] = V
    src = builder.AddSystem(MovingPayload(x_start, delay))
    builder.Connect(src.get_output_port(), et.get_payload_state_input_port())
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(duration)
    ctx = et.GetMyContextFromRoot(sim.get_context())
    return et, fake, et.get_statistics(ctx)["solves"]


def test_a_payload_on_the_plan_never_crosses_the_threshold(hover):
    et, fake, records = run(hover, 0.0, 1.55)  # checks k = 0 … 15, the plan's horizon 20
    assert [(round(r["t"] / et.period), r["cause"]) for r in records] == [(0, "first")]
    # The prediction it compared with at t = 1.5 s (k = 15) is where the payload is then.
    t0, x0, _ = fake.calls[0]
    np.testing.assert_allclose(fake.plan_for(t0, x0).state_at(1.5)[:3], x0[:3] + V * 1.5, atol=1e-12)


def test_a_payload_one_check_behind_the_plan_fires_at_sigma_with_that_error(hover):
    sigma = hover.trigger.sigma
    et, fake, records = run(hover, hover.nmpc.dt, (sigma + 0.5) * hover.nmpc.dt)
    assert [(round(r["t"] / et.period), r["cause"]) for r in records] == [(0, "first"), (sigma, "threshold")]
    rec = records[1]
    assert rec["error"] == pytest.approx(np.linalg.norm(V) * et.period, rel=1e-9)
    assert rec["error"] > rec["bound"]
