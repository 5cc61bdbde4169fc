"""EventTriggeredNmpc: the payload NMPC run by the event trigger (DESIGN.md section 3.2).

The system holds the current plan in abstract state. A periodic unrestricted
update every ``h`` seconds (``h = scenario.trigger.period``, or ``nmpc.dt``
when that is 0; offset 0) evaluates the trigger of :mod:`drake_etnmpc.nmpc.trigger`
and, when it fires, solves the NMPC from the measured payload state. Between
solves the stored plan is applied open loop: the outputs are the plan's
zero-order-hold input and its predicted state at the context time, computed
from state and time only. No output depends on the input port, so the system
has no direct feedthrough and closing the loop through the plant makes no
algebraic loop; and since solves happen only inside the update event,
evaluating an output any number of times never solves.

Input delay. When the NMPC declares an input delay ``L = nmpc.input_delay``
of the lower layer (and its ``solve`` takes ``u_committed``), the plan is
broadcast as a :class:`LeadPlan`: its delayed channels
(``nmpc.delayed_channels``: horizontal force, yaw moment, λ) are sent ``L``
ahead of their stage, so that the allocator/cable layer delivers them to the
payload when the plan says. Each solve then gets what the payload receives
over its first ``floor(L / dt)`` stages, already sent (``u_committed``,
averaged over each stage from the broadcast history), and what it received
over the last step (``u_prev``, for the NMPC's input-rate term). The plan is
used up (forced trigger) when its delayed channels run out, ``L`` before the
end of its horizon. With ``L = 0`` everything is the plain scheme.

Cable lag. When the NMPC has a lag model instead (``nmpc.cable_lag``, see
nmpc.py, "Cable lag") nothing is sent early: every update propagates the lag
state over the last step from the input sent during it (exact for inputs held
over the step) and hands it to the solve as ``lag_state``; it starts at rest
under the hover wrench.

Ancillary feedback (``[trigger] ancillary``, opt-in; see
:mod:`drake_etnmpc.nmpc.ancillary`). At every check that does not end in a new
plan, the update also computes the correction ``ΔF = −K (ξ − ξ*)`` of the
translational deviation from the plan (scaled down if the commanded cable
forces would leave the tension bounds) and stores it; the ``wrench`` output
is then the plan's input plus the held correction until the next check, and
the correction is part of what was sent: under the input delay the payload
receives it ``L`` later (the committed inputs of the next solve contain it,
and each correction knows of those sent since the plan's solve), under the
lag model the lag state is propagated from the input sent, correction
included, next to the lag state under the plan alone (the plan's own
prediction of the cables), whose difference is part of the deviation. A new
plan clears the correction; after a failed solve the correction about the
plan kept goes on. In periodic mode every check solves, so the correction
acts only after a failed solve. ``[comm]`` is refused with it (the channel carries
plans only).
"""
from __future__ import annotations

import copy
import dataclasses
import inspect
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer

from drake_etnmpc.core.state import RIGID_BODY_STATE_SIZE
from drake_etnmpc.control.reference import make_reference
from drake_etnmpc.core.rotations import quat_to_rot
from drake_etnmpc.config.scenario import Scenario
from drake_etnmpc.core.shared_value import SharedWhenCopied
from drake_etnmpc.nmpc.trigger import GROW_BACK_FACTOR, next_horizon, predicted_errors, should_trigger, trigger_error

if TYPE_CHECKING:  # the Plan / PayloadNmpc interface of docs/INTERFACES.md
    from drake_etnmpc.nmpc.payload_nmpc import PayloadNmpc, Plan

__all__ = ["EventTriggeredNmpc", "SolveRecord", "NmpcRunState", "LeadPlan", "MODES"]

MODES = ("event", "periodic")
STATE_SIZE = RIGID_BODY_STATE_SIZE  # the payload state [p, q, v, Ω] (DESIGN.md 3.1)
WRENCH_SIZE = 6
# Tolerance (in steps) for converting times to step counts: sample times such
# as 0.30000000000000004 must count as step 3.
_STEP_TOL = 1e-6


