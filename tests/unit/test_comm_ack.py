"""The robust NMPC over a lossy channel: the team's acknowledgement, retransmission, corrections as
messages (docs/robust.md, "Under [comm]"), with a fake NMPC (no solver)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from drake_etnmpc.config.loading import load_scenario
from drake_etnmpc.config.params import CommParams
from drake_etnmpc.faults import PlanChannel, message_lost, message_lost_between
from drake_etnmpc.nmpc.broadcast import PlanMessage, sent_time
from drake_etnmpc.nmpc.et_nmpc import EventTriggeredNmpc
from drake_etnmpc.nmpc.plan import Plan
from tests.unit.test_et_nmpc import FakeNmpc, ref_state

H = 0.1  # the hover scenario's check period
COMM = CommParams(loss_probability=0.3)
SEED = 0


def _lost(k: int) -> bool:
    return message_lost(COMM, SEED, k * H, H)


def test_seed_loses_the_first_message_and_delivers_the_second():
    """The draws the tests below rely on (seed 0, p = 0.3): k = 0 lost, k = 1 delivered, k = 2 lost."""
    assert [_lost(k) for k in range(3)] == [True, False, True]


def _plan(t0: float, value: float) -> Plan:
    inputs = np.zeros((20, 12))
    inputs[:, 0] = value
    return Plan(t0=t0, dt=H, states=np.zeros((21, 13)), inputs=inputs, horizon=20, cost=0.0, success=True,
                status="ok", iterations=1, solve_time_s=0.0, solver="fake")


def test_a_message_is_drawn_at_its_send_time_and_adds_its_correction_for_one_period():
    """A plan lost at t = 0 and sent again at 0.1 (a PlanMessage, with a correction) is received:
    the loss draw is the send time's, the correction is added for one period, the acknowledgement
    port gives the message."""
    ch = PlanChannel(COMM, seed=SEED, period=H, n_lambda=6, payload_weight=2.0)
    ctx = ch.CreateDefaultContext()
    plan = _plan(0.0, 1.0)
    correction = np.array([0.5, -0.25, 0.0, 0.0, 0.0, 0.0])
    ch.GetInputPort("plan").FixValue(ctx, plan)
    ctx.SetTime(0.05)
    assert ch.GetOutputPort("received_plan").Eval(ctx) is None  # the plan of t = 0 is lost
    assert ch.GetOutputPort("wrench").Eval(ctx)[2] == 2.0  # hover
    msg = PlanMessage(plan, 0.1, correction)
    assert sent_time(msg) == 0.1 and sent_time(plan) == 0.0 and msg.t0 == 0.0
    ch.GetInputPort("plan").FixValue(ctx, msg)
    ctx.SetTime(0.15)
    assert ch.GetOutputPort("received_plan").Eval(ctx) is msg
    assert np.allclose(ch.GetOutputPort("wrench").Eval(ctx), [1.5, -0.25, 0.0, 0.0, 0.0, 0.0])
    ctx.SetTime(0.25)  # a period after its arrival: the plan alone
    assert np.allclose(ch.GetOutputPort("wrench").Eval(ctx), [1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    ch.GetInputPort("plan").FixValue(ctx, PlanMessage(plan, 0.2, correction))
    assert ch.GetOutputPort("received_plan").Eval(ctx) is None  # k = 2 is lost, the state held nothing


class _Drifting(LeafSystem):
    """The payload state ``x0`` moving along x at ``speed`` (m/s)."""

    def __init__(self, x0, speed):
        super().__init__()
        self._x0, self._speed = np.asarray(x0, dtype=float), float(speed)
        self.DeclareVectorOutputPort("x", 13, self._calc)

    def _calc(self, context, out: BasicVector):
        x = self._x0.copy()
        x[0] += self._speed * context.get_time()
        out.SetFromVector(x)


def _robust_loop(robust: bool, speed: float = 0.0, substeps: int = 1, tag: bool = True):
    """hover with [comm] p = 0.3, seed 0: the NMPC (fake) -> channel, the channel's acknowledgement
    back to the NMPC (robust), the payload state at the reference (moving along x at ``speed``),
    zero estimate std and disturbance; ``substeps``: ``[trigger] resend_substeps`` (1: a lost
    message goes again at the next check); ``tag``: the fake's stage tags (off: hover inputs, whose
    cable forces leave room for the feedback's corrections)."""
    s = load_scenario("hover")
    s = s.replace(comm=COMM, seed=SEED, nmpc=dataclasses.replace(s.nmpc, robust=robust),
                  trigger=dataclasses.replace(s.trigger, resend_substeps=substeps))
    fake = FakeNmpc(s, tag=tag)
    return (*_loop(s, fake, speed=speed), fake)


