"""Fault and uncertainty systems: what the scenario's fault sections do to the loop.

Every fault is a scenario section (see :mod:`drake_etnmpc.config.scenario`) whose defaults
mean "no fault"; :func:`~drake_etnmpc.diagram.build_diagram` inserts the systems
below only for the active ones, so a fault-free diagram is unchanged. All
randomness is a pure function of the scenario's ``seed`` and of time (or of the
solve/message time), never of how often an output is evaluated, so the same
scenario and seed give the same run.

========================  ====================================================================
section                   realised by
========================  ====================================================================
``[wind]``                :class:`WindGust` between ``disturbance`` and the plant's
                          ``payload_disturbance`` input (adds the gust force)
``[mass_change]``         the plant's scheduled payload parameters
                          (``CableSuspendedPayloadPlant(..., mass_change=...)``)
``[mismatch]``            the plant is built from ``scenario.plant_system()``, the
                          controllers from ``scenario.system``
``[thrust_loss]``         :class:`ThrustLimiter` between ``quad_{i}_controller`` and the plant
``[noise]``               :class:`PayloadStateNoise` (or, ``measurement = "pose"``,
                          :class:`PoseMeasurement`) between the plant's ``payload_state``
                          and the payload controller only; the allocator and the cable
                          controllers keep the true states (their measurements are local
                          to each quadrotor and its cable)
``[comm]``                :class:`PlanChannel` between the NMPC's ``plan`` output and the
                          allocator (in place of the NMPC's ``wrench`` and ``lambda``)
``[solver_faults]``       :class:`FaultInjectingNmpc` around the ``PayloadNmpc``
========================  ====================================================================

Random streams: ``numpy.random.default_rng([seed, STREAM, k])`` with a fixed
stream number per fault and ``k`` the sample / message / solve index.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from drake_etnmpc.core.rotations import quat_error_vector, quat_multiply
from drake_etnmpc.core.shared_value import SharedWhenCopied
from drake_etnmpc.core.state import QUAD_COMMAND_SIZE, RIGID_BODY_STATE_SIZE, WRENCH_SIZE
from drake_etnmpc.config.params import (
    CommParams,
    NoiseParams,
    SolverFaultParams,
    SystemParams,
    ThrustLossParams,
    WindParams,
)
from drake_etnmpc.config.scenario import Scenario
from drake_etnmpc.nmpc.broadcast import PlanMessage, sent_time
from drake_etnmpc.nmpc.interface import NmpcInterface, SolveRequest

__all__ = [
    "WindGust",
    "ThrustLimiter",
    "PayloadStateNoise",
    "PoseMeasurement",
    "PlanChannel",
    "ChannelState",
    "FaultInjectingNmpc",
    "thrust_limits",
    "message_lost",
    "add_wind",
    "add_thrust_limiter",
    "add_measurement_noise",
    "TensionNoise",
    "add_tension_noise",
    "add_plan_channel",
    "nmpc_for",
]

STREAM_NOISE = 1
STREAM_COMM = 2
STREAM_SOLVER = 3
#: The loss draws of the messages sent between checks (``PlanChannel`` ``message_period``).
STREAM_COMM_BETWEEN = 4
#: The tension sensors' noise (``[noise] tension_std``, :class:`TensionNoise`).
STREAM_TENSION = 5
#: Noise samples drawn per random block (one generator call per block).
NOISE_BLOCK = 1024
_TIME_TOL = 1e-9


def _uniform(seed: int, stream: int, k: int) -> float:
    """A U(0, 1) number that depends only on ``(seed, stream, k)``."""
    return float(np.random.default_rng([int(seed), stream, int(k)]).random())


def _normal_sample(blocks: dict, seed: int, stream: int, k: int, width: int) -> np.ndarray:
    """Standard normal sample ``k`` (width,) of ``(seed, stream)``: row ``k % NOISE_BLOCK`` of
    block ``default_rng([seed, stream, k // NOISE_BLOCK])``, the blocks cached in ``blocks``."""
    b, j = divmod(int(k), NOISE_BLOCK)
    block = blocks.get(b)
    if block is None:
        if len(blocks) > 4:
            blocks.clear()
        block = np.random.default_rng([int(seed), stream, b]).standard_normal((NOISE_BLOCK, width))
        blocks[b] = block
    return block[j]


# --------------------------------------------------------------------------- wind


class WindGust(LeafSystem):
    """Adds the ``[wind]`` gust force to a payload disturbance wrench.

    .. pydrake_system::

        name: WindGust
        input_ports:
        - disturbance_in
        output_ports:
        - payload_disturbance

    Ports:
        disturbance_in (6): ``[F world (N), M body (N m)]`` upstream (zero when unconnected).
        payload_disturbance (6): the same plus ``[F_gust(t), 0]``, F_gust of
            :meth:`~drake_etnmpc.config.params.WindParams.force`.
    """

    def __init__(self, wind: WindParams):
        super().__init__()
        self._wind = wind
        self._in = self.DeclareVectorInputPort("disturbance_in", WRENCH_SIZE)
        self.DeclareVectorOutputPort("payload_disturbance", WRENCH_SIZE, self.CalcPayloadDisturbance)

    def CalcPayloadDisturbance(self, context, output: BasicVector):
        w = np.zeros(WRENCH_SIZE)
        if self._in.HasValue(context):
            w += self._in.Eval(context)
        w[:3] += self._wind.force(context.get_time())
        output.SetFromVector(w)


# --------------------------------------------------------------------------- thrust loss


def thrust_limits(system: SystemParams, loss: ThrustLossParams, t) -> np.ndarray:
    """Upper thrust limits (T, N) in N at the times ``t`` (T,): ``thrust_max``, and
    ``fraction · thrust_max`` for the faulty quadrotor inside its window."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    lim = np.full((t.shape[0], system.n_quads), float(system.thrust_max))
    if loss.active:
        inside = (t >= loss.t_start - _TIME_TOL) & (t < loss.t_end - _TIME_TOL)
        lim[inside, loss.quad] = loss.fraction * system.thrust_max
    return lim


class ThrustLimiter(LeafSystem):
    """Clips one quadrotor's thrust command to ``fraction · thrust_max`` in the fault window.

    .. pydrake_system::

        name: ThrustLimiter
        input_ports:
        - command_in
        output_ports:
        - command

    Ports:
        command_in (4): ``[f (N), Mx, My, Mz (N m)]`` from the quadrotor's controller.
        command (4): the same with ``f ≤ fraction · thrust_max`` for
            ``t_start ≤ t < t_end`` (moments unchanged; the plant still applies
            ``[thrust_min, thrust_max]``).

    Direct feedthrough; the controller's output is its discrete state, so there is no loop.

    Args:
        loss: the ``[thrust_loss]`` section (``fraction``, ``t_start``, ``t_end``).
        thrust_max: the quadrotor's thrust limit (N) without the fault.
    """

    def __init__(self, loss: ThrustLossParams, *, thrust_max: float):
        super().__init__()
        self._limit = float(loss.fraction * thrust_max)
        self._t0, self._t1 = float(loss.t_start), float(loss.t_end)
        self._in = self.DeclareVectorInputPort("command_in", QUAD_COMMAND_SIZE)
        self.DeclareVectorOutputPort("command", QUAD_COMMAND_SIZE, self.CalcCommand)

    def CalcCommand(self, context, output: BasicVector):
        u = np.array(self._in.Eval(context), dtype=float)
        t = context.get_time()
        if self._t0 - _TIME_TOL <= t < self._t1 - _TIME_TOL and u[0] > self._limit:
            u[0] = self._limit
        output.SetFromVector(u)


# --------------------------------------------------------------------------- measurement noise


class PayloadStateNoise(LeafSystem):
    """The payload state with seeded Gaussian measurement noise (``[noise]``).

    .. pydrake_system::

        name: PayloadStateNoise
        input_ports:
        - payload_state
        output_ports:
        - measured_payload_state

    Ports:
        payload_state (13): the true ``[p, q, v, Ω]``.
        measured_payload_state (13): ``p + n_p``, ``q ⊗ exp(n_θ/2)`` (body-frame
            rotation vector ``n_θ``), ``v + n_v``, ``Ω + n_Ω``; unit quaternion.

    Sample ``k = floor(t · rate)`` is used on ``[k/rate, (k+1)/rate)``; it is
    drawn from ``default_rng([seed, 1, k // 1024])`` (a block of 1024 samples),
    so the output is a pure function of the input, the time and the seed.
    Stateless with direct feedthrough.
    """

    def __init__(self, noise: NoiseParams, *, seed: int, rate_hz: float):
        super().__init__()
        self._seed = int(seed)
        self._rate = float(noise.rate_hz) if noise.rate_hz > 0 else float(rate_hz)
        self._std = np.concatenate([np.full(3, noise.position_std), np.full(3, noise.attitude_std),
                                    np.full(3, noise.velocity_std), np.full(3, noise.angular_velocity_std)])
        self._blocks: dict[int, np.ndarray] = {}
        self._in = self.DeclareVectorInputPort("payload_state", RIGID_BODY_STATE_SIZE)
        self.DeclareVectorOutputPort("measured_payload_state", RIGID_BODY_STATE_SIZE, self.CalcMeasuredPayloadState)

    @property
    def rate_hz(self) -> float:
        return self._rate

    def sample(self, k: int) -> np.ndarray:
        """Noise sample ``k`` (12,): ``[n_p, n_θ, n_v, n_Ω]``."""
        return _normal_sample(self._blocks, self._seed, STREAM_NOISE, k, 12) * self._std

    def measure(self, t: float, x: np.ndarray) -> np.ndarray:
        """The measurement of true state ``x`` (13,) at time ``t``."""
        n = self.sample(int(math.floor(t * self._rate + 1e-6)))
        y = np.array(x, dtype=float)
        y[0:3] += n[0:3]
        th = n[3:6]
        a = float(np.sqrt(th @ th))
        if a > 0.0:
            dq = np.concatenate([[math.cos(0.5 * a)], math.sin(0.5 * a) / a * th])
            q = quat_multiply(y[3:7], dq)
            y[3:7] = q / np.sqrt(q @ q)
        y[7:10] += n[6:9]
        y[10:13] += n[9:12]
        return y

    def CalcMeasuredPayloadState(self, context, output: BasicVector):
        output.SetFromVector(self.measure(context.get_time(), self._in.Eval(context)))


class PoseMeasurement(PayloadStateNoise):
    """The payload pose with seeded noise, as motion capture delivers it, and the velocities a
    motion-capture pipeline derives from it (``[noise] measurement = "pose"``).

    .. pydrake_system::

        name: PoseMeasurement
        input_ports:
        - payload_state
        output_ports:
        - measured_payload_state

    Ports:
        payload_state (13): the true ``[p, q, v, Ω]``.
        measured_payload_state (13): the noisy pose ``p + n_p``, ``q ⊗ exp(n_θ/2)`` (the draws of
            :class:`PayloadStateNoise`), and ``v``, ``Ω`` from the filtered finite difference of
            the noisy pose samples (what the non-robust controllers need; the robust variant's
            estimator reads the pose only).

    At every sample ``t_k = k / rate`` (a periodic discrete update) the pose sample ``y_k`` is
    differenced with the previous one and low-pass filtered (first order, cutoff ``f_c =
    velocity_cutoff_hz``): ``v_k = v_(k-1) + a ((p_k − p_(k-1)) rate − v_(k-1))``, ``a = 1 −
    exp(−2π f_c / rate)``, and ``Ω_k`` likewise from ``Log(q_(k-1)⁻¹ ⊗ q_k) rate`` (body frame).
    The filter starts at rest at the first sample. The velocities are the discrete state (one
    sample old between updates and at them); the pose is the input's at the context time with the
    held noise sample, as :class:`PayloadStateNoise` gives it.
    """

    def __init__(self, noise: NoiseParams, *, seed: int, rate_hz: float):
        super().__init__(noise, seed=seed, rate_hz=rate_hz)
        self._gain = 1.0 - math.exp(-2.0 * math.pi * float(noise.velocity_cutoff_hz) / self._rate)
        # [p_(k-1) (3), q_(k-1) (4), v (3), Ω (3), started]
        self._filter_index = self.DeclareDiscreteState(np.zeros(14))
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / self._rate, 0.0, self._update_filter)

    def _update_filter(self, context, discrete_state):
        s = np.array(context.get_discrete_state(self._filter_index).value())
        y = self.measure(context.get_time(), self._in.Eval(context))
        if s[13] > 0.0:
            v_raw = (y[0:3] - s[0:3]) * self._rate
            w_raw = 2.0 * quat_error_vector(y[3:7], s[3:7], exact=True) * self._rate
            s[7:10] += self._gain * (v_raw - s[7:10])
            s[10:13] += self._gain * (w_raw - s[10:13])
        s[0:3], s[3:7], s[13] = y[0:3], y[3:7], 1.0
        discrete_state.get_mutable_vector(self._filter_index).SetFromVector(s)

    def CalcMeasuredPayloadState(self, context, output: BasicVector):
        y = self.measure(context.get_time(), self._in.Eval(context))
        y[7:13] = context.get_discrete_state(self._filter_index).value()[7:13]
        output.SetFromVector(y)


# --------------------------------------------------------------------------- solver faults


class FaultInjectingNmpc(NmpcInterface):
    """A ``PayloadNmpc`` whose solves fail on purpose (``[solver_faults]``).

    Implements :class:`~drake_etnmpc.nmpc.interface.NmpcInterface` by forwarding to the
    wrapped NMPC (everything else is forwarded too). A solve at time ``t`` inside
    ``[t_start, t_end)`` is marked
    failed (``success = False``, status ``"injected failure: ..."``) when
    ``U(seed, 3, round(t / dt)) < failure_probability``, and, with
    ``time_limit > 0``, when its ``solve_time_s`` exceeds the limit (status
    ``"time limit ..."``; wall-clock dependent). The event-triggered loop then
    keeps its previous plan and counts the failure, exactly as for a real one.

    Approximation: the wrapped solver still ran and keeps the rejected
    solution as its warm start (its ``_warm_plan``); a real failure would not.
    """

    def __init__(self, nmpc: NmpcInterface, faults: SolverFaultParams, *, seed: int):
        self._nmpc = nmpc
        self._faults = faults
        self._seed = int(seed)
        self.injected = 0
        self.dt = nmpc.dt
        self.max_horizon = nmpc.max_horizon
        self.n_lambda = nmpc.n_lambda
        self.input_delay = nmpc.input_delay
        self.committed_stages = nmpc.committed_stages
        self.arrival_delay = nmpc.arrival_delay
        self.arrival_stages = nmpc.arrival_stages
        self.delayed_channels = nmpc.delayed_channels
        self.cable_lag = nmpc.cable_lag

    def __getattr__(self, name):
        return getattr(self._nmpc, name)

    def reference_admissible(self, t, horizon):
        return self._nmpc.reference_admissible(t, horizon)

    def solve_request(self, request: SolveRequest):
        return self._inject(request.t, self._nmpc.solve_request(request))

    def solve(self, t, x0, horizon=None, **kwargs):
        """The wrapped NMPC's ``solve`` (direct callers), with the faults injected."""
        return self._inject(t, self._nmpc.solve(t, x0, horizon=horizon, **kwargs))

    def _inject(self, t, plan):
        f = self._faults
        if not plan.success:
            return plan
        k = int(round(float(t) / float(self.dt)))
        if (f.t_start - _TIME_TOL <= t < f.t_end - _TIME_TOL and f.failure_probability > 0.0
                and _uniform(self._seed, STREAM_SOLVER, k) < f.failure_probability):
            self.injected += 1
            return dataclasses.replace(plan, success=False, status=f"injected failure: {plan.status}")
        if f.time_limit > 0.0 and plan.solve_time_s > f.time_limit:
            self.injected += 1
            return dataclasses.replace(
                plan, success=False, status=f"time limit {f.time_limit:g} s exceeded ({plan.solve_time_s:.3g} s)")
        return plan


# --------------------------------------------------------------------------- communication


def message_lost(comm: CommParams, seed: int, t_sent: float, period: float) -> bool:
    """Whether the plan sent at ``t_sent`` is lost: ``U(seed, 2, round(t_sent/period)) < p``."""
    if comm.loss_probability <= 0.0:
        return False
    if comm.loss_probability >= 1.0:
        return True
    return _uniform(seed, STREAM_COMM, int(round(t_sent / period))) < comm.loss_probability


def message_lost_between(comm: CommParams, seed: int, t_sent: float, step: float) -> bool:
    """Whether a message sent between checks at ``t_sent`` (a multiple of ``step``) is lost: a draw
    of its own, ``U(seed, 4, round(t_sent/step)) < p``, independent of the checks' draws."""
    if comm.loss_probability <= 0.0 or comm.loss_probability >= 1.0:
        return comm.loss_probability >= 1.0
    return _uniform(seed, STREAM_COMM_BETWEEN, int(round(t_sent / step))) < comm.loss_probability


@dataclass(frozen=True)
class ChannelState(SharedWhenCopied):
    """Abstract state of :class:`PlanChannel` (immutable; copies share it).

    Attributes:
        held: the newest delivered plan (``None`` before the first).
        pending: plans sent and not lost, not yet delivered, oldest first.
        last_key: send step of the newest plan seen on the input (``None``: none).
        seen, lost: messages seen on the input so far, and how many of them were lost.
    """

    held: object = None
    pending: tuple = ()
    last_key: int | None = None
    seen: int = 0
    lost: int = 0


class PlanChannel(LeafSystem):
    """The radio link NMPC → team: seeded message loss and a fixed delay (``[comm]``).

    .. pydrake_system::

        name: PlanChannel
        input_ports:
        - plan
        output_ports:
        - wrench
        - lambda
        - received_plan

    Ports:
        plan (abstract): the NMPC's current plan (``EventTriggeredNmpc`` output ``plan``;
            ``None`` before its first), or a message without a solve (``nmpc.broadcast.PlanMessage``:
            the plan again, with the ancillary correction to add for one period).
        wrench (6), lambda (3N−6): ``plan.input_at(t)`` of the newest plan the
            team has *received* by time ``t``, plus its correction for one period from its
            arrival (a ``PlanMessage``); before the first one, the hover
            wrench ``[m_L g e3, 0]`` and λ = 0 (what the NMPC outputs before its
            first plan).
        received_plan (abstract): that plan (``None`` before the first arrives): the team's
            acknowledgement, which the robust NMPC reads (``EventTriggeredNmpc`` input
            ``team_plan``; docs/robust.md).

    A plan sent at ``t_s`` (the time of its solve, ``plan.t0``; of a resent one, its
    ``sent_at``: :func:`~drake_etnmpc.nmpc.broadcast.sent_time`) is lost when
    :func:`message_lost` says so, and otherwise received at ``t_s + delay``; the
    team keeps the last plan it received and applies it at the current time
    (``input_at`` clamps to the plan's last stage once it runs out).

    State: one abstract :class:`ChannelState`, updated by a periodic
    unrestricted update at the NMPC's period (offset 0) that records the plan
    on the input. That update runs at the same instants as the NMPC's own, so
    it sees the plan made at the previous instant; the outputs therefore also
    look at the plan on the input directly (a fresh plan with zero delay is
    applied at once, as with a direct connection). With ``loss_probability =
    0`` and ``delay = 0`` the outputs equal the NMPC's ``wrench`` and ``lambda``.

    Args:
        comm: the ``[comm]`` section (``loss_probability``, ``delay``).
        seed: the scenario's seed of the loss draws.
        period: the NMPC's period (s).
        n_lambda: 3N − 6.
        payload_weight: ``m_L g`` (N), the hover wrench's force before the first plan.
        message_period: the step of the messages (s): ``period`` (the default), or ``period / n``
            when the NMPC also sends between its checks (a lost message again); a message sent
            between checks has a loss draw of its own (:func:`message_lost_between`).
    """

    def __init__(self, comm: CommParams, *, seed: int, period: float, n_lambda: int, payload_weight: float,
                 message_period: float | None = None):
        super().__init__()
        self._comm = comm
        self._seed = int(seed)
        self._period = float(period)
        self._step = self._period if message_period is None else float(message_period)
        self._delay = float(comm.delay)
        self._n_lambda = int(n_lambda)
        self._hover = np.zeros(WRENCH_SIZE + self._n_lambda)
        self._hover[2] = payload_weight
        self._lost_memo: dict[int, bool] = {}
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(ChannelState()))
        self._plan_in = self.DeclareAbstractInputPort("plan", AbstractValue.Make(None))
        prereqs = {self.time_ticket(), self.all_state_ticket(), self.all_input_ports_ticket()}
        self.DeclareVectorOutputPort("wrench", WRENCH_SIZE, self.CalcWrench, prerequisites_of_calc=prereqs)
        self.DeclareVectorOutputPort("lambda", self._n_lambda, self.CalcLambda, prerequisites_of_calc=prereqs)
        self.DeclareAbstractOutputPort("received_plan", lambda: AbstractValue.Make(None),
                                       lambda context, value: value.set_value(self.received_plan(context)),
                                       prerequisites_of_calc=prereqs)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._step, 0.0, self._update)

    # ---- helpers

    def _key(self, plan) -> int:
        return int(round(sent_time(plan) / self._step))

    def lost(self, t_sent: float) -> bool:
        """Whether the plan sent at ``t_sent`` (s) is lost (memoised :func:`message_lost`, or
        :func:`message_lost_between` for a message sent between checks)."""
        k = int(round(t_sent / self._step))
        v = self._lost_memo.get(k)
        if v is None:
            on_check = abs(t_sent / self._period - round(t_sent / self._period)) < 1e-6
            v = (message_lost(self._comm, self._seed, t_sent, self._period) if on_check
                 else message_lost_between(self._comm, self._seed, t_sent, self._step))
            self._lost_memo[k] = v
        return v

    def _input_plan(self, context):
        return self._plan_in.Eval(context) if self._plan_in.HasValue(context) else None

    def _arrived(self, plan, t: float) -> bool:
        return sent_time(plan) + self._delay <= t + _TIME_TOL

    def received_plan(self, context):
        """The plan the team applies at the context's time (``None`` before the first arrives)."""
        s = context.get_abstract_state(self._state_index).get_value()
        t = context.get_time()
        best = s.held
        for p in s.pending:
            if self._arrived(p, t) and (best is None or sent_time(p) > sent_time(best)):
                best = p
        p = self._input_plan(context)
        if (p is not None and (s.last_key is None or self._key(p) > s.last_key) and not self.lost(sent_time(p))
                and self._arrived(p, t) and (best is None or sent_time(p) > sent_time(best))):
            best = p
        return best

    def _output(self, context) -> np.ndarray:
        plan = self.received_plan(context)
        if plan is None:
            return self._hover
        t = context.get_time()
        u = np.array(plan.input_at(t), dtype=float)
        if isinstance(plan, PlanMessage) and plan.correction is not None:
            t_arrival = plan.sent_at + self._delay
            if t < t_arrival + self._period - _TIME_TOL:
                u[:WRENCH_SIZE] += plan.correction
        return u

    def CalcWrench(self, context, output: BasicVector):
        output.SetFromVector(self._output(context)[:WRENCH_SIZE])

    def CalcLambda(self, context, output: BasicVector):
        output.SetFromVector(self._output(context)[WRENCH_SIZE:])

    def _update(self, context, state):
        s = context.get_abstract_state(self._state_index).get_value()
        t = context.get_time()
        pending = list(s.pending)
        seen, lost, last_key = s.seen, s.lost, s.last_key
        p = self._input_plan(context)
        if p is not None and (last_key is None or self._key(p) > last_key):
            last_key = self._key(p)
            seen += 1
            if self.lost(sent_time(p)):
                lost += 1
            else:
                pending.append(p)
        held = s.held
        keep = []
        for q in pending:
            if self._arrived(q, t):
                if held is None or sent_time(q) > sent_time(held):
                    held = q
            else:
                keep.append(q)
        state.get_mutable_abstract_state(self._state_index).set_value(
            ChannelState(held=held, pending=tuple(keep), last_key=last_key, seen=seen, lost=lost))

    def message_fates(self, sent_times, t_end: float) -> dict:
        """Counts for the plans sent at ``sent_times`` (s) in a run that ended at ``t_end``.

        Returns:
            ``{"messages_lost", "messages_delivered", "messages_in_flight"}``: lost,
            received by ``t_end``, and sent but still travelling at ``t_end``.
        """
        lost = delivered = flying = 0
        for ts in sent_times:
            if self.lost(float(ts)):
                lost += 1
            elif float(ts) + self._delay <= t_end + _TIME_TOL:
                delivered += 1
            else:
                flying += 1
        return {"messages_lost": lost, "messages_delivered": delivered, "messages_in_flight": flying}


# --------------------------------------------------------------------------- wiring helpers


def add_wind(builder, wind: WindParams, disturbance_port):
    """Insert a :class:`WindGust` named ``wind`` after ``disturbance_port`` when ``wind`` is
    active; returns the port that feeds the plant's ``payload_disturbance``."""
    if not wind.active:
        return disturbance_port
    gust = builder.AddNamedSystem("wind", WindGust(wind))
    builder.Connect(disturbance_port, gust.GetInputPort("disturbance_in"))
    return gust.GetOutputPort("payload_disturbance")


def add_thrust_limiter(builder, loss: ThrustLossParams, i: int, command_port, *, thrust_max: float):
    """Insert a :class:`ThrustLimiter` named ``quad_{i}_thrust_limiter`` when quadrotor ``i`` is
    the faulty one; returns the port that feeds the plant's ``quad_{i}_command``."""
    if not loss.active or loss.quad != i:
        return command_port
    lim = builder.AddNamedSystem(f"quad_{i}_thrust_limiter", ThrustLimiter(loss, thrust_max=thrust_max))
    builder.Connect(command_port, lim.GetInputPort("command_in"))
    return lim.GetOutputPort("command")


def add_measurement_noise(builder, noise: NoiseParams, payload_state_port, *, seed: int, rate_hz: float):
    """Insert a :class:`PayloadStateNoise` (a :class:`PoseMeasurement` for ``measurement =
    "pose"``) named ``payload_measurement`` when ``noise`` is active (``rate_hz``: its sample
    rate when ``noise.rate_hz`` is 0); returns the port the payload controller reads."""
    if not noise.active:
        return payload_state_port
    cls = PoseMeasurement if noise.measurement == "pose" else PayloadStateNoise
    sysm = builder.AddNamedSystem("payload_measurement", cls(noise, seed=seed, rate_hz=rate_hz))
    builder.Connect(payload_state_port, sysm.GetInputPort("payload_state"))
    return sysm.GetOutputPort("measured_payload_state")


class TensionNoise(LeafSystem):
    """The cable tensions as load cells measure them: each plus seeded Gaussian noise of standard
    deviation ``[noise] tension_std`` (N), sample ``k = floor(t · rate)`` held on
    ``[k/rate, (k+1)/rate)`` and drawn from ``default_rng([seed, 5, k // 1024])``; not clipped
    (an unbiased reading may be negative). Stateless with direct feedthrough.

    .. pydrake_system::

        name: TensionNoise
        input_ports:
        - cable_tensions
        output_ports:
        - measured_cable_tensions
    """

    def __init__(self, noise: NoiseParams, n_cables: int, *, seed: int, rate_hz: float):
        super().__init__()
        self._seed, self._n, self._std = int(seed), int(n_cables), float(noise.tension_std)
        self._rate = float(noise.rate_hz) if noise.rate_hz > 0 else float(rate_hz)
        self._blocks: dict[int, np.ndarray] = {}
        self._in = self.DeclareVectorInputPort("cable_tensions", self._n)
        self.DeclareVectorOutputPort("measured_cable_tensions", self._n, self.CalcMeasuredCableTensions)

    def sample(self, k: int) -> np.ndarray:
        """Noise sample ``k`` (n_cables,), N."""
        return _normal_sample(self._blocks, self._seed, STREAM_TENSION, k, self._n) * self._std

    def CalcMeasuredCableTensions(self, context, output: BasicVector):
        k = int(math.floor(context.get_time() * self._rate + 1e-6))
        output.SetFromVector(np.asarray(self._in.Eval(context), dtype=float) + self.sample(k))


def add_tension_noise(builder, noise: NoiseParams, tensions_port, *, n_cables: int, seed: int, rate_hz: float):
    """Insert a :class:`TensionNoise` named ``tension_measurement`` when ``noise.tension_std > 0``;
    returns the port the cable-wrench sensor reads (``rate_hz``: as in :func:`add_measurement_noise`)."""
    if not noise.tension_std > 0.0:
        return tensions_port
    sysm = builder.AddNamedSystem("tension_measurement", TensionNoise(noise, n_cables, seed=seed, rate_hz=rate_hz))
    builder.Connect(tensions_port, sysm.GetInputPort("cable_tensions"))
    return sysm.GetOutputPort("measured_cable_tensions")


def nmpc_for(scenario: Scenario, *, solver: str | None, nmpc: NmpcInterface | None = None) -> NmpcInterface:
    """The NMPC for the scenario's faults: ``nmpc`` (a ``PayloadNmpc`` of ``solver`` built
    when None), wrapped in :class:`FaultInjectingNmpc` when ``[solver_faults]`` is active."""
    if nmpc is None:
        from drake_etnmpc.nmpc.payload_nmpc import PayloadNmpc

        nmpc = PayloadNmpc(scenario, solver=solver)
    if scenario.solver_faults.active:
        nmpc = FaultInjectingNmpc(nmpc, scenario.solver_faults, seed=scenario.seed)
    return nmpc


def add_plan_channel(builder, comm: CommParams, nmpc_system, *, seed: int, payload_weight: float):
    """Insert a :class:`PlanChannel` named ``plan_channel`` after ``nmpc_system`` (an
    ``EventTriggeredNmpc``) when ``comm`` is active; returns the ``(wrench, lambda)`` ports the
    allocator reads. ``payload_weight``: ``m_L g`` (N), the channel's output before a plan."""
    if not comm.active:
        return nmpc_system.GetOutputPort("wrench"), nmpc_system.GetOutputPort("lambda")
    ch = builder.AddNamedSystem("plan_channel", PlanChannel(
        comm, seed=seed, period=nmpc_system.period, n_lambda=nmpc_system.n_lambda, payload_weight=payload_weight,
        message_period=nmpc_system.message_period))
    builder.Connect(nmpc_system.GetOutputPort("plan"), ch.GetInputPort("plan"))
    return ch.GetOutputPort("wrench"), ch.GetOutputPort("lambda")
