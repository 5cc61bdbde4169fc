"""EventTriggeredNmpc: the payload NMPC run by the event trigger (DESIGN.md section 3.2).

The plan lives in abstract state, set by a periodic unrestricted update that checks the trigger
(:mod:`~drake_etnmpc.nmpc.trigger`) and, when it fires, asks the NMPC for a new plan through
:class:`~drake_etnmpc.nmpc.interface.SolveRequest`; the outputs are the plan's zero-order-hold
input and prediction, from state and time only (no direct feedthrough, no algebraic loop, no
solve in an output). docs/nmpc.md, "The event-triggered system", says what a check does under
the input delay, the cable lag and the ancillary feedback.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer

from drake_etnmpc.config.scenario import Scenario
from drake_etnmpc.control.allocation import allocation_matrices
from drake_etnmpc.control.reference import make_reference
from drake_etnmpc.core.rotations import quat_to_rot
from drake_etnmpc.core.shared_value import SharedWhenCopied
from drake_etnmpc.core.state import RIGID_BODY_STATE_SIZE
from drake_etnmpc.nmpc.acknowledged import AcknowledgedLink
from drake_etnmpc.nmpc.ancillary import AncillaryFeedback
from drake_etnmpc.nmpc.broadcast import (WRENCH_SIZE, Broadcast, LeadPlan, frozen_plan, sent_time, trimmed_history,
                                         with_correction_ended)
from drake_etnmpc.nmpc.ekf import DISTURBANCE_SIZE, ERROR_SIZE
from drake_etnmpc.nmpc.et_params import EtNmpcParams
from drake_etnmpc.nmpc.interface import NmpcInterface, SolveRecord, SolveRequest
from drake_etnmpc.nmpc.payload_nmpc import PayloadNmpc
from drake_etnmpc.nmpc.trigger import GROW_BACK_FACTOR, next_horizon, predicted_errors, should_trigger, trigger_error

__all__ = ["EventTriggeredNmpc", "EtNmpcParams", "NmpcRunState", "MODES", "compensated_disturbance"]

MODES = ("event", "periodic")
STATE_SIZE = RIGID_BODY_STATE_SIZE  # the payload state [p, q, v, Ω] (DESIGN.md 3.1)
# Tolerance (in steps) for converting times to step counts: sample times such
# as 0.30000000000000004 must count as step 3.
_STEP_TOL = 1e-6


@dataclass(frozen=True)
class NmpcRunState(SharedWhenCopied):
    """The abstract state of :class:`EventTriggeredNmpc` (immutable, replaced on change).

    Attributes:
        plan: the current plan (``None`` before the first successful solve).
        plan_step: ``k_j``, the trigger step at which ``plan`` was computed.
        plan_errors: ``e*(k_j + i|k_j)``, i = 0..H, of ``plan`` against the
            reference (weighted norm of the trigger).
        records: every solve attempt, oldest first.
        checks: trigger evaluations so far.
        solves, failures, messages_sent, floats_sent: counters (see
            :meth:`EventTriggeredNmpc.get_statistics`).
    """

    plan: object = None
    plan_step: int | None = None
    plan_errors: np.ndarray | None = None
    records: tuple = ()
    checks: int = 0
    solves: int = 0
    failures: int = 0
    messages_sent: int = 0
    floats_sent: int = 0
    history: tuple = ()
    #: Cable-lag state (``nmpc.CableLag``: ``[f_x, f_y, f'_x, f'_y, ...]``) of the horizontal
    #: force the payload receives, propagated from the inputs sent (None without a lag model).
    lag_state: np.ndarray | None = None
    #: The lag state under the current plan's inputs alone (without the ancillary feedback),
    #: from the lag state at its solve; what the plan predicts for the cables.
    plan_lag_state: np.ndarray | None = None
    #: The ancillary wrench correction (6,) held since the last check (None: none).
    feedback: np.ndarray | None = None
    #: The ancillary corrections sent lately, ``((t_k, ΔF (6,)), ...)`` oldest first: what
    #: the payload receives ``L`` later under the input-delay model.
    correction_log: tuple = ()
    #: Robust variant: the disturbance estimate (6,) the current plan was solved with, and the
    #: offset parts ``((t_k, −ΔF̂_d (6,)), ...)`` of the corrections in ``correction_log``.
    plan_disturbance: np.ndarray | None = None
    offset_log: tuple = ()
    #: Checks that set an ancillary correction, and the largest |ΔF| (N) among them.
    corrections: int = 0
    corrections_limited: int = 0
    correction_max_n: float = 0.0
    #: The message last on the ``plan`` port: the plan, or a ``broadcast.PlanMessage`` (no solve).
    message: object = None
    #: Acknowledged channel: messages found lost; times of the messages without a solve, of resends.
    losses_seen: int = 0
    message_times: tuple = ()
    resent_times: tuple = ()


@dataclass(frozen=True)
class _Check:
    """One trigger check at ``t = k h``: the measurement (robust: the estimate) against the plan's
    prediction."""

    t: float
    k: int
    x_meas: np.ndarray
    m: int  # steps since the plan's solve, -1 without a plan
    x_pred: np.ndarray | None
    error: float  # ‖ξ ⊖ ξ*‖_W, nan without a plan
    bound: float  # α‖ξ‖_W + β (robust: + κ σ_W), nan without a plan
    std: np.ndarray | None = None  # robust: the estimate's standard deviations (18,)
    disturbance: np.ndarray | None = None  # robust: the disturbance estimate (6,)


@dataclass(frozen=True)
class _Decision:
    """A solve to make: why, with which horizon, and whether the reference ahead is admissible."""

    cause: str
    horizon: int
    admissible: bool


def compensated_disturbance(disturbance, threshold: float) -> np.ndarray:
    """The robust variant's disturbance ``[F_d, M_d]`` (6,) the NMPC compensates: the force
    estimate scaled by ``clip(‖F̂_d‖ / threshold − 1, 0, 1)`` (none below ``threshold``, all from
    twice it; continuous), the moment as estimated. Below the threshold the force estimate is what
    the cable layer's own transients leave in it (docs/robust.md); ``threshold = 0``: all of it."""
    d = np.array(disturbance, dtype=float)
    if threshold > 0.0:
        d[:3] *= min(max(float(np.linalg.norm(d[:3])) / threshold - 1.0, 0.0), 1.0)
    return d


