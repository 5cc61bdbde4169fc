"""EventTriggeredNmpc with a fake NMPC: ports, solve-in-update, trigger causes, failures, ZOH."""
from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from drake_etnmpc.nmpc.broadcast import LeadPlan
from drake_etnmpc.nmpc.et_nmpc import EtNmpcParams, EventTriggeredNmpc
from drake_etnmpc.nmpc.interface import NmpcInterface, SolveRequest
from drake_etnmpc.nmpc.cable_lag import CableLag
from drake_etnmpc.nmpc.plan import Plan
from drake_etnmpc.plant.payload_plant import PayloadWrenchPlant
from drake_etnmpc.control.reference import make_reference
from drake_etnmpc.config.loading import load_scenario


class FakeNmpc(NmpcInterface):
    """PayloadNmpc stand-in: predicts the payload stays at x0, inputs tagged by call and stage.

    ``inputs[i] = hover wrench + [0, 0, 0, c, i, 0]`` for call number ``c`` and
    ``λ_i = (c, i, ...)``, so the output identifies which plan and stage it
    came from. ``successes`` lists the success flag per call (default True).
    Every request is kept in ``requests``.
    """

    def __init__(self, scenario, *, max_horizon=20, dt=0.1, successes=(), wrench_scale=1.0, tag=True):
        self.dt = dt
        self._tag = tag
        self.max_horizon = max_horizon
        self.n_lambda = 3 * scenario.n_quads - 6
        self.calls = []
        self.requests = []
        self._successes = list(successes)
        self._hover = np.zeros(6)
        self._hover[2] = wrench_scale * scenario.system.payload_mass * scenario.system.gravity

    def solve_request(self, request):
        self.requests.append(request)
        return self.plan_for(request.t, request.x0, request.horizon)

    def plan_for(self, t, x0, horizon=None):
        H = self.max_horizon if horizon is None else int(horizon)
        c = len(self.calls)
        self.calls.append((float(t), np.array(x0), H))
        ok = self._successes[c] if c < len(self._successes) else True
        inputs = np.zeros((H, 6 + self.n_lambda))
        inputs[:, :6] = self._hover
        if self._tag:
            inputs[:, 3] = c
            inputs[:, 4] = np.arange(H)
            inputs[:, 6] = c
            inputs[:, 7] = np.arange(H)
        states = np.tile(np.asarray(x0, float), (H + 1, 1))
        return Plan(t0=float(t), dt=self.dt, states=states, inputs=inputs, horizon=H, cost=float(c),
                    success=ok, status="ok" if ok else "iteration limit", iterations=3,
                    solve_time_s=1e-3, solver="fake")


@pytest.fixture(scope="module")
def hover():
    """The hover scenario with the trigger and horizon bounds these mechanism tests were
    written for (α = 0.01, β = 0.05, σ = 3, N_min = 5), independent of the tuned defaults."""
    s = load_scenario("hover")
    return s.replace(nmpc=dataclasses.replace(s.nmpc, horizon_min=5),
                     trigger=dataclasses.replace(s.trigger, alpha=0.01, beta=0.05, sigma=3))


def ref_state(scenario, t=0.0):
    return make_reference(scenario.reference).state(t)


def leaf(scenario, **kw):
    """The system alone with a fixed payload_state, and its simulator."""
    mode = kw.pop("mode", "event")
    fake = FakeNmpc(scenario, **kw)
    sys = EventTriggeredNmpc.from_scenario(scenario, mode=mode, nmpc=fake)
    sim = Simulator(sys)
    ctx = sim.get_mutable_context()
    sys.get_payload_state_input_port().FixValue(ctx, ref_state(scenario))
    return sys, fake, sim, ctx


def solves(sys, ctx):
    return [(round(r["t"] / sys.period), r["cause"], r["horizon"]) for r in sys.get_statistics(ctx)["solves"]]


# --------------------------------------------------------------------------- ports