def _loop(s, fake, *, mode: str = "event", speed: float = 0.0, payload_weight: float = 1.0):
    """``(simulator, nmpc, channel)`` of ``s`` with the NMPC ``fake``: the NMPC -> channel, the
    channel's acknowledgement back to the NMPC (robust), the payload state at the reference
    (moving along x at ``speed``), zero estimate std and disturbance."""
    b = DiagramBuilder()
    nmpc = b.AddNamedSystem("nmpc", EventTriggeredNmpc.from_scenario(s, mode=mode, nmpc=fake))
    ch = b.AddNamedSystem("plan_channel", PlanChannel(s.comm, seed=s.seed, period=nmpc.period,
                                                      n_lambda=nmpc.n_lambda, payload_weight=payload_weight,
                                                      message_period=nmpc.message_period))
    b.Connect(nmpc.GetOutputPort("plan"), ch.GetInputPort("plan"))
    b.Connect(b.AddSystem(_Drifting(ref_state(s), speed)).get_output_port(), nmpc.GetInputPort("payload_state"))
    if s.nmpc.robust:
        b.Connect(ch.GetOutputPort("received_plan"), nmpc.GetInputPort("team_plan"))
        for name, n in (("estimate_std", 18), ("disturbance_estimate", 6)):
            b.Connect(b.AddSystem(ConstantVectorSource(np.zeros(n))).get_output_port(), nmpc.GetInputPort(name))
    return Simulator(b.Build()), nmpc, ch


@pytest.mark.parametrize("robust", [False, True])
def test_a_lost_plan_is_sent_again_without_a_solve(robust):
    """The first plan (t = 0) is lost. Robust: the acknowledgement shows it at the next check, the
    plan goes again at 0.1 with no new solve and the team applies it from then (stage 1 at 0.15:
    the fake tags M_y with the stage); the corrections between solves then go as messages, one a
    check. The paper's scheme: the team hovers until a later solve gets through."""
    sim, nmpc, ch, fake = _robust_loop(robust)
    sim.AdvanceTo(0.15)
    ctx = sim.get_context()
    stats = nmpc.get_statistics(nmpc.GetMyContextFromRoot(ctx))
    team = ch.GetOutputPort("wrench").Eval(ch.GetMyContextFromRoot(ctx))
    assert stats["nmpc_solves"] == len(fake.calls) == 1
    if robust:
        assert stats["messages_resent"] == 1 and stats["losses_seen"] == 1 and stats["messages_sent"] == 2
        assert stats["message_times"] == pytest.approx([0.1])
        assert team[4] == 1.0  # the plan's stage 1
        sim.AdvanceTo(0.35)  # k = 2 (a correction) lost, k = 3 delivered: no plan lost, none resent
        stats = nmpc.get_statistics(nmpc.GetMyContextFromRoot(sim.get_context()))
        assert stats["nmpc_solves"] == 1 and stats["messages_resent"] == 1 and stats["losses_seen"] == 2
        assert stats["message_times"] == pytest.approx([0.1, 0.2, 0.3])
    else:
        assert stats["messages_resent"] == 0 and stats["losses_seen"] == 0
        assert team[4] == 0.0  # hover: nothing received


@pytest.mark.parametrize("robust", [False, True])
def test_sigma_does_not_hold_back_a_plan_the_team_never_received(robust):
    """The payload drifts off the fake's plan (0.5 m/s), the first plan is lost. Robust: at 0.1 s
    the deviation is over the bound and the team holds no plan, so the NMPC solves there although
    σ = 2 steps have not passed. The paper's scheme: the next solve is at σ (0.2 s)."""
    sim, nmpc, ch, fake = _robust_loop(robust, speed=0.5)
    assert load_scenario("hover").trigger.sigma == 2  # the medium preset
    sim.AdvanceTo(0.15)
    stats = nmpc.get_statistics(nmpc.GetMyContextFromRoot(sim.get_context()))
    steps = [(round(r["t"] / H), r["cause"]) for r in stats["solves"]]
    assert steps == ([(0, "first"), (1, "threshold")] if robust else [(0, "first")])