def _entry_time(entry) -> float:
    """The time of a ``(t_k, ΔF)`` entry of the correction and offset logs."""
    return entry[0]


def _steps(duration: float, h: float) -> int:
    """Whole steps of ``h`` in ``duration``, robust to round-off."""
    return int(math.floor(duration / h + _STEP_TOL))


class EventTriggeredNmpc(LeafSystem):
    """Payload NMPC, solved on events (the paper's method) or every step (baseline).

    .. pydrake_system::

        name: EventTriggeredNmpc
        input_ports:
        - payload_state
        - estimate_std (robust)
        - disturbance_estimate (robust)
        output_ports:
        - wrench
        - lambda
        - predicted_state
        - plan

    Ports:
        payload_state (13): measured payload state ``[p (m), q wxyz,
            v world (m/s), Ω body (rad/s)]`` (robust: the estimate); read only in the update event.
        estimate_std (18), disturbance_estimate (6): robust variant only
            (``params.robust``): the estimator's standard deviations (the trigger's bound grows by
            ``κ σ_W``) and ``[F_d, M_d]`` (the offset-free prediction and the feedback's offset);
            read only in the update event.
        wrench (6): the plan's input at the context time (zero-order hold),
            ``[F world (N), M body (N m)]``, the total cable wrench on the
            payload (plus the held ancillary correction, when on).
        lambda (3N−6): the plan's null-space coefficients at the context time.
        predicted_state (13): the plan's predicted payload state ξ*(t|k_j).
        plan (abstract): the current plan as broadcast (``None`` before the
            first successful solve), from state only; what a communication
            channel carries to the team (``faults.PlanChannel``, the ``[comm]``
            fault).

    Before the first successful solve the outputs are the hover wrench
    ``[m_L g e3, 0]``, λ = 0 and the reference state at the context time.

    State: one abstract value, a :class:`NmpcRunState`. The periodic unrestricted update
    every ``h`` seconds (``trigger.period``, or the NMPC's ``dt`` when that is 0; offset 0)
    runs, at step ``k = t / h``: :meth:`_propagate_lag`, :meth:`_measure`, :meth:`_check`,
    :meth:`_decide` (``mode="event"``: :func:`~drake_etnmpc.nmpc.trigger.should_trigger` and
    :func:`~drake_etnmpc.nmpc.trigger.next_horizon`; ``mode="periodic"``: a solve every step
    with the fixed horizon ``max_horizon``), then either :meth:`_request` and
    :meth:`_solve_and_record` or, without a solve, the ancillary correction. A rejected plan
    (``success`` False or non-finite) is recorded and counted as a failure; the previous plan
    stays in use with its ``k_j`` and horizon, so the trigger tries again at the next check.
    Statistics come out of a context with :meth:`get_statistics`.

    Timing (drake 1.51 event order, checked in the tests): the update at
    ``t_k = k h`` runs at the start of the step from ``t_k``. Discrete updates
    of other systems at the same instant (the quadrotor controllers' ZOH) run
    after all unrestricted updates and already see the new plan; other
    unrestricted updates at ``t_k`` and publish events at ``t_k`` (loggers, at
    the end of the step that reaches ``t_k``) still see the previous one.

    Args:
        params: what the system takes of the scenario (:class:`EtNmpcParams`).
        nmpc: the NMPC (:class:`~drake_etnmpc.nmpc.interface.NmpcInterface`).
        mode: ``"event"`` or ``"periodic"``.
        grow_factor: drift ratio above which a threshold trigger resets the
            horizon to ``nmpc.max_horizon`` (see :mod:`drake_etnmpc.nmpc.trigger`).
    """

    def __init__(self, params: EtNmpcParams, nmpc: NmpcInterface, *, mode: str = "event",
                 grow_factor: float = GROW_BACK_FACTOR):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"mode = {mode!r}: must be one of {MODES}")
        if not isinstance(nmpc, NmpcInterface):
            raise TypeError(f"nmpc: a {type(nmpc).__name__}, an NmpcInterface (drake_etnmpc.nmpc.interface) "
                            "expected")
        self._params = params
        self._nmpc = nmpc
        self._mode = mode
        self._trigger = params.trigger
        self._grow_factor = float(grow_factor)
        self._dt = float(nmpc.dt)
        self._period = float(params.trigger.period) if params.trigger.period > 0 else self._dt
        self._n_lambda = int(nmpc.n_lambda)
        self._max_horizon = int(nmpc.max_horizon)
        self._min_horizon = min(int(params.nmpc.horizon_min), self._max_horizon)
        self._reference = make_reference(params.reference)
        # The lower layer as the NMPC models it. Input delay L: the delayed channels of the
        # outputs lead the plan by L, and each request carries the inputs the payload receives
        # over its first stages (already sent) as committed. Cable lag: the lag state is
        # propagated here from what was sent and handed to each request.
        self._lead = float(nmpc.input_delay)
        # Robust under a [comm] delay: a plan reaches the team that late, so the stages before
        # it arrives run on the plans sent before (committed, every channel).
        self._arrival = float(nmpc.arrival_delay)
        modelled = params.ack_delay or 0.0
        if abs(self._arrival - modelled) > 1e-12:
            raise ValueError(f"nmpc: built for plans that reach the team {self._arrival} s late, the "
                             f"channel's delay the NMPC models is {modelled} s (build it from the same scenario)")
        self._n_committed = int(nmpc.committed_stages) if self._lead > 0 or self._arrival > 0 else 0
        if self._arrival > 0 and nmpc.cable_lag is not None:
            raise ValueError("nmpc: a cable-lag model is not propagated with a plan arrival delay (use "
                             "input_delay; config.loading.check_delay_modelled)")
        mask = nmpc.delayed_channels
        lead_mask = (np.ones(WRENCH_SIZE + self._n_lambda, dtype=bool) if mask is None
                     else np.asarray(mask, dtype=bool).copy())
        self._lag = nmpc.cable_lag
        # Messages kept to reconstruct what was sent over the last L + D + dt seconds (u_prev, the
        # earliest need, reaches that far back), and a period more as a margin.
        self._history_span = self._lead + self._arrival + self._dt + self._period
        self._broadcast = Broadcast(np.concatenate([params.hover_wrench, np.zeros(self._n_lambda)]),
                                    self._period, self._lead, lead_mask, self._arrival)
        self._ancillary = None
        if params.trigger.ancillary:
            if self._lead and not (lead_mask[0] and lead_mask[1] and not lead_mask[2]):
                raise ValueError("[trigger] ancillary = true: the NMPC's delayed channels must be F_x and "
                                 "F_y, not F_z")
            q_scale = params.trigger.robust_q_scale if params.robust else params.trigger.ancillary_q_scale
            self._ancillary = AncillaryFeedback(params.payload_mass, params.nmpc, self._period, q_scale,
                                                lag=self._lag, delay=self._lead)
            self._alloc = allocation_matrices(params.attachments)
            # The corrections kept: the history's span, and the feedback's own past.
            self._log_span = max(self._history_span, (self._ancillary.n_past + 2) * self._period)

        self._state_index = self.DeclareAbstractState(AbstractValue.Make(NmpcRunState()))
        self._payload_state_port = self.DeclareVectorInputPort("payload_state", STATE_SIZE)
        self._link = None
        if params.ack_delay is not None:  # the team's acknowledgement (faults.PlanChannel received_plan)
            self._link = AcknowledgedLink(params.ack_delay, self._n_lambda, self._history_span,
                                          repeat=params.ack_repeat, period=self._period)
            self._team_plan_port = self.DeclareAbstractInputPort("team_plan", AbstractValue.Make(None))
        self._robust = params.robust
        if self._robust:
            self._std_port = self.DeclareVectorInputPort("estimate_std", ERROR_SIZE)
            self._disturbance_port = self.DeclareVectorInputPort("disturbance_estimate", DISTURBANCE_SIZE)
        prereqs = {self.time_ticket(), self.abstract_state_ticket(self._state_index)}
        # The input sent at the context's time ([F, M, λ], ancillary correction included),
        # computed once for both the wrench and the lambda outputs.
        self._sent_cache = self.DeclareCacheEntry(
            "sent_input", ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(WRENCH_SIZE + self._n_lambda)),
                                        calc=self._calc_sent), prereqs)
        self._wrench_port = self.DeclareVectorOutputPort(
            "wrench", WRENCH_SIZE, self.CalcWrench, prerequisites_of_calc=prereqs)
        self._lambda_port = self.DeclareVectorOutputPort(
            "lambda", self._n_lambda, self.CalcLambda, prerequisites_of_calc=prereqs)
        self._predicted_state_port = self.DeclareVectorOutputPort(
            "predicted_state", STATE_SIZE, self.CalcPredictedState, prerequisites_of_calc=prereqs)
        if self._robust:  # what the payload is expected to receive: the estimator's input
            self._expected_port = self.DeclareVectorOutputPort(
                "expected_wrench", WRENCH_SIZE, self.CalcExpectedWrench, prerequisites_of_calc=prereqs)
        self._plan_port = self.DeclareAbstractOutputPort(
            "plan", lambda: AbstractValue.Make(None), self.CalcPlan,
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)})
        # On a lossy acknowledged link the update also runs between checks (a lost message again).
        self._substeps = int(params.ack_substeps) if self._link is not None else 1
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.message_period, 0.0, self._update)

    @classmethod
    def from_scenario(cls, scenario: Scenario, *, mode: str = "event", solver: str | None = None,
                      nmpc: NmpcInterface | None = None,
                      grow_factor: float = GROW_BACK_FACTOR) -> "EventTriggeredNmpc":
        """The system for ``scenario`` with ``nmpc``, or a ``PayloadNmpc`` of ``solver`` (default
        the scenario's) when None."""
        if nmpc is None:
            nmpc = PayloadNmpc(scenario, solver=solver)
        return cls(EtNmpcParams.from_scenario(scenario), nmpc, mode=mode, grow_factor=grow_factor)

    # ------------------------------------------------------------------ accessors

    def get_payload_state_input_port(self):
        return self._payload_state_port

    def get_wrench_output_port(self):
        return self._wrench_port

    def get_lambda_output_port(self):
        return self._lambda_port

    def get_predicted_state_output_port(self):
        return self._predicted_state_port

    def get_plan_output_port(self):
        return self._plan_port

    @property
    def mode(self) -> str:
        return self._mode

    @property
    def period(self) -> float:
        """Trigger period ``h`` (s)."""
        return self._period

    @property
    def message_period(self) -> float:
        """The step (s) of the ``plan`` output: ``period / EtNmpcParams.ack_substeps``."""
        return self._period / self._substeps

    @property
    def nmpc(self):
        return self._nmpc

    @property
    def n_lambda(self) -> int:
        return self._n_lambda

    @property
    def max_horizon(self) -> int:
        return self._max_horizon

    @property
    def min_horizon(self) -> int:
        return self._min_horizon

    @property
    def feedback(self) -> AncillaryFeedback | None:
        """The feedback between solves (``[trigger] ancillary``, or the robust variant's), or None."""
        return self._ancillary

    # ------------------------------------------------------------------ outputs

    def _run_state(self, context) -> NmpcRunState:
        return context.get_abstract_state(self._state_index).get_value()

    def _calc_sent(self, context, value):
        s = self._run_state(context)
        u = self._broadcast.sent_input(s.plan, context.get_time())
        if s.feedback is not None:
            u[:WRENCH_SIZE] += s.feedback
        value.set_value(u)

    def CalcWrench(self, context, output):
        output.SetFromVector(self._sent_cache.Eval(context)[:WRENCH_SIZE])

    def CalcLambda(self, context, output):
        output.SetFromVector(self._sent_cache.Eval(context)[WRENCH_SIZE:])

    def CalcExpectedWrench(self, context, output):
        """Robust variant: the wrench ``[F, M]`` the NMPC's model expects the payload to receive at
        the context time: what the team applies (plan and feedback, each message from its arrival)
        with its delayed channels as applied ``input_delay`` earlier (with a cable-lag model: as
        applied; the estimator's disturbance then holds the lag's error too)."""
        s = self._run_state(context)
        t = context.get_time()
        output.SetFromVector(self._broadcast.received(s.history, s.correction_log, t, t, samples=1)[:WRENCH_SIZE])

    def CalcPredictedState(self, context, output):
        plan = self._run_state(context).plan
        t = context.get_time()
        if plan is None:
            output.SetFromVector(self._reference.state(t))
        else:
            output.SetFromVector(np.asarray(plan.state_at(t)))

    def CalcPlan(self, context, output):
        s = self._run_state(context)
        output.set_value(s.plan if s.message is None else s.message)

    # ------------------------------------------------------------------ update

    def _update(self, context, state):
        """The check at ``t = k h``: propagate, measure, decide; then solve, or hold the plan."""
        t = context.get_time()
        k = int(round(t / self._period))
        if abs(t / self._period - k) > _STEP_TOL:  # between checks (acknowledged channel only)
            s = self._link.retry(self._run_state(context), self._team_plan_port.Eval(context), t)
            state.get_mutable_abstract_state(self._state_index).set_value(s)
            return
        s, resend = self._run_state(context), False
        if self._link is not None:
            s, resend = self._link.acknowledge(s, self._team_plan_port.Eval(context), t)
        s = self._propagate_lag(s, t)
        check = self._check(s, t, k, *self._measure(context))
        decision = self._decide(s, check, plan_lost=resend)
        if decision is None:
            s = dataclasses.replace(self._with_correction(s, check), checks=s.checks + 1)
        else:
            s = self._solve_and_record(s, check, decision, self._request(s, check, decision))
        if self._link is not None and s.plan is not None and sent_time(s.message) < t - 1e-9:
            s = self._link.send(s, t, resend)  # no new plan went out at this check
        state.get_mutable_abstract_state(self._state_index).set_value(s)

    def _propagate_lag(self, s: NmpcRunState, t: float) -> NmpcRunState:
        """``s`` with the lag state at ``t``, propagated from the input sent over ``[t - h, t)``
        (and the plan's own lag state, without the ancillary correction); ``s`` without a lag."""
        if self._lag is None:
            return s
        if s.lag_state is None:  # at rest under the hover wrench
            lag = plan_lag = self._lag.steady(self._broadcast.idle_input[:2])
        else:
            u = self._broadcast.sent_input(s.plan, t - 0.5 * self._period)[:2]
            plan_lag = self._lag.propagate(s.plan_lag_state, u, self._period)
            if s.feedback is not None:
                u = u + s.feedback[:2]
            lag = self._lag.propagate(s.lag_state, u, self._period)
        lag.flags.writeable = False
        plan_lag.flags.writeable = False
        return dataclasses.replace(s, lag_state=lag, plan_lag_state=plan_lag)

    def _measure(self, context) -> tuple:
        """``(x (13,), std, disturbance)``: the payload state the trigger and the solve use (the
        measurement; robust: the estimate), and the estimate's standard deviations (18,) and
        disturbance (6,) (None unless robust)."""
        x = np.asarray(self._payload_state_port.Eval(context), dtype=float).copy()
        if not self._robust:
            return x, None, None
        d = compensated_disturbance(self._disturbance_port.Eval(context), self._params.nmpc.disturbance_threshold)
        return x, np.asarray(self._std_port.Eval(context), dtype=float).copy(), d

    def _check(self, s: NmpcRunState, t: float, k: int, x_meas: np.ndarray, std=None, disturbance=None) -> _Check:
        """The measurement against the plan's prediction ``ξ*(k|k_j)`` (eq. 16's two sides; robust:
        the bound grows with the estimate's uncertainty, ``trigger.trigger_error``)."""
        if s.plan is None:
            return _Check(t=t, k=k, x_meas=x_meas, m=-1, x_pred=None, error=math.nan, bound=math.nan, std=std,
                          disturbance=disturbance)
        x_pred = np.asarray(s.plan.state_at(t), dtype=float)
        error, bound = trigger_error(x_meas, x_pred, self._trigger, std)
        return _Check(t=t, k=k, x_meas=x_meas, m=k - s.plan_step, x_pred=x_pred, error=error, bound=bound, std=std,
                      disturbance=disturbance)

    def _decide(self, s: NmpcRunState, c: _Check, plan_lost: bool = False) -> _Decision | None:
        """Whether to solve (None: hold the plan), and the cause and horizon of the solve; σ does
        not hold back a plan the team never received (``plan_lost``: it has not been in use)."""
        has_plan = s.plan is not None
        if self._mode == "periodic":  # DESIGN's baseline: fixed horizon, the NMPC's own QPs
            return _Decision("periodic" if has_plan else "first", self._max_horizon, True)
        # The plan is used up when it has no fresh input left to send (the lead L: L earlier).
        # Robust (keep_lookahead, docs/robust.md "Look-ahead"): the full horizon, N_min stages ahead.
        keep, N_steps = self._robust and self._trigger.keep_lookahead, 0
        if has_plan:
            N_steps = max(1, _steps(s.plan.horizon * s.plan.dt - self._lead - self._arrival, self._period)
                          - (_steps(self._min_horizon * s.plan.dt, self._period) if keep else 0))
        fire, cause = should_trigger(c.k, s.plan_step, N_steps, c.x_meas, c.x_pred, self._trigger, c.std,
                                     errors=(c.error, c.bound) if c.x_pred is not None else None)
        if not fire and plan_lost and c.error > c.bound:
            fire, cause = True, "threshold"
        if not fire:
            return None
        admissible = bool(self._nmpc.reference_admissible(c.t, self._max_horizon))
        if not has_plan:
            return _Decision(cause, self._max_horizon, admissible)
        horizon = next_horizon(
            int(s.plan.horizon), _steps(c.m * self._period, s.plan.dt), s.plan_errors,
            epsilon=self._trigger.epsilon, N_min=self._min_horizon, N_max=self._max_horizon, cause=cause,
            drift_ratio=c.error / c.bound if c.bound > 0 else math.inf, grow_factor=self._grow_factor,
            admissible=admissible)
        return _Decision(cause, self._max_horizon if keep else horizon, admissible)

    def _request(self, s: NmpcRunState, c: _Check, d: _Decision) -> SolveRequest:
        """The request of this solve: the measured state, what the payload received over the
        last step, the inputs already sent for the first stages (input delay), the lag state
        (cable lag), and more QPs where the reference ahead is not admissible."""
        t, hist, log = c.t, s.history, s.correction_log
        received = self._broadcast.received
        u_committed = None
        if self._n_committed:
            u_committed = np.array([received(hist, log, t + i * self._dt, t + (i + 1) * self._dt)
                                    for i in range(self._n_committed)])
        return SolveRequest(
            t=t, x0=c.x_meas, horizon=d.horizon, u_prev=received(hist, log, t - self._dt, t),
            u_committed=u_committed, lag_state=s.lag_state if self._lag is not None else None,
            sqp_iterations=None if d.admissible else self._trigger.constrained_sqp_iterations,
            disturbance=c.disturbance)

    def _solve_and_record(self, s: NmpcRunState, c: _Check, d: _Decision, request: SolveRequest) -> NmpcRunState:
        """Solve ``request``; keep the plan if accepted (else the previous one and its feedback)."""
        wall0 = time.perf_counter()
        plan = self._nmpc.solve_request(request)
        wall = time.perf_counter() - wall0
        ok = bool(plan.success) and bool(np.all(np.isfinite(plan.states))) and bool(np.all(np.isfinite(plan.inputs)))
        status = str(plan.status) if (ok or not plan.success) else f"{plan.status} (non-finite plan)"
        record = SolveRecord(
            t=float(c.t), step=c.k, cause=d.cause, horizon=int(d.horizon),
            solve_time_s=float(plan.solve_time_s), wall_time_s=float(wall), success=ok, status=status,
            iterations=int(plan.iterations), cost=float(plan.cost) if plan.cost is not None else math.nan,
            steps_since_last=int(c.m), error=float(c.error), bound=float(c.bound), constrained=not d.admissible)
        if ok:
            changes = self._accepted(s, plan, c.k, c.disturbance)
            record = dataclasses.replace(record, horizon=int(changes["plan"].horizon))  # what was broadcast
        else:  # the previous plan stays in use, and so does the feedback about it
            changes = dict(failures=s.failures + 1)
            if s.plan is not None:
                s = self._with_correction(s, c)
        changes.update(records=s.records + (record,), checks=s.checks + 1, solves=s.solves + 1)
        return dataclasses.replace(s, **changes)

    def _accepted(self, s: NmpcRunState, plan, k: int, disturbance=None) -> dict:
        """The state changes of a new plan: frozen (and led by ``L``), its predicted errors, the
        broadcast counters, the disturbance it was solved with; the ancillary correction cleared."""
        plan = frozen_plan(plan)
        if self._lead:
            plan = LeadPlan(plan, self._lead, self._broadcast.lead_mask)
        H = int(plan.horizon)
        ref = self._reference.evaluate_many(plan.t0 + plan.dt * np.arange(H + 1)).state()
        errors = predicted_errors(plan.states[: H + 1], ref, self._trigger.weights)
        errors.flags.writeable = False
        changes = dict(plan=plan, message=plan, plan_step=k, plan_errors=errors,
                       history=trimmed_history(s.history + (plan,), float(plan.t0), self._history_span),
                       messages_sent=s.messages_sent + 1,
                       floats_sent=s.floats_sent + H * (WRENCH_SIZE + self._n_lambda),
                       plan_lag_state=s.lag_state, feedback=None, plan_disturbance=disturbance)
        if self._link is not None:  # a correction sent again between checks may still be held at t0
            ended = with_correction_ended(s, float(plan.t0), self._period)
            changes.update(correction_log=ended.correction_log, offset_log=ended.offset_log)
        return changes

    def _with_correction(self, s: NmpcRunState, c: _Check) -> NmpcRunState:
        """``s`` with the ancillary correction to hold from now (unchanged without the feedback).

        Robust variant: plus the offset ``−(F̂_d − F̂_d,plan)`` of the force disturbance estimated
        since the plan's solve, so that between solves the compensation stays offset-free; the
        feedback's own state (the corrections in flight) counts the feedback parts only."""
        if self._ancillary is None:
            return s
        t_now, x_meas, x_pred = c.t, c.x_meas, c.x_pred
        shrink = c.std if self._trigger.feedback_shrink else None
        if self._lag is not None:
            fb = self._ancillary.correction(x_meas, x_pred, lag_state=s.lag_state, plan_lag_state=s.plan_lag_state,
                                            std=shrink)
        else:  # the corrections sent since the plan's solve, newest first (older ones it knows of)
            past = np.zeros((self._ancillary.n_past, 2))
            for i in range(self._ancillary.n_past):
                ti = t_now - (i + 1) * self._period
                if ti >= s.plan.t0 - 1e-9:
                    fb_i = self._broadcast.correction_at(s.correction_log, ti)
                    if fb_i is not None:
                        past[i] = fb_i[:2]
                    off_i = self._broadcast.correction_at(s.offset_log, ti)
                    if off_i is not None:
                        past[i] -= off_i[:2]
            fb = self._ancillary.correction(x_meas, x_pred, past=past, std=shrink)
        offset = None
        if c.disturbance is not None and s.plan_disturbance is not None:
            offset = np.zeros(WRENCH_SIZE)
            offset[:3] = s.plan_disturbance[:3] - c.disturbance[:3]
            fb = fb + offset
        # Scaled down where the commanded cable forces would leave the NMPC's tension bounds.
        fb, scale = self._ancillary.limited(fb, self._broadcast.sent_input(s.plan, t_now), quat_to_rot(x_meas[3:7]),
                                            self._alloc, self._params.nmpc.tension_min,
                                            self._params.nmpc.tension_max)
        fb.flags.writeable = False
        log = trimmed_history(s.correction_log + ((t_now, fb),), t_now, self._log_span, time=_entry_time)
        offsets = s.offset_log if offset is None else trimmed_history(
            s.offset_log + ((t_now, scale * offset),), t_now, self._log_span, time=_entry_time)
        return dataclasses.replace(s, feedback=fb, correction_log=log, offset_log=offsets,
                                   corrections=s.corrections + 1,
                                   corrections_limited=s.corrections_limited + (scale < 1.0),
                                   correction_max_n=max(s.correction_max_n, float(np.linalg.norm(fb[:3]))))

    # ------------------------------------------------------------------ statistics

    def _own_context(self, context):
        try:
            self.ValidateContext(context)
            return context
        except RuntimeError:
            return self.GetMyContextFromRoot(context)

    def get_run_state(self, context) -> NmpcRunState:
        """The :class:`NmpcRunState` in ``context`` (this system's or the root diagram's)."""
        return self._run_state(self._own_context(context))

    def get_plan(self, context):
        """The current plan in ``context`` (``None`` before the first successful solve), as
        broadcast: a :class:`LeadPlan` when the NMPC has an input delay (``input_at`` is what
        to apply at ``t``; ``stage_input_at`` the plan's own stages)."""
        return self.get_run_state(context).plan

    def get_statistics(self, context) -> dict:
        """Solve statistics held in ``context`` (this system's context or the root's).

        Returns:
            A dict with

            * ``solves``: a list of :meth:`SolveRecord.to_dict` dicts, one per
              solve attempt, with ``t, step, cause, horizon, solve_time_s,
              wall_time_s, success, status, iterations, cost,
              steps_since_last, error, bound, constrained``;
            * ``nmpc_solves``: solve attempts (successful or not);
            * ``nmpc_failures``: attempts whose plan was rejected;
            * ``messages_sent``: successful solves (each broadcasts a plan to
              the team) and retransmissions;
            * ``message_times``: the times (s) of the messages sent without a solve (acknowledged
              channel, ``EtNmpcParams.ack_delay``: ancillary corrections, retransmissions);
              ``messages_resent``: those that carried a lost plan again; ``losses_seen``:
              messages found lost;
            * ``floats_sent``: total size of the broadcast plans,
              ``Σ horizon × (6 + n_lambda)``;
            * ``trigger_checks``: trigger evaluations (update events);
            * ``ancillary_corrections``, ``ancillary_max_correction_n``: checks that
              set an ancillary correction and its largest ``|ΔF|`` (N), 0 without
              the feedback; ``ancillary_limited``: corrections scaled down for the
              tension bounds;
            * ``mode``, ``period_s``, ``max_horizon``, ``min_horizon``.
        """
        s = self.get_run_state(context)
        return {
            "solves": [r.to_dict() for r in s.records],
            "nmpc_solves": s.solves,
            "nmpc_failures": s.failures,
            "messages_sent": s.messages_sent,
            "floats_sent": s.floats_sent,
            "messages_resent": len(s.resent_times),
            "message_times": list(s.message_times),
            "losses_seen": s.losses_seen,
            "trigger_checks": s.checks,
            "ancillary_corrections": s.corrections,
            "ancillary_max_correction_n": s.correction_max_n,
            "ancillary_limited": s.corrections_limited,
            "mode": self._mode,
            "period_s": self._period,
            "max_horizon": self._max_horizon,
            "min_horizon": self._min_horizon,
        }