@dataclass(frozen=True)
class SolveRecord:
    """One NMPC solve attempt.

    Attributes:
        t: simulation time of the solve (s).
        step: trigger step ``k = t / h``.
        cause: ``"first"``, ``"forced"``, ``"threshold"`` or ``"periodic"``.
        horizon: horizon of this solve (stages): the plan's when accepted, the
            requested one otherwise.
        solve_time_s: the solver's own time (``Plan.solve_time_s``).
        wall_time_s: wall time of the ``nmpc.solve`` call, overhead included.
        success: the plan was accepted (``Plan.success`` and finite).
        status: the solver's status string.
        iterations: solver iterations.
        cost: optimal cost (nan when not reported).
        steps_since_last: ``m = k − k_j`` (``-1`` without a previous plan).
        error: ``‖ξ ⊖ ξ*‖_W`` at the trigger (nan without a plan).
        bound: ``α‖ξ‖_W + β`` at the trigger (nan without a plan).
        constrained: the reference ahead was not admissible (event mode): the
            solve kept the full horizon and got ``constrained_sqp_iterations``.
    """

    t: float
    step: int
    cause: str
    horizon: int
    solve_time_s: float
    wall_time_s: float
    success: bool
    status: str
    iterations: int
    cost: float
    steps_since_last: int
    error: float
    bound: float
    constrained: bool = False

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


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
    #: Checks that set an ancillary correction, and the largest |ΔF| (N) among them.
    corrections: int = 0
    corrections_limited: int = 0
    correction_max_n: float = 0.0


def _frozen_plan(plan):
    """A shallow copy of ``plan`` whose ``states``/``inputs`` are read-only private copies."""
    out = copy.copy(plan)
    for name in ("states", "inputs"):
        a = np.array(getattr(plan, name), dtype=float)
        a.flags.writeable = False
        object.__setattr__(out, name, a)
    return out


class LeadPlan(SharedWhenCopied):
    """A plan as broadcast to the team when the lower layer has an input delay ``L``.

    Everything is the wrapped (frozen) plan's, except :meth:`input_at`: the
    input to *send* at ``t``, i.e. the plan's stage at ``t`` with the delayed
    channels (``mask``) taken at ``t + L``, so that the payload receives them at
    ``t + L`` as planned. :meth:`stage_input_at` is the plan's own zero-order
    hold. Whoever applies a broadcast plan (the allocator through this
    system's outputs, or a communication channel holding the plan) applies
    ``input_at(t)`` and gets the same signal.
    """

    __slots__ = ("_plan", "lead", "mask")

    def __init__(self, plan, lead: float, mask: np.ndarray):
        self._plan = plan
        self.lead = float(lead)
        self.mask = mask

    def __getattr__(self, name):
        return getattr(self._plan, name)

    def stage_input_at(self, t: float) -> np.ndarray:
        return self._plan.input_at(t)

    def input_at(self, t: float) -> np.ndarray:
        u = np.array(self._plan.input_at(t), dtype=float)
        u[self.mask] = np.asarray(self._plan.input_at(t + self.lead), dtype=float)[self.mask]
        return u


def _steps(duration: float, h: float) -> int:
    """Whole steps of ``h`` in ``duration``, robust to round-off."""
    return int(math.floor(duration / h + _STEP_TOL))