@pytest.mark.parametrize("robust", [False, True])
def test_a_lost_plan_goes_again_between_checks(robust):
    """resend_substeps = 10: the first plan (t = 0, lost) goes again at 0.01 s and, while lost
    (draws of their own), at each 0.01 s after, until the team holds it: without a new solve and
    before the check at 0.1. The paper's scheme sends at its checks only."""
    sim, nmpc, ch, fake = _robust_loop(robust, substeps=10)
    step = H / 10
    assert nmpc.message_period == pytest.approx(step if robust else H)
    first = next(j for j in range(1, 10) if not message_lost_between(COMM, SEED, j * step, step))
    sim.AdvanceTo((first + 0.5) * step)
    ctx = sim.get_context()
    stats = nmpc.get_statistics(nmpc.GetMyContextFromRoot(ctx))
    team = ch.GetOutputPort("received_plan").Eval(ch.GetMyContextFromRoot(ctx))
    assert stats["nmpc_solves"] == len(fake.calls) == 1
    if not robust:
        assert team is None and stats["messages_sent"] == 1
        return
    assert stats["message_times"] == pytest.approx([j * step for j in range(1, first + 1)])
    assert stats["messages_resent"] == first and stats["losses_seen"] == first
    assert team is not None and sent_time(team) == pytest.approx(first * step) and team.t0 == 0.0


def test_the_team_applies_what_the_nmpc_records_but_between_a_loss_and_its_resend():
    """Robust, resend_substeps = 10, the payload drifting off the plan (a correction at every
    check): over 2 s the NMPC's ``expected_wrench`` (its record of what the team applies: the
    plans and corrections it holds as delivered) equals the team's ``wrench`` at every sample,
    except within one substep after a lost message, which the NMPC learns of at its next substep
    (docs/robust.md, "Seed 3 of comm-loss")."""
    sim, nmpc, ch, fake = _robust_loop(True, speed=0.1, substeps=10, tag=False)
    step = H / 10

    def lost_at(tau):  # the loss draw of a message sent at tau (a check's, or a substep's own)
        k = round(tau / H)
        return message_lost(COMM, SEED, tau, H) if abs(tau - k * H) < 1e-9 else message_lost_between(COMM, SEED, tau, step)

    bad = []
    for t in np.arange(1, 401) * 0.005:
        sim.AdvanceTo(t)
        ctx = sim.get_context()
        team = ch.GetOutputPort("wrench").Eval(ch.GetMyContextFromRoot(ctx))
        expected = nmpc.GetOutputPort("expected_wrench").Eval(nmpc.GetMyContextFromRoot(ctx))
        if not np.allclose(team, expected, rtol=0.0, atol=1e-12):
            bad.append(t)
    stats = nmpc.get_statistics(nmpc.GetMyContextFromRoot(sim.get_context()))
    assert stats["losses_seen"] >= 5 and stats["ancillary_corrections"] >= 5  # the case under test happened
    assert bad, "no lost message changed what the team applied"
    for t in bad:  # each inside the substep after a message that was lost
        tau = math.floor(t / step + 1e-9) * step
        if abs(t - tau) < 1e-9:
            tau -= step
        assert lost_at(tau), f"t = {t:.3f}: the team's wrench differs from the NMPC's record"


class _ArrivalFake(FakeNmpc):
    """The fake NMPC of a robust run under a [comm] delay of 0.2 s (``PayloadNmpc`` sets these
    from ``Scenario.plan_arrival_delay``): every channel of the first 2 stages committed."""

    arrival_delay = 0.2
    arrival_stages = 2
    committed_stages = 2