@pytest.mark.parametrize("name", ["hover", "triangle-3", "hexagon-6"])
def test_ports(name):
    scen = load_scenario(name)
    n = scen.n_quads
    sys = EventTriggeredNmpc.from_scenario(scen, nmpc=FakeNmpc(scen))
    assert sys.num_input_ports() == 1 and sys.num_output_ports() == 4
    assert sys.GetInputPort("payload_state").size() == 13
    assert sys.GetOutputPort("wrench").size() == 6
    assert sys.GetOutputPort("lambda").size() == 3 * n - 6
    assert sys.GetOutputPort("predicted_state").size() == 13
    assert not sys.HasAnyDirectFeedthrough()
    ctx = sys.CreateDefaultContext()
    assert sys.GetOutputPort("plan").Eval(ctx) is None  # abstract; None before the first solve
    assert ctx.num_abstract_states() == 1 and ctx.num_continuous_states() == 0
    assert sys.period == pytest.approx(scen.nmpc.dt if scen.trigger.period == 0 else scen.trigger.period)


def test_bad_mode(hover):
    with pytest.raises(ValueError, match="mode"):
        EventTriggeredNmpc.from_scenario(hover, mode="sometimes", nmpc=FakeNmpc(hover))


# --------------------------------------------------------------------------- solve only in the update


def test_outputs_never_solve(hover):
    sys, fake, sim, ctx = leaf(hover)
    # Before any update: hover wrench, zero λ, the reference as the prediction.
    for _ in range(2):
        w = sys.GetOutputPort("wrench").Eval(ctx)
        np.testing.assert_allclose(w, [0, 0, hover.system.payload_mass * hover.system.gravity, 0, 0, 0])
        np.testing.assert_allclose(sys.GetOutputPort("lambda").Eval(ctx), 0.0)
        np.testing.assert_allclose(sys.GetOutputPort("predicted_state").Eval(ctx), ref_state(hover))
    assert fake.calls == []
    sim.AdvanceTo(0.05)  # the update at t = 0 runs
    assert len(fake.calls) == 1
    for _ in range(3):  # same time, many evaluations, also of a clone
        sys.GetOutputPort("wrench").Eval(ctx)
        sys.GetOutputPort("predicted_state").Eval(ctx)
        sys.GetOutputPort("lambda").Eval(ctx.Clone())
    sim.AdvanceTo(0.05)
    assert len(fake.calls) == 1
    # One more period: a trigger check, no solve (the payload is where the plan says).
    sim.AdvanceTo(0.15)
    assert len(fake.calls) == 1
    assert sys.get_statistics(ctx)["trigger_checks"] == 2


# --------------------------------------------------------------------------- event rules in a diagram


def diagram_with_constant_payload(scenario, x, **kw):
    fake = FakeNmpc(scenario, **kw)
    b = DiagramBuilder()
    src = b.AddNamedSystem("payload", ConstantVectorSource(x))
    nmpc = b.AddNamedSystem("nmpc", EventTriggeredNmpc.from_scenario(scenario, nmpc=fake))
    b.Connect(src.get_output_port(), nmpc.GetInputPort("payload_state"))
    log = LogVectorOutput(nmpc.GetOutputPort("wrench"), b, publish_period=0.025)
    return b.Build(), nmpc, fake, log


def test_forced_triggers_and_shrink_in_simulation(hover):
    """A payload exactly on the plan and on the reference: only forced solves, shrinking to N_min.

    k = 0 first (N = 20); k = 20 forced, N̂ = 0, n = min(19, 20) = 19 -> max(5, 1) = 5;
    then forced every 5 steps with n = min(4, 5) = 4 -> 5.
    """
    diagram, nmpc, fake, log = diagram_with_constant_payload(hover, ref_state(hover))
    sim = Simulator(diagram)
    sim.AdvanceTo(3.05)
    ctx = sim.get_context()
    stats = nmpc.get_statistics(ctx)  # from the root context
    assert stats == nmpc.get_statistics(nmpc.GetMyContextFromRoot(ctx))
    assert solves(nmpc, ctx) == [(0, "first", 20), (20, "forced", 5), (25, "forced", 5), (30, "forced", 5)]
    assert [c[2] for c in fake.calls] == [20, 5, 5, 5]
    assert stats["nmpc_solves"] == 4 and stats["nmpc_failures"] == 0
    assert stats["messages_sent"] == 4
    assert stats["floats_sent"] == (20 + 5 + 5 + 5) * (6 + 6)
    assert stats["trigger_checks"] == 31
    rec = stats["solves"][1]
    assert rec["steps_since_last"] == 20 and rec["success"] and rec["error"] == pytest.approx(0.0)
    assert set(rec) >= {"t", "cause", "horizon", "solve_time_s", "success", "status", "iterations", "cost"}

    # The wrench follows the plans' ZOH inputs: plan c, stage floor((t - t_c) / dt).
    # A sample at a solve time t_c itself is published before the update at t_c
    # (Drake's event order), so it still shows the previous plan (at t = 0: the
    # hover fallback, moments zero).
    data = log.FindLog(ctx)
    t, w = data.sample_times(), data.data().T
    assert len(t) == 3.05 // 0.025 + 1
    starts = np.array([0.0, 2.0, 2.5, 3.0])
    for ti, wi in zip(t, w):
        c = int(np.searchsorted(starts, ti - 1e-9, side="right") - 1)
        if c < 0:
            assert (wi[3], wi[4]) == (0, 0)
            continue
        stage = min(int(math.floor((ti - starts[c]) / 0.1 + 1e-9)), fake.calls[c][2] - 1)
        assert (wi[3], wi[4]) == (c, stage), ti


