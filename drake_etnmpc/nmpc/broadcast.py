"""What the event-triggered NMPC broadcast, and what the payload received from it.

Under an input delay ``L`` a plan is broadcast as a :class:`LeadPlan` whose delayed channels lead
the plan's stages by ``L``. :class:`Broadcast` reconstructs from the recent plans and ancillary
corrections what was sent at a time and what the payload received over an interval (the
delayed channels as sent ``L`` earlier): the ``u_prev`` and ``u_committed`` of a solve request
(docs/nmpc.md, "Input delay and committed stages").
"""
from __future__ import annotations

import dataclasses

import copy

import numpy as np

from drake_etnmpc.core.shared_value import SharedWhenCopied

__all__ = ["LeadPlan", "PlanMessage", "Broadcast", "frozen_plan", "sent_time", "trimmed_history", "held_correction",
           "with_correction_ended", "WRENCH_SIZE"]

#: Size of the wrench part ``[F world, M body]`` of an input ``[F, M, λ]``.
WRENCH_SIZE = 6


def frozen_plan(plan):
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
    hold. Whoever applies a broadcast plan (the allocator through the ET-NMPC's
    outputs, or a communication channel holding the plan) applies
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


class PlanMessage(SharedWhenCopied):
    """A message to the team sent at ``sent_at`` without a new solve: the current plan again, and
    the ancillary correction to add for one period (None: none).

    Everything else is the wrapped plan's (its ``t0``, stages and ``input_at``). A communication
    channel draws the message's loss from its send time, and the team orders its messages by it
    (:func:`sent_time`). The plan part costs nothing when the team already holds that plan.
    """

    __slots__ = ("_plan", "sent_at", "correction")

    def __init__(self, plan, sent_at: float, correction: np.ndarray | None = None):
        self._plan = plan.plan if isinstance(plan, PlanMessage) else plan
        self.sent_at = float(sent_at)
        self.correction = correction

    def __getattr__(self, name):
        return getattr(self._plan, name)

    @property
    def plan(self):
        """The plan the message carries."""
        return self._plan


def sent_time(message) -> float:
    """When ``message`` (a broadcast plan, or a :class:`PlanMessage`) was sent: its ``sent_at``,
    else its solve time ``t0``."""
    return float(message.sent_at) if isinstance(message, PlanMessage) else float(message.t0)


def trimmed_history(history: tuple, t: float, span: float, time=None) -> tuple:
    """``history`` (in send order) without what no reconstruction needs at ``t`` or later: the
    entries of before ``t − span`` but the newest of them (the one in use at ``t − span``). By
    time, not by count: resends, copies and corrections add entries to a window of the same length.
    ``time``: an entry's time (None: a message's :func:`sent_time`; for a log of ``(t_k, ΔF)``, a
    function returning ``t_k``)."""
    time = sent_time if time is None else time
    cut = t - span - 1e-9
    old = 0
    for k, m in enumerate(history):
        if time(m) < cut:
            old = k
        else:
            break
    return history[old:]


def held_correction(log, t: float, period: float):
    """The ancillary correction of ``log`` (``((t_k, ΔF), ...)``, oldest first) held at ``t``: the
    newest one sent by ``t``, for one ``period`` from its send; None when there is none."""
    for tk, fb in reversed(log):
        if tk <= t + 1e-9:
            return fb if t < tk + period - 1e-9 else None
    return None


def with_correction_ended(s, t: float, period: float):
    """Run state ``s`` (fields ``correction_log``, ``offset_log``) with the correction held at ``t``
    ended there, a zero entry at ``t`` in both logs (``s`` when none is held): a message without
    a correction (a new plan, a plan sent again) is the team's newest once it arrives, and the
    team drops the correction it held, so the record does too."""
    if held_correction(s.correction_log, t, period) is None:
        return s
    zero = np.zeros(WRENCH_SIZE)
    zero.flags.writeable = False
    end = ((float(t), zero),)
    return dataclasses.replace(s, correction_log=s.correction_log + end, offset_log=s.offset_log + end)


class Broadcast:
    """The inputs sent and received, reconstructed from the broadcast plans and corrections.

    Args:
        idle_input: the input ``[F, M, λ]`` sent before the first plan (the hover wrench).
        period: the trigger period ``h`` (s): an ancillary correction is held for one period.
        lead: the input delay ``L`` (s) of the delayed channels (0: none).
        lead_mask: (6 + n_lambda,) bool, the delayed channels.
        arrival: how late (s) a message reaches the team (``[comm] delay`` when the NMPC models
            it): the team applies, at ``t``, the newest message sent by ``t - arrival``.

    ``history`` is the tuple of recent broadcast plans, oldest first; ``log`` the tuple of
    recent corrections ``(t_k, ΔF (6,))``, oldest first.
    """

    def __init__(self, idle_input: np.ndarray, period: float, lead: float, lead_mask: np.ndarray,
                 arrival: float = 0.0):
        self.idle_input = np.asarray(idle_input, dtype=float)
        self.period = float(period)
        self.lead = float(lead)
        self.lead_mask = lead_mask
        self.arrival = float(arrival)

    def sent_input(self, plan, t: float) -> np.ndarray:
        """The input sent at ``t`` by a broadcast plan (the idle input without one)."""
        if plan is None:
            return self.idle_input.copy()
        return np.array(plan.input_at(t), dtype=float)

    @staticmethod
    def plan_active(history, t: float):
        """The plan in use at time ``t``: the latest of ``history`` sent at or before ``t``
        (:func:`sent_time`: a plan's ``t0``, a :class:`PlanMessage`'s ``sent_at``)."""
        for plan in reversed(history):
            if sent_time(plan) <= t + 1e-9:
                return plan
        return None

    def correction_at(self, log, t: float):
        """The ancillary correction held at ``t`` (from ``log``), or None (:func:`held_correction`)."""
        return held_correction(log, t, self.period)

    def sent_total(self, history, log, t: float, messages_by: float | None = None) -> np.ndarray:
        """What was sent at ``t``: the plan's input plus the ancillary correction held then, of
        the messages sent by ``messages_by`` (default ``t``)."""
        by = t if messages_by is None else messages_by
        u = self.sent_input(self.plan_active(history, by), t)
        fb = self.correction_at(log, by)
        if fb is not None:
            u[:WRENCH_SIZE] += fb
        return u

    def applied_total(self, history, log, t: float) -> np.ndarray:
        """What the team applies at ``t``: :meth:`sent_total` of the messages it has by then
        (sent by ``t - arrival``)."""
        return self.sent_total(history, log, t, t - self.arrival)

    def received(self, history, log, t0: float, t1: float, samples: int = 20) -> np.ndarray:
        """Mean over ``[t0, t1)`` of the input the payload receives: what the team applies (plan
        and ancillary correction, :meth:`applied_total`), its delayed channels as applied ``L``
        earlier."""
        acc = np.zeros(self.idle_input.size)
        for tau in t0 + (np.arange(samples) + 0.5) * (t1 - t0) / samples:
            u = self.applied_total(history, log, tau)
            if self.lead:
                u[self.lead_mask] = self.applied_total(history, log, tau - self.lead)[self.lead_mask]
            acc += u
        return acc / samples