@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_under_a_comm_delay_the_nmpc_commits_what_the_team_applies_before_its_plan_arrives(loss):
    """Robust periodic NMPC, [comm] delay 0.2 s: the team applies each plan 0.2 s after its solve.
    The NMPC's record of what the team applies (``expected_wrench``) is the channel's output at
    every 5 ms over 2 s, and each solve's ``u_committed`` (its first two stages, every channel) is
    what the team then applies: the plans sent before, not the one being solved. With loss 0.3 a
    lost plan is followed by the next solve's before it is due; the acknowledgement must still
    find it (it did not: the record kept plans the team never had, up to 0.83 N off). Each plan
    goes twice (``[trigger] repeat_plans``: again 0.01 s after its solve): the team misses a plan
    only when both copies are lost."""
    s = load_scenario("hover")
    s = s.replace(comm=CommParams(delay=0.2, loss_probability=loss), seed=SEED,
                  nmpc=dataclasses.replace(s.nmpc, robust=True))
    assert s.plan_arrival_delay == 0.2
    fake = _ArrivalFake(s)
    sim, nmpc, ch = _loop(s, fake, mode="periodic", payload_weight=s.system.payload_mass * s.system.gravity)
    step = H / s.trigger.resend_substeps
    # (sent, lost) of each copy: the solve's at k h, the repeat's one step later (none without loss)
    copies = [[(k * H, message_lost(s.comm, SEED, k * H, H))] +
              ([(k * H + step, message_lost_between(s.comm, SEED, k * H + step, step))] if loss else [])
              for k in range(20)]
    team, bad, held = {}, [], {}
    for i in range(1, 401):
        t = i * 0.005
        sim.AdvanceTo(t)
        ctx = sim.get_context()
        c = ch.GetMyContextFromRoot(ctx)
        team[i] = np.concatenate([ch.GetOutputPort("wrench").Eval(c), ch.GetOutputPort("lambda").Eval(c)])
        got = ch.GetOutputPort("received_plan").Eval(c)
        held[i] = None if got is None else round(float(got.t0) / H)
        expected = nmpc.GetOutputPort("expected_wrench").Eval(nmpc.GetMyContextFromRoot(ctx))
        if not np.array_equal(expected, team[i][:6]):
            bad.append(i)
    # Only at the instant a lost copy is due while no earlier copy of its plan got through (the
    # update there, which finds it lost, not yet run).
    due_lost = sorted(round((t_s + 0.2) / 0.005) for cs in copies for j, (t_s, lost) in enumerate(cs)
                      if all(lo for _, lo in cs[:j + 1]) and t_s + 0.2 <= 2.0 + 1e-9)
    assert bad == due_lost, [0.005 * i for i in bad]
    # The team holds plan k from its first copy that got through, unless both were lost.
    arrives = [round((next(t_s for t_s, lo in cs if not lo) + 0.2) / 0.005) if any(not lo for _, lo in cs) else None
               for cs in copies]
    asserted = 0
    for k, i in enumerate(arrives[:17]):
        if i is not None and not any(j is not None and j <= i for j in arrives[k + 1:]):  # not superseded
            assert held[i] == k, f"plan {k}: the team holds {held[i]} at {0.005 * i:.3f} s"
            assert held[i - 1] != k, f"plan {k} held before its first surviving copy arrived"
            asserted += 1
    assert asserted >= 12
    assert len(fake.requests) == 20
    stats = nmpc.get_statistics(nmpc.GetMyContextFromRoot(sim.get_context()))
    n_lost = sum(lo for cs in copies for t_s, lo in cs if t_s + 0.2 <= 2.0 + 1e-9)
    assert stats["losses_seen"] == n_lost and (n_lost >= 3 if loss else not n_lost)
    assert (sum(all(lo for _, lo in cs) for cs in copies) < sum(cs[0][1] for cs in copies)) if loss else True
    checked = 0
    for req in fake.requests:
        assert req.u_committed.shape == (2, 6 + fake.n_lambda)
        if any(lo and req.t - 0.2 < t_s < req.t for cs in copies for t_s, lo in cs):
            continue  # a copy sent before this solve and lost is not due yet: the NMPC cannot know
        for k in range(2):  # stage k, [t + k dt, t + (k + 1) dt): the team's input at each 5 ms
            i0 = round((req.t + k * 0.1) / 0.005)
            if i0 >= 1 and i0 + 19 in team:
                checked += 1
                mean = np.mean([team[i] for i in range(i0, i0 + 20)], axis=0)
                np.testing.assert_allclose(req.u_committed[k], mean, rtol=0, atol=1e-12,
                                           err_msg=f"solve at {req.t:.1f}, stage {k}")
    assert checked >= (20 if not loss else 8)
    if not loss:  # each plan reaches the team 0.2 s after its solve: call c's stage 2 at t_c + 0.2
        np.testing.assert_array_equal(team[round(0.25 / 0.005)][3:5], [0.0, 2.0])