def test_outputs_follow_plan_zoh(hover):
    sys, fake, sim, ctx = leaf(hover)
    sim.AdvanceTo(0.01)
    probe = ctx.Clone()
    for t in [0.0, 0.04, 0.0999, 0.1, 0.55, 1.99, 2.5]:  # beyond the horizon it clamps
        probe.SetTime(t)
        stage = min(int(math.floor(t / 0.1 + 1e-9)), 19)
        w = sys.GetOutputPort("wrench").Eval(probe)
        lam = sys.GetOutputPort("lambda").Eval(probe)
        assert (w[3], w[4], lam[0], lam[1]) == (0, stage, 0, stage), t
        np.testing.assert_allclose(sys.GetOutputPort("predicted_state").Eval(probe), ref_state(hover))
    assert len(fake.calls) == 1


@pytest.mark.parametrize("offset, horizon", [(0.5, 20), (0.07, 18)])
def test_threshold_respects_sigma_and_grow_back(hover, offset, horizon):
    """A position step after the first solve fires the threshold at k = σ (not before).

    Bound = α|ξ|_W + β ≈ 0.01·1.12 + 0.05 ≈ 0.061. A 0.5 m step is > 3 bounds:
    grow-back to N_max. A 0.07 m step is above the bound but below 3 bounds:
    shrink by n = min(m − 1, N − N̂) = min(2, 20) = 2 -> 18.
    """
    assert hover.trigger.sigma == 3
    sys, fake, sim, ctx = leaf(hover)
    sim.AdvanceTo(0.05)
    x = ref_state(hover)
    x[0] += offset
    sys.get_payload_state_input_port().FixValue(ctx, x)
    sim.AdvanceTo(0.25)  # checks at k = 1, 2: m < σ
    assert len(fake.calls) == 1
    sim.AdvanceTo(0.35)  # k = 3
    assert solves(sys, ctx) == [(0, "first", 20), (3, "threshold", horizon)]
    rec = sys.get_statistics(ctx)["solves"][1]
    assert rec["error"] == pytest.approx(offset) and rec["error"] > rec["bound"]
    np.testing.assert_allclose(fake.calls[1][1], x)  # solved from the measured state
    # The new plan predicts the payload where it is now: no further threshold triggers.
    sim.AdvanceTo(0.95)
    assert len(fake.calls) == 2


def test_contexts_are_independent(hover):
    sys, fake, sim, ctx = leaf(hover)
    sim.AdvanceTo(0.05)
    saved = ctx.Clone()
    x = ref_state(hover)
    x[2] -= 1.0
    sys.get_payload_state_input_port().FixValue(ctx, x)
    sim.AdvanceTo(0.45)
    assert sys.get_statistics(ctx)["nmpc_solves"] == 2
    assert sys.get_statistics(saved)["nmpc_solves"] == 1
    assert sys.get_plan(saved).t0 == 0.0 and sys.get_plan(ctx).t0 == pytest.approx(0.3)
    assert sys.get_statistics(sys.CreateDefaultContext())["nmpc_solves"] == 0


def test_clones_share_the_frozen_state(hover):
    """A Clone (and every unrestricted update's copy) shares the stored state object instead of
    deep-copying plans and history; that is safe because the object is frozen (an update
    replaces it, test above) and the plan it holds is read-only."""
    from drake_etnmpc.faults import ChannelState

    sys, fake, sim, ctx = leaf(hover)
    sim.AdvanceTo(0.05)
    state = ctx.get_abstract_state(0).get_value()
    assert ctx.Clone().get_abstract_state(0).get_value() is state
    with pytest.raises(dataclasses.FrozenInstanceError):
        state.solves = 5
    plan = sys.get_plan(ctx)
    with pytest.raises(ValueError):  # read-only
        plan.states[0, 0] = 1.0
    lead = LeadPlan(plan, 0.2, np.ones(plan.inputs.shape[1], dtype=bool))
    assert copy.deepcopy(lead) is lead and copy.copy(lead) is lead
    with pytest.raises(AttributeError):  # __slots__ kept: no per-instance dict
        lead.extra = 1
    channel = ChannelState(seen=3)
    assert copy.deepcopy(channel) is channel
    with pytest.raises(dataclasses.FrozenInstanceError):
        channel.seen = 4


