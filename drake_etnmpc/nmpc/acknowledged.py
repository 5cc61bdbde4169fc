"""The robust NMPC's side of an acknowledged, lossy channel to the team (docs/robust.md, "Under
``[comm]``").

At each check the NMPC reads the team's newest message (``faults.PlanChannel`` output
``received_plan``). Every message due by then (sent ``delay`` earlier) and sent after the team's
newest is lost: it leaves the NMPC's record of what was sent, and the plan goes again if the
lost one was the newest message of the current plan. (With a delay longer than the period a
message is often followed by the next one before it is due, so not only the newest is looked
at.) A check without a new plan sends at most one :class:`~drake_etnmpc.nmpc.broadcast.PlanMessage`:
the ancillary correction set at that check, with the plan again when the team does not hold it.
Between checks (on a lossy link), :meth:`AcknowledgedLink.retry` sends a lost message again at once,
and under a delay (``repeat``) every new plan a second time at the first step after its send: its
loss is known only ``delay`` later, when a resend would arrive ``2 delay`` late.
"""
from __future__ import annotations

import dataclasses

from drake_etnmpc.nmpc.broadcast import WRENCH_SIZE, PlanMessage, sent_time, trimmed_history, with_correction_ended

__all__ = ["AcknowledgedLink"]

_TIME_TOL = 1e-9


class AcknowledgedLink:
    """The bookkeeping of an acknowledged channel on an ``EventTriggeredNmpc`` run state.

    The run state ``s`` is any frozen dataclass with the fields ``plan``, ``message``,
    ``history``, ``feedback``, ``correction_log``, ``offset_log``, ``messages_sent``,
    ``floats_sent``, ``losses_seen``, ``message_times`` and ``resent_times``
    (``et_nmpc.NmpcRunState``); the methods return a changed copy.

    Args:
        delay: the channel's delay (s): when a message is due.
        n_lambda: 3N − 6 (the size of a plan's stage, for the floats sent).
        history_span: the messages kept in the history: those of the last ``history_span``
            seconds and the one in use before them (:func:`~drake_etnmpc.nmpc.broadcast.trimmed_history`).
        repeat: each new plan goes again at the first step between checks (:meth:`retry`), before
            its loss can be known (under a delay, ``delay`` after its send).
        period: how long the team holds a correction (the trigger period ``h``): a message
            without one sent while one is held ends it (the team applies its newest message).
    """

    def __init__(self, delay: float, n_lambda: int, history_span: float, *, repeat: bool = False,
                 period: float = 0.0):
        self.delay = float(delay)
        self.repeat = bool(repeat)
        self.period = float(period)
        self.stage_floats = WRENCH_SIZE + int(n_lambda)
        self.history_span = float(history_span)

    def acknowledge(self, s, team, t: float) -> tuple:
        """``(s, resend)`` at the check at ``t`` given the team's newest message ``team`` (None:
        none yet): each due message sent after it leaves the history and, with a correction, the
        corrections in flight; ``resend``: the newest message was lost and the team's plan is not
        the current one."""
        t_team = sent_time(team) if team is not None else -float("inf")
        lost = [m for m in s.history
                if sent_time(m) + self.delay <= t + _TIME_TOL and sent_time(m) > t_team + _TIME_TOL]
        if not lost:
            return s, False
        lost_ids = {id(m) for m in lost}
        newest_lost = id(s.message) in lost_ids
        resend = newest_lost and (team is None or abs(float(team.t0) - float(s.plan.t0)) >= _TIME_TOL)
        # The payload receives neither those corrections nor the ends of a held one that a lost
        # plan (or a copy of it) would have made: the log's entries at their send times go.
        t_lost = {sent_time(m) for m in lost}
        changes = dict(history=tuple(m for m in s.history if id(m) not in lost_ids),
                       losses_seen=s.losses_seen + len(lost))
        if any(e[0] in t_lost for e in s.correction_log + s.offset_log):
            changes.update(correction_log=tuple(e for e in s.correction_log if e[0] not in t_lost),
                           offset_log=tuple(e for e in s.offset_log if e[0] not in t_lost))
            if newest_lost and getattr(s.message, "correction", None) is not None:
                changes.update(feedback=None)
        return dataclasses.replace(s, **changes), resend

    def retry(self, s, team, t: float):
        """``s`` at ``t`` between checks: the last message, if found lost, goes again at once with
        what it carried (the plan when the team does not hold it, the correction, re-logged at
        ``t``); unchanged when it was not lost or not yet due. With ``repeat`` a new plan (the last
        message, sent at its solve) goes again at the first such step whatever is known."""
        msg = s.message
        after, resend = self.acknowledge(s, team, t)
        if self.repeat and msg is s.plan:  # a new plan (sent at its check) again: its loss is known D later
            return self.send(after, t, True)
        if after.losses_seen == s.losses_seen:
            return s
        if any(m is msg for m in after.history):  # an older message was lost, not the last one
            return after
        fb = getattr(msg, "correction", None)
        if fb is not None:
            t_lost = sent_time(msg)
            after = dataclasses.replace(
                after, feedback=fb,
                correction_log=after.correction_log + tuple((t, f) for tk, f in s.correction_log if tk == t_lost),
                offset_log=after.offset_log + tuple((t, f) for tk, f in s.offset_log if tk == t_lost))
        return self.send(after, t, resend)

    def send(self, s, t: float, resend: bool):
        """``s`` after the message of a check at ``t`` without a new plan: the correction set at
        this check (``s.feedback``, with the plan's id), and the plan again when ``resend``;
        nothing when neither. Floats counted: the correction's, the plan's when it goes again."""
        if s.feedback is None and not resend:
            return s
        msg = PlanMessage(s.plan, t, s.feedback)
        floats = (int(s.plan.horizon) * self.stage_floats if resend else 0) + (
            WRENCH_SIZE if s.feedback is not None else 0)
        if s.feedback is None:  # a held correction ends when this message arrives
            s = with_correction_ended(s, t, self.period)
        return dataclasses.replace(
            s, message=msg, history=trimmed_history(s.history + (msg,), t, self.history_span),
            messages_sent=s.messages_sent + 1,
            floats_sent=s.floats_sent + floats, message_times=s.message_times + (float(t),),
            resent_times=s.resent_times + ((float(t),) if resend else ()))