@pytest.mark.parametrize("delay, loss, substeps, repeat, robust, on", [
    (0.2, 0.3, 10, True, True, True),
    (0.0, 0.3, 10, True, True, False),   # no delay: a loss is known at the next step
    (0.005, 0.3, 10, True, True, False),  # a delay within one step (0.01 s): known there already
    (0.2, 0.0, 10, True, True, False),   # nothing is lost
    (0.2, 0.3, 1, True, True, False),    # no steps between checks
    (0.2, 0.3, 10, False, True, False),  # [trigger] repeat_plans = false
    (0.2, 0.3, 10, True, False, False),  # the paper's scheme: no acknowledgement at all
])
def test_plans_go_twice_only_on_a_lossy_delayed_link_with_steps_between_checks(delay, loss, substeps, repeat,
                                                                               robust, on):
    from drake_etnmpc.nmpc.et_params import EtNmpcParams

    s = load_scenario("hover")
    s = s.replace(comm=CommParams(delay=delay, loss_probability=loss),
                  trigger=dataclasses.replace(s.trigger, resend_substeps=substeps, repeat_plans=repeat),
                  nmpc=dataclasses.replace(s.nmpc, robust=robust))
    assert EtNmpcParams.from_scenario(s).ack_repeat is on


def test_a_message_without_a_correction_ends_the_held_one_in_the_record_and_a_lost_plan_does_not():
    """The team applies its newest message: a plan again (a copy, a resend) ends a correction it
    holds, so the record ends it at that send time; a lost plan ends nothing, so its end entry
    leaves the record when the loss is found (it stayed: the record dropped a correction the team
    still applied, found by review under a 0.05 s delay)."""
    from drake_etnmpc.nmpc.acknowledged import AcknowledgedLink
    from drake_etnmpc.nmpc.et_nmpc import NmpcRunState

    class P:
        horizon, t0 = 20, 0.0

    link = AcknowledgedLink(0.05, 6, 1.0, period=0.1)
    fb = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    s = NmpcRunState(plan=P(), message=P(), correction_log=((0.33, fb),), offset_log=((0.33, fb * 0),))
    out = link.send(s, 0.36, True)  # the plan again while the correction of 0.33 is held
    assert [e[0] for e in out.correction_log] == [0.33, 0.36] and not out.correction_log[-1][1].any()
    assert [e[0] for e in out.offset_log] == [0.33, 0.36]
    assert link.send(s, 0.45, True).correction_log == s.correction_log  # no longer held at 0.45
    # A plan at 0.4 that ended the correction (its end entry at 0.4) is found lost at 0.45.
    plan = P()
    plan.t0 = 0.4
    zero = np.zeros(6)
    lost = NmpcRunState(plan=plan, message=plan, history=(plan,), correction_log=((0.33, fb), (0.4, zero)),
                        offset_log=((0.33, fb * 0), (0.4, zero)))
    after, resend = link.acknowledge(lost, None, 0.45)
    assert resend and after.losses_seen == 1 and [e[0] for e in after.correction_log] == [0.33]


def test_history_is_trimmed_by_time_not_by_count():
    """What the NMPC keeps to reconstruct the team's input: every message of the last ``span``
    seconds and the one in use at its start, however many resends the window holds (a count of
    five dropped that one after four resends)."""
    from drake_etnmpc.nmpc.broadcast import PlanMessage, trimmed_history

    class P:
        def __init__(self, t0):
            self.t0 = t0

    plans = [P(0.0), P(0.1), P(0.3)]
    resends = [PlanMessage(plans[1], 0.1 + 0.01 * j) for j in range(1, 5)]
    history = (plans[0], plans[1], *resends, plans[2])
    kept = trimmed_history(history, 0.3, 0.25)  # the window [0.05, 0.3]: plan 0.0 was in use at 0.05
    assert kept == history
    kept = trimmed_history(history, 0.4, 0.25)  # [0.15, 0.4]: the last resend (0.14) in use at 0.15
    assert kept == (resends[-1], plans[2])
    assert trimmed_history(history, 10.0, 0.25) == (plans[2],)  # the one in use, however old
    assert trimmed_history((), 1.0, 0.25) == ()


def test_an_nmpc_built_for_another_arrival_delay_is_refused():
    s = load_scenario("hover")
    s = s.replace(comm=CommParams(delay=0.2), nmpc=dataclasses.replace(s.nmpc, robust=True))
    with pytest.raises(ValueError, match="0.0 s late.*0.2 s"):
        EventTriggeredNmpc.from_scenario(s, nmpc=FakeNmpc(s))