# --------------------------------------------------------------------------- failures and periodic mode


def test_failed_solve_keeps_previous_plan(hover):
    sys, fake, sim, ctx = leaf(hover, mode="periodic", successes=[True, False, False, True])
    sim.AdvanceTo(0.25)  # k = 0 ok, k = 1 fails, k = 2 fails
    stats = sys.get_statistics(ctx)
    assert [r["success"] for r in stats["solves"]] == [True, False, False]
    assert stats["solves"][1]["status"] == "iteration limit"
    assert stats["nmpc_solves"] == 3 and stats["nmpc_failures"] == 2 and stats["messages_sent"] == 1
    # Still plan 0, now at its stage 2.
    w = sys.GetOutputPort("wrench").Eval(ctx)
    assert (w[3], w[4]) == (0, 2)
    sim.AdvanceTo(0.35)  # k = 3 succeeds: plan 3, stage 0
    w = sys.GetOutputPort("wrench").Eval(ctx)
    assert (w[3], w[4]) == (3, 0)
    assert sys.get_statistics(ctx)["messages_sent"] == 2
    assert sys.get_statistics(ctx)["floats_sent"] == 2 * 20 * 12


def test_failed_forced_solve_retries_next_step(hover):
    sys, fake, sim, ctx = leaf(hover, max_horizon=4, successes=[True, False, True])
    hover_min = hover.nmpc.horizon_min
    assert hover_min >= 4  # N_min is clamped to N_max = 4
    sim.AdvanceTo(0.65)
    # k = 0 first; k = 4 forced fails; k = 5 forced again (m = 5 >= 4) succeeds; k = 9 forced.
    assert solves(sys, ctx) == [(0, "first", 4), (4, "forced", 4), (5, "forced", 4)]
    assert [r["success"] for r in sys.get_statistics(ctx)["solves"]] == [True, False, True]


def test_periodic_mode_solves_every_step(hover):
    sys, fake, sim, ctx = leaf(hover, mode="periodic")
    sim.AdvanceTo(1.05)
    got = solves(sys, ctx)
    assert got == [(0, "first", 20)] + [(k, "periodic", 20) for k in range(1, 11)]
    stats = sys.get_statistics(ctx)
    assert stats["nmpc_solves"] == stats["messages_sent"] == 11 and stats["mode"] == "periodic"


# --------------------------------------------------------------------------- closed loop


def test_closed_loop_with_payload_plant(hover):
    """Closed loop through PayloadWrenchPlant (no algebraic loop).

    The fake plans hold the payload still with the hover wrench. With the true
    hover wrench the payload stays on the plan and the reference: only forced
    solves, the horizon shrinking as in the constant-payload test. With half
    of it the payload sinks (4.9 m/s²) and the threshold fires at k = σ = 3,
    the drift (≈ 1.1) far above 3 bounds (≈ 0.06): horizon back to N_max.
    """
    x0 = ref_state(hover)
    out = {}
    for scale in (1.0, 0.5):
        fake = FakeNmpc(hover, wrench_scale=scale, tag=False)
        b = DiagramBuilder()
        plant = b.AddNamedSystem("plant", PayloadWrenchPlant(hover.system))
        nmpc = b.AddNamedSystem("nmpc", EventTriggeredNmpc.from_scenario(hover, nmpc=fake))
        b.Connect(plant.GetOutputPort("payload_state"), nmpc.GetInputPort("payload_state"))
        b.Connect(nmpc.GetOutputPort("wrench"), plant.GetInputPort("wrench"))
        diagram = b.Build()
        sim = Simulator(diagram)
        plant.GetMyMutableContextFromRoot(sim.get_mutable_context()).SetContinuousState(x0)
        sim.AdvanceTo(2.55)
        out[scale] = solves(nmpc, sim.get_context())
        if scale == 1.0:
            x_end = plant.GetMyContextFromRoot(sim.get_context()).get_continuous_state_vector().CopyToVector()
            np.testing.assert_allclose(x_end, x0, atol=1e-9)
    assert out[1.0] == [(0, "first", 20), (20, "forced", 5), (25, "forced", 5)]
    assert out[0.5][:2] == [(0, "first", 20), (3, "threshold", 20)]