class EventTriggeredNmpc(LeafSystem):
    """Payload NMPC, solved on events (the paper's method) or every step (baseline).

    .. pydrake_system::

        name: EventTriggeredNmpc
        input_ports:
        - payload_state
        output_ports:
        - wrench
        - lambda
        - predicted_state
        - plan

    Ports:
        payload_state (13): measured payload state ``[p (m), q wxyz,
            v world (m/s), Ω body (rad/s)]``; read only in the update event.
        wrench (6): the plan's input at the context time (zero-order hold),
            ``[F world (N), M body (N m)]``, the total cable wrench on the
            payload.
        lambda (3N−6): the plan's null-space coefficients at the context time.
        predicted_state (13): the plan's predicted payload state ξ*(t|k_j).
        plan (abstract): the current plan as broadcast (``None`` before the
            first successful solve), from state only; what a communication
            channel carries to the team (``faults.PlanChannel``, the ``[comm]``
            fault).

    Before the first successful solve the outputs are the hover wrench
    ``[m_L g e3, 0]``, λ = 0 and the reference state at the context time.

    State: one abstract value, a :class:`NmpcRunState` (the plan, the step
    ``k_j`` it was computed at, its predicted tracking errors, the solve log
    and counters). A periodic unrestricted update every ``h`` seconds
    (``scenario.trigger.period``, or ``nmpc.dt`` when that is 0; offset 0)
    does, at step ``k = t / h``:

    * ``mode="event"``: :func:`~drake_etnmpc.nmpc.trigger.should_trigger` with the
      measured state and ``plan.state_at(t)``; the plan is used up after
      ``max(1, floor((N dt − L) / h))`` trigger steps, ``N`` its horizon in
      stages and ``L`` the input delay (its delayed channels run out ``L``
      before the end of the horizon; ``floor(N dt / h)`` with ``L = 0``, ``N``
      when also ``h = dt``). When it fires, the horizon of the new solve is
      :func:`~drake_etnmpc.nmpc.trigger.next_horizon` (paper eqs. 29–31 plus the
      grow-back rules, one of them ``nmpc.reference_admissible(t)`` when the
      NMPC has it) of the previous plan, or ``nmpc.max_horizon`` for the
      first solve. Where the reference ahead is not admissible (it runs
      through an obstacle) the solve also gets ``sqp_iterations =
      trigger.constrained_sqp_iterations`` (OSQP's real-time QPs): its plan is
      held open loop next to active clearance constraints;
    * ``mode="periodic"``: a solve at every step with the fixed horizon
      ``nmpc.max_horizon`` (cause ``"periodic"``, ``"first"`` for the first).

    Then ``nmpc.solve(t, x_meas, horizon=N)``, plus, when the NMPC's ``solve``
    takes them: ``u_prev`` (what the payload received over the last step),
    ``u_committed`` (under an input delay, what it receives over the first
    ``committed_stages`` stages, already sent), ``lag_state`` (under the cable-lag
    model) and ``sqp_iterations`` (``trigger.constrained_sqp_iterations``, only
    where the reference ahead is not admissible); see the module docstring. A plan
    with ``success`` False (or non-finite numbers) is recorded and counted as a
    failure and the previous plan stays in use, with its ``k_j`` and horizon,
    so the trigger tries again at the next step whenever its condition still
    holds.
    Statistics come out of a context with :meth:`get_statistics`.

    Timing (drake 1.51 event order, checked in the tests): the update at
    ``t_k = k h`` runs at the start of the step from ``t_k``. Discrete updates
    of other systems at the same instant (the quadrotor controllers' ZOH) run
    after all unrestricted updates and already see the new plan; other
    unrestricted updates at ``t_k`` and publish events at ``t_k`` (loggers, at
    the end of the step that reaches ``t_k``) still see the previous one.

    Args:
        scenario: the scenario (trigger parameters, ``[nmpc]`` horizon bounds,
            reference for the predicted tracking errors, payload mass).
        mode: ``"event"`` or ``"periodic"``.
        solver: solver name for the :class:`~drake_etnmpc.nmpc.payload_nmpc.PayloadNmpc`
            built when ``nmpc`` is not given (default: the scenario's).
        nmpc: an object with the ``PayloadNmpc`` interface (``solve(t, x0,
            horizon) -> Plan``, ``max_horizon``, ``n_lambda``, ``dt``).
        grow_factor: drift ratio above which a threshold trigger resets the
            horizon to ``nmpc.max_horizon`` (see :mod:`drake_etnmpc.nmpc.trigger`).
    """

    def __init__(self, scenario: Scenario, *, mode: str = "event", solver: str | None = None,
                 nmpc: "PayloadNmpc | None" = None, grow_factor: float = GROW_BACK_FACTOR):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"mode = {mode!r}: must be one of {MODES}")
        if nmpc is None:
            from drake_etnmpc.nmpc.payload_nmpc import PayloadNmpc

            nmpc = PayloadNmpc(scenario, solver=solver)
        self._scenario = scenario
        self._nmpc = nmpc
        self._mode = mode
        self._trigger = scenario.trigger
        self._grow_factor = float(grow_factor)
        self._dt = float(nmpc.dt)
        self._period = float(scenario.trigger.period) if scenario.trigger.period > 0 else self._dt
        self._n_lambda = int(nmpc.n_lambda)
        self._max_horizon = int(nmpc.max_horizon)
        self._min_horizon = min(int(scenario.nmpc.horizon_min), self._max_horizon)
        self._reference = make_reference(scenario.reference)
        try:
            params = inspect.signature(nmpc.solve).parameters
            kw = any(p.kind is p.VAR_KEYWORD for p in params.values())
            self._pass_u_prev = kw or "u_prev" in params
            pass_committed = kw or "u_committed" in params
            pass_lag = kw or "lag_state" in params
            self._pass_qps = kw or "sqp_iterations" in params
        except (TypeError, ValueError):
            self._pass_u_prev = pass_committed = pass_lag = self._pass_qps = False
        # Input delay L of the lower layer: the delayed channels of the outputs lead the plan
        # by L, and each solve gets the inputs the payload receives over its first stages
        # (already sent) as committed (module docstring).
        self._lead = float(getattr(nmpc, "input_delay", 0.0) or 0.0) if pass_committed else 0.0
        self._n_committed = int(getattr(nmpc, "committed_stages", 0) or 0) if self._lead > 0 else 0
        mask = getattr(nmpc, "delayed_channels", None)
        self._lead_mask = (np.ones(WRENCH_SIZE + self._n_lambda, dtype=bool) if mask is None
                           else np.asarray(mask, dtype=bool).copy())
        # Plans kept to reconstruct what was sent over the last L + dt seconds.
        self._history_len = 2 + int(math.ceil((self._lead + self._dt) / self._period + 1e-9))
        # Cable-lag model of the NMPC (F_x, F_y through a linear lag): the lag state is
        # propagated here, every step, from what was sent over the step, and handed to each
        # solve (module docstring).
        self._lag = getattr(nmpc, "cable_lag", None) if pass_lag else None
        # Whether the reference ahead satisfies the NMPC's constraints (horizon rule); an NMPC
        # without the check is taken to have none that the reference could violate.
        self._admissible = getattr(nmpc, "reference_admissible", None)
        self._hover_wrench = np.zeros(WRENCH_SIZE)
        self._hover_wrench[2] = scenario.system.payload_mass * scenario.system.gravity
        self._ancillary = None
        if scenario.trigger.ancillary:
            if self._lead and not (self._lead_mask[0] and self._lead_mask[1] and not self._lead_mask[2]):
                raise ValueError("[trigger] ancillary = true: the NMPC's delayed channels must be F_x and "
                                 "F_y, not F_z")
            from drake_etnmpc.control.allocation import allocation_matrices
            from drake_etnmpc.nmpc.ancillary import AncillaryFeedback

            self._ancillary = AncillaryFeedback(scenario.system.payload_mass, scenario.nmpc, self._period,
                                                scenario.trigger.ancillary_q_scale, lag=self._lag,
                                                delay=self._lead)
            self._alloc = allocation_matrices(scenario.system.attachments)

        self._state_index = self.DeclareAbstractState(AbstractValue.Make(NmpcRunState()))
        self._payload_state_port = self.DeclareVectorInputPort("payload_state", STATE_SIZE)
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
        self._plan_port = self.DeclareAbstractOutputPort(
            "plan", lambda: AbstractValue.Make(None), self.CalcPlan,
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._update)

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

    # ------------------------------------------------------------------ outputs

    def _reference_admissible(self, t: float) -> bool:
        """The reference over the next ``max_horizon`` stages satisfies the NMPC's constraints."""
        return True if self._admissible is None else bool(self._admissible(t, self._max_horizon))

    def _run_state(self, context) -> NmpcRunState:
        return context.get_abstract_state(self._state_index).get_value()

    def _sent_input(self, plan, t: float) -> np.ndarray:
        """The input sent at ``t`` by a broadcast plan (the hover wrench and λ = 0 without one)."""
        if plan is None:
            return self._idle_input()
        return np.array(plan.input_at(t), dtype=float)

    @staticmethod
    def _plan_active(history, t: float):
        """The plan in use at time ``t``: the latest of ``history`` with ``t0 ≤ t``."""
        for plan in reversed(history):
            if plan.t0 <= t + 1e-9:
                return plan
        return None

    def _correction_at(self, log, t: float):
        """The ancillary correction held at ``t`` (from ``log``), or None."""
        for tk, fb in reversed(log):
            if tk <= t + 1e-9:
                return fb if t < tk + self._period - 1e-9 else None
        return None

    def _sent_total(self, history, log, t: float) -> np.ndarray:
        """What was sent at ``t``: the plan's input plus the ancillary correction held then."""
        u = self._sent_input(self._plan_active(history, t), t)
        fb = self._correction_at(log, t)
        if fb is not None:
            u[:WRENCH_SIZE] += fb
        return u

    def _received(self, history, log, t0: float, t1: float, samples: int = 20) -> np.ndarray:
        """Mean over ``[t0, t1)`` of the input the payload receives: the sent input (plan and
        ancillary correction), its delayed channels as sent ``L`` earlier."""
        acc = np.zeros(WRENCH_SIZE + self._n_lambda)
        for tau in t0 + (np.arange(samples) + 0.5) * (t1 - t0) / samples:
            u = self._sent_total(history, log, tau)
            if self._lead:
                u[self._lead_mask] = self._sent_total(history, log, tau - self._lead)[self._lead_mask]
            acc += u
        return acc / samples

    def _calc_sent(self, context, value):
        s = self._run_state(context)
        u = self._sent_input(s.plan, context.get_time())
        if s.feedback is not None:
            u[:WRENCH_SIZE] += s.feedback
        value.set_value(u)

    def CalcWrench(self, context, output):
        output.SetFromVector(self._sent_cache.Eval(context)[:WRENCH_SIZE])

    def CalcLambda(self, context, output):
        output.SetFromVector(self._sent_cache.Eval(context)[WRENCH_SIZE:])

    def CalcPredictedState(self, context, output):
        plan = self._run_state(context).plan
        t = context.get_time()
        if plan is None:
            output.SetFromVector(self._reference.state(t))
        else:
            output.SetFromVector(np.asarray(plan.state_at(t)))

    def CalcPlan(self, context, output):
        output.set_value(self._run_state(context).plan)

    # ------------------------------------------------------------------ update

    def _update(self, context, state):
        t = context.get_time()
        k = int(round(t / self._period))
        s = self._run_state(context)
        if self._lag is not None:  # the lag state at t, from the input sent over [t - h, t)
            if s.lag_state is None:
                lag = plan_lag = self._lag.steady(self._idle_input()[:2])
            else:
                u = self._sent_input(s.plan, t - 0.5 * self._period)[:2]
                plan_lag = self._lag.propagate(s.plan_lag_state, u, self._period)
                if s.feedback is not None:
                    u = u + s.feedback[:2]
                lag = self._lag.propagate(s.lag_state, u, self._period)
            lag.flags.writeable = False
            plan_lag.flags.writeable = False
            s = dataclasses.replace(s, lag_state=lag, plan_lag_state=plan_lag)
        x_meas = np.asarray(self._payload_state_port.Eval(context), dtype=float).copy()
        has_plan = s.plan is not None
        m = k - s.plan_step if has_plan else -1
        error = bound = math.nan
        x_pred = None
        if has_plan:
            x_pred = np.asarray(s.plan.state_at(t), dtype=float)
            error, bound = trigger_error(x_meas, x_pred, self._trigger)

        if self._mode == "periodic":
            fire, cause = True, ("periodic" if has_plan else "first")
            horizon = self._max_horizon
            admissible = True  # the baseline keeps DESIGN's fixed horizon and [nmpc] sqp_iterations
        else:
            # The plan is used up when it has no fresh input left to send: with the lead L its
            # delayed channels reach the end of the horizon L earlier.
            N_steps = (max(1, _steps(s.plan.horizon * s.plan.dt - self._lead, self._period)) if has_plan
                       else 0)
            fire, cause = should_trigger(k, s.plan_step, N_steps, x_meas, x_pred, self._trigger)
            if not fire:
                state.get_mutable_abstract_state(self._state_index).set_value(
                    dataclasses.replace(self._with_correction(s, t, x_meas, x_pred), checks=s.checks + 1))
                return
            admissible = self._reference_admissible(t)
            if has_plan:
                m_stages = _steps(m * self._period, s.plan.dt)
                horizon = next_horizon(
                    int(s.plan.horizon), m_stages, s.plan_errors, epsilon=self._trigger.epsilon,
                    N_min=self._min_horizon, N_max=self._max_horizon, cause=cause,
                    drift_ratio=error / bound if bound > 0 else math.inf, grow_factor=self._grow_factor,
                    admissible=admissible)
            else:
                horizon = self._max_horizon

        wall0 = time.perf_counter()
        kwargs = {}
        if self._pass_qps and not admissible:
            kwargs["sqp_iterations"] = self._trigger.constrained_sqp_iterations
        hist = s.history
        if self._pass_u_prev:  # what the payload received over the last step
            kwargs["u_prev"] = self._received(hist, s.correction_log, t - self._dt, t)
        if self._lag is not None:
            kwargs["lag_state"] = s.lag_state
        if self._n_committed:  # what it receives over the next stages, already sent
            kwargs["u_committed"] = np.array([self._received(hist, s.correction_log, t + i * self._dt,
                                                             t + (i + 1) * self._dt)
                                              for i in range(self._n_committed)])
        plan = self._nmpc.solve(t, x_meas, horizon=horizon, **kwargs)
        wall = time.perf_counter() - wall0
        ok = bool(plan.success) and bool(np.all(np.isfinite(plan.states))) and bool(np.all(np.isfinite(plan.inputs)))
        status = str(plan.status) if (ok or not plan.success) else f"{plan.status} (non-finite plan)"
        cost = plan.cost
        record = SolveRecord(
            t=float(t), step=k, cause=cause, horizon=int(horizon),
            solve_time_s=float(plan.solve_time_s), wall_time_s=float(wall), success=ok, status=status,
            iterations=int(plan.iterations), cost=float(cost) if cost is not None else math.nan,
            steps_since_last=int(m), error=float(error), bound=float(bound), constrained=not admissible)
        if ok:
            plan = _frozen_plan(plan)
            if self._lead:
                plan = LeadPlan(plan, self._lead, self._lead_mask)
            H = int(plan.horizon)
            record = dataclasses.replace(record, horizon=H)  # what was solved and broadcast
            ref = self._reference.evaluate_many(plan.t0 + plan.dt * np.arange(H + 1)).state()
            errors = predicted_errors(plan.states[: H + 1], ref, self._trigger.weights)
            errors.flags.writeable = False
            changes = dict(plan=plan, plan_step=k, plan_errors=errors,
                           history=(s.history + (plan,))[-self._history_len:],
                           messages_sent=s.messages_sent + 1,
                           floats_sent=s.floats_sent + H * (WRENCH_SIZE + self._n_lambda),
                           plan_lag_state=s.lag_state, feedback=None)
        else:  # the previous plan stays in use, and so does the feedback about it
            changes = dict(failures=s.failures + 1)
            if has_plan:
                s = self._with_correction(s, t, x_meas, x_pred)
        changes.update(records=s.records + (record,), checks=s.checks + 1, solves=s.solves + 1)
        state.get_mutable_abstract_state(self._state_index).set_value(dataclasses.replace(s, **changes))

    def _with_correction(self, s: NmpcRunState, t_now: float, x_meas: np.ndarray, x_pred: np.ndarray) -> NmpcRunState:
        """``s`` with the ancillary correction to hold from now (unchanged without the feedback)."""
        if self._ancillary is None:
            return s
        if self._lag is not None:
            fb = self._ancillary.correction(x_meas, x_pred, lag_state=s.lag_state, plan_lag_state=s.plan_lag_state)
        else:  # the corrections sent since the plan's solve, newest first (older ones it knows of)
            past = np.zeros((self._ancillary.n_past, 2))
            for i in range(self._ancillary.n_past):
                ti = t_now - (i + 1) * self._period
                if ti >= s.plan.t0 - 1e-9:
                    fb_i = self._correction_at(s.correction_log, ti)
                    if fb_i is not None:
                        past[i] = fb_i[:2]
            fb = self._ancillary.correction(x_meas, x_pred, past=past)
        # Scaled down where the commanded cable forces would leave the NMPC's tension bounds.
        fb, scale = self._ancillary.limited(fb, self._sent_input(s.plan, t_now), quat_to_rot(x_meas[3:7]),
                                            self._alloc, self._scenario.nmpc.tension_min,
                                            self._scenario.nmpc.tension_max)
        fb.flags.writeable = False
        log = (s.correction_log + ((t_now, fb),))[-(self._ancillary.n_past + 3):]
        return dataclasses.replace(s, feedback=fb, correction_log=log, corrections=s.corrections + 1,
                                   corrections_limited=s.corrections_limited + (scale < 1.0),
                                   correction_max_n=max(s.correction_max_n, float(np.linalg.norm(fb[:3]))))

    def _idle_input(self) -> np.ndarray:
        """The input sent before the first plan: the hover wrench, λ = 0."""
        return np.concatenate([self._hover_wrench, np.zeros(self._n_lambda)])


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
              the team);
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
            "trigger_checks": s.checks,
            "ancillary_corrections": s.corrections,
            "ancillary_max_correction_n": s.correction_max_n,
            "ancillary_limited": s.corrections_limited,
            "mode": self._mode,
            "period_s": self._period,
            "max_horizon": self._max_horizon,
            "min_horizon": self._min_horizon,
        }