class _DiscreteSampler(LeafSystem):
    """Records the wrench it sees in a periodic discrete update (like a ZOH controller)."""

    def __init__(self, period):
        super().__init__()
        self.u = self.DeclareVectorInputPort("u", 6)
        self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._sample)
        self.seen = []

    def _sample(self, context, discrete_state):
        self.seen.append((round(context.get_time(), 9), tuple(self.u.Eval(context)[3:5])))


def test_simultaneous_discrete_update_sees_new_plan(hover):
    b = DiagramBuilder()
    src = b.AddSystem(ConstantVectorSource(ref_state(hover)))
    nmpc = b.AddSystem(EventTriggeredNmpc.from_scenario(hover, nmpc=FakeNmpc(hover)))
    sampler = b.AddSystem(_DiscreteSampler(0.5))
    b.Connect(src.get_output_port(), nmpc.GetInputPort("payload_state"))
    b.Connect(nmpc.GetOutputPort("wrench"), sampler.u)
    Simulator(b.Build()).AdvanceTo(2.6)
    # Solves at 0 (plan 0), 2.0 (plan 1), 2.5 (plan 2): the sample at a solve time sees the new plan.
    assert sampler.seen == [(0.0, (0, 0)), (0.5, (0, 5)), (1.0, (0, 10)), (1.5, (0, 15)),
                            (2.0, (1, 0)), (2.5, (2, 0))]


# --------------------------------------------------------------------------- input delay (lead, committed stages)


class DelayFakeNmpc(FakeNmpc):
    """A FakeNmpc with an input delay: stage i of call c has value ``100 c + i`` on every channel
    except F_z (the hover force), and each request's ``u_prev`` and ``u_committed`` are kept."""

    def __init__(self, scenario, *, input_delay, **kw):
        super().__init__(scenario, tag=False, **kw)
        self.input_delay = input_delay
        self.committed_stages = int(math.floor(input_delay / self.dt + 1e-9))
        self.delayed_channels = np.ones(6 + self.n_lambda, dtype=bool)
        self.delayed_channels[[2, 3, 4]] = False
        self.kwargs = []

    def solve_request(self, request):
        self.kwargs.append({"u_prev": request.u_prev, "u_committed": request.u_committed})
        plan = super().solve_request(request)
        c = len(self.calls) - 1
        tags = 100.0 * c + np.arange(plan.horizon)
        plan.inputs[:, [0, 1, 3, 4, 5]] = tags[:, None]
        plan.inputs[:, 6:] = tags[:, None]
        return plan


def test_lead_plan_sends_delayed_channels_early(hover):
    fake = DelayFakeNmpc(hover, input_delay=0.25)
    sys = EventTriggeredNmpc.from_scenario(hover, nmpc=fake)
    sim = Simulator(sys)
    ctx = sim.get_mutable_context()
    sys.get_payload_state_input_port().FixValue(ctx, ref_state(hover))
    sim.AdvanceTo(0.01)
    plan = sys.get_plan(ctx)
    probe = ctx.Clone()
    for t in [0.0, 0.04, 0.06, 0.11, 0.3, 1.2]:
        probe.SetTime(t)
        w = sys.GetOutputPort("wrench").Eval(probe)
        lam = sys.GetOutputPort("lambda").Eval(probe)
        now, ahead = min(int(math.floor(t / 0.1 + 1e-9)), 19), min(int(math.floor((t + 0.25) / 0.1 + 1e-9)), 19)
        assert (w[0], w[1], w[5], lam[0]) == (ahead, ahead, ahead, ahead), t  # F_x, F_y, M_z, λ: led by L
        assert (w[3], w[4]) == (now, now), t  # M_x, M_y: the stage at t
        assert w[2] == pytest.approx(hover.system.payload_mass * hover.system.gravity)
        # What the system outputs is what the broadcast plan says (a channel applying it agrees).
        np.testing.assert_array_equal(np.concatenate([w, lam]), plan.input_at(t))
        np.testing.assert_array_equal(plan.stage_input_at(t)[[0, 3]], [now, now])


def test_solves_get_the_inputs_already_sent(hover):
    """Periodic mode, L = 0.25 s (two whole stages committed, the third only in part)."""
    fake = DelayFakeNmpc(hover, input_delay=0.25)
    sys = EventTriggeredNmpc.from_scenario(hover, mode="periodic", nmpc=fake)
    sim = Simulator(sys)
    ctx = sim.get_mutable_context()
    sys.get_payload_state_input_port().FixValue(ctx, ref_state(hover))
    sim.AdvanceTo(0.25)  # solves at 0, 0.1, 0.2
    hover_w = hover.system.payload_mass * hover.system.gravity
    k0, k1, k2 = fake.kwargs
    # Before the first plan the hover wrench (λ = 0) was sent.
    for c in k0["u_committed"]:
        np.testing.assert_allclose(c, [0, 0, hover_w] + [0.0] * 9)
    np.testing.assert_allclose(k0["u_prev"], [0, 0, hover_w] + [0.0] * 9)
    # At t = 0.1: stage [0.1, 0.2) gets what was sent over [-0.15, -0.05): hover; stage
    # [0.2, 0.3) half hover (sent before t = 0) and half plan 0's stage 2 (sent over [0, 0.05)).
    c = k1["u_committed"]
    assert c.shape == (2, 12)
    np.testing.assert_allclose(c[0, [0, 1, 5, 6]], 0.0)
    np.testing.assert_allclose(c[1, [0, 1, 5, 6]], 0.5 * 2.0)
    # Channels without delay are received when sent: u_prev over [0, 0.1) is plan 0's stage 0.
    np.testing.assert_allclose(k1["u_prev"][[3, 4]], 0.0)
    # At t = 0.2: stage [0.2, 0.3) was sent over [-0.05, 0.05) (half hover, half plan 0 stage 2),
    # stage [0.3, 0.4) over [0.05, 0.15): plan 0 at stage 3 for [0.05, 0.1), plan 1 (call 1,
    # solved at 0.1) at its stage 2 for [0.1, 0.15).
    c = k2["u_committed"]
    np.testing.assert_allclose(c[0, [0, 1, 5, 6]], 1.0)
    np.testing.assert_allclose(c[1, [0, 1, 5, 6]], 0.5 * 3.0 + 0.5 * 102.0)
    np.testing.assert_allclose(k2["u_prev"][[3, 4]], 100.0)  # plan 1's stage 0 over [0.1, 0.2)


def test_plan_is_used_up_a_delay_before_its_end(hover):
    """A payload on the plan: forced solves every floor((N dt - L) / h) steps, not every N."""
    hover = hover.replace(nmpc=dataclasses.replace(hover.nmpc, horizon_min=6))  # no shrinking
    fake = DelayFakeNmpc(hover, input_delay=0.2, max_horizon=6)
    sys = EventTriggeredNmpc.from_scenario(hover, nmpc=fake)
    sim = Simulator(sys)
    ctx = sim.get_mutable_context()
    sys.get_payload_state_input_port().FixValue(ctx, ref_state(hover))
    sim.AdvanceTo(1.05)
    assert solves(sys, ctx) == [(0, "first", 6), (4, "forced", 6), (8, "forced", 6)]
    # Without a delay the same fake plan lasts its whole horizon.
    sys0 = EventTriggeredNmpc.from_scenario(hover, nmpc=FakeNmpc(hover, max_horizon=6))
    sim0 = Simulator(sys0)
    ctx0 = sim0.get_mutable_context()
    sys0.get_payload_state_input_port().FixValue(ctx0, ref_state(hover))
    sim0.AdvanceTo(1.05)
    assert solves(sys0, ctx0) == [(0, "first", 6), (6, "forced", 6)]


class ConstrainedFakeNmpc(FakeNmpc):
    """A FakeNmpc whose reference ahead is not admissible for ``lo <= t < hi``; the
    ``sqp_iterations`` of each request are kept."""

    def __init__(self, scenario, lo, hi, **kw):
        super().__init__(scenario, **kw)
        self.window = (lo, hi)
        self.qps = []
        self.asked = []

    def reference_admissible(self, t, horizon):
        self.asked.append((round(t, 9), horizon))
        return not (self.window[0] <= t < self.window[1])

    def solve_request(self, request):
        self.qps.append(request.sqp_iterations)
        return super().solve_request(request)


@pytest.mark.parametrize("mode", ["event", "periodic"])
def test_inadmissible_reference_keeps_the_horizon_and_asks_for_more_qps(hover, mode):
    fake = ConstrainedFakeNmpc(hover, 2.45, 2.55)
    sys = EventTriggeredNmpc.from_scenario(hover, mode=mode, nmpc=fake)
    sim = Simulator(sys)
    ctx = sim.get_mutable_context()
    sys.get_payload_state_input_port().FixValue(ctx, ref_state(hover))
    sim.AdvanceTo(5.05)
    got = solves(sys, ctx)
    K = hover.trigger.constrained_sqp_iterations
    if mode == "periodic":  # DESIGN's fixed-horizon baseline: untouched by the rule
        assert len(got) == 51 and all(h == 20 for _, _, h in got) and set(fake.qps) == {None}
        assert not any(r["constrained"] for r in sys.get_statistics(ctx)["solves"])
        return
    # The plan predicts the measured state (no threshold trigger): forced solves. The shrink rule
    # takes 20 -> 5 at step 20; the solve at step 25 sees an inadmissible reference ahead and keeps
    # 20 stages (with K QPs); the next forced solve, at step 45, shrinks again.
    assert got == [(0, "first", 20), (20, "forced", 5), (25, "forced", 20), (45, "forced", 5),
                   (50, "forced", 5)]
    assert fake.qps == [None, None, K, None, None]
    assert [r["constrained"] for r in sys.get_statistics(ctx)["solves"]] == [False, False, True, False, False]
    assert all(h == fake.max_horizon for _, h in fake.asked)  # the look-ahead is the longest horizon
    assert K > 1


# --------------------------------------------------------------------------- the NMPC interface


class MinimalNmpc(NmpcInterface):
    """An NMPC with nothing but what NmpcInterface asks for (dt, max_horizon, n_lambda,
    solve_request): plans that hold x0, ``F_x`` = call number, ``F_y`` = stage, ``F_z`` = 2 N."""

    dt = 0.1
    max_horizon = 8
    n_lambda = 6

    def __init__(self):
        self.requests = []

    def solve_request(self, request):
        c = len(self.requests)
        self.requests.append(request)
        H = request.horizon
        inputs = np.zeros((H, 6 + self.n_lambda))
        inputs[:, 0], inputs[:, 1], inputs[:, 2] = c, np.arange(H), 2.0
        return Plan(t0=request.t, dt=self.dt, states=np.tile(request.x0, (H + 1, 1)), inputs=inputs, horizon=H,
                    cost=0.0, success=True, status="ok", iterations=1, solve_time_s=0.0, solver="minimal")


def test_an_nmpc_with_only_the_interface_drives_the_system(hover):
    """Built from EtNmpcParams (no Scenario) and an NMPC with the interface's defaults (no delay, no
    lag, every reference admissible): the requests carry the measured state, the longest horizon
    and what the payload received over the last step, and nothing else."""
    params = EtNmpcParams(trigger=hover.trigger, nmpc=hover.nmpc, reference=hover.reference,
                          payload_mass=0.5, gravity=10.0, attachments=hover.system.attachments)
    np.testing.assert_array_equal(params.hover_wrench, [0, 0, 5.0, 0, 0, 0])
    nmpc = MinimalNmpc()
    sys = EventTriggeredNmpc(params, nmpc, mode="periodic")
    sim = Simulator(sys)
    ctx = sim.get_mutable_context()
    x = ref_state(hover)
    x[0] += 0.01
    sys.get_payload_state_input_port().FixValue(ctx, x)
    np.testing.assert_array_equal(sys.get_wrench_output_port().Eval(ctx), [0, 0, 5.0, 0, 0, 0])  # m g
    sim.AdvanceTo(0.25)  # solves at 0, 0.1, 0.2
    reqs = nmpc.requests
    assert [r.t for r in reqs] == pytest.approx([0.0, 0.1, 0.2])
    for r in reqs:
        assert isinstance(r, SolveRequest) and r.horizon == 8
        assert r.u_committed is None and r.lag_state is None and r.sqp_iterations is None
        np.testing.assert_array_equal(r.x0, x)
    # u_prev: the hover wrench (λ = 0) before the first plan, then the stage 0 of the plan in use.
    np.testing.assert_array_equal(reqs[0].u_prev, [0, 0, 5.0] + [0.0] * 9)
    np.testing.assert_allclose(reqs[1].u_prev, [0, 0, 2.0] + [0.0] * 9, rtol=0, atol=1e-15)
    np.testing.assert_allclose(reqs[2].u_prev, [1, 0, 2.0] + [0.0] * 9, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(sys.get_wrench_output_port().Eval(ctx), [2, 0, 2.0, 0, 0, 0])


class LagFakeNmpc(FakeNmpc):
    """A FakeNmpc that declares a cable lag of F_x, F_y; plan c sends ``F_x = 0.01 (c + 1) +
    0.001 i`` at stage i and ``F_y = -0.02``."""

    def __init__(self, scenario, **kw):
        super().__init__(scenario, tag=False, **kw)
        self.cable_lag = CableLag(9.8, 0.785, scenario.system.payload_mass, 0.067)

    def plan_for(self, t, x0, horizon=None):
        plan = super().plan_for(t, x0, horizon)
        plan.inputs[:, 0] = 0.01 * len(self.calls) + 0.001 * np.arange(plan.horizon)
        plan.inputs[:, 1] = -0.02
        return plan


def test_requests_carry_the_lag_state_when_the_nmpc_declares_a_lag(hover):
    """The lag state of each request is the lag's response to what was sent over every earlier
    step (at rest under the hover wrench at t = 0); no committed inputs without a delay."""
    fake = LagFakeNmpc(hover)
    sys = EventTriggeredNmpc.from_scenario(hover, mode="periodic", nmpc=fake)
    sim = Simulator(sys)
    ctx = sim.get_mutable_context()
    sys.get_payload_state_input_port().FixValue(ctx, ref_state(hover))
    sim.AdvanceTo(0.35)  # solves at 0, 0.1, 0.2, 0.3
    lag = fake.cable_lag
    y = np.zeros(lag.size)  # at rest under the hover wrench: no horizontal force
    for c, r in enumerate(fake.requests):
        assert r.u_committed is None and r.lag_state.shape == (lag.size,)
        np.testing.assert_allclose(r.lag_state, y, rtol=0, atol=1e-15)
        y = lag.propagate(y, [0.01 * (c + 1), -0.02], 0.1)  # plan c's stage 0 over [0.1 c, 0.1 (c + 1))
    assert np.abs(fake.requests[-1].lag_state).max() > 1e-3  # it moved


def test_an_nmpc_without_the_interface_is_refused(hover):
    class DuckNmpc:  # the old duck-typed stand-in: solve(t, x0, horizon) and the sizes
        dt, max_horizon, n_lambda = 0.1, 20, 6

        def solve(self, t, x0, horizon=None):
            raise AssertionError("never called")

    with pytest.raises(TypeError, match="DuckNmpc.*NmpcInterface"):
        EventTriggeredNmpc(EtNmpcParams.from_scenario(hover), DuckNmpc())


def _robust_leaf(scenario):
    """The robust variant alone: the payload on the plan, a zero-std estimate, no disturbance."""
    scenario = scenario.replace(nmpc=dataclasses.replace(scenario.nmpc, robust=True))
    sys = EventTriggeredNmpc.from_scenario(scenario, nmpc=FakeNmpc(scenario))
    sim = Simulator(sys)
    ctx = sim.get_mutable_context()
    sys.get_payload_state_input_port().FixValue(ctx, ref_state(scenario))
    sys.GetInputPort("estimate_std").FixValue(ctx, np.zeros(18))
    sys.GetInputPort("disturbance_estimate").FixValue(ctx, np.zeros(6))
    sim.AdvanceTo(3.05)
    return sys, ctx


def test_robust_variant_keeps_the_horizon_and_n_min_stages_ahead(hover):
    """Robust ``keep_lookahead``: every solve with N_max = 20 stages, forced when fewer than
    N_min = 5 stages of the plan are ahead (k = 20 − 5 = 15, 30); off: the paper's rule (forced
    at the plan's end, k = 20, then shrunk to N_min: test_forced_triggers_and_shrink_in_simulation)."""
    sys, ctx = _robust_leaf(hover)
    assert solves(sys, ctx) == [(0, "first", 20), (15, "forced", 20), (30, "forced", 20)]
    off = hover.replace(trigger=dataclasses.replace(hover.trigger, keep_lookahead=False))
    sys, ctx = _robust_leaf(off)
    assert solves(sys, ctx) == [(0, "first", 20), (20, "forced", 5), (25, "forced", 5), (30, "forced", 5)]
