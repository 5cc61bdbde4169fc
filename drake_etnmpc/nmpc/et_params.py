"""EtNmpcParams: what :class:`~drake_etnmpc.nmpc.et_nmpc.EventTriggeredNmpc` takes of a scenario."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from drake_etnmpc.config.params import NmpcParams, ReferenceParams, TriggerParams
from drake_etnmpc.config.scenario import Scenario
from drake_etnmpc.nmpc.broadcast import WRENCH_SIZE

__all__ = ["EtNmpcParams"]


@dataclass(frozen=True, eq=False)
class EtNmpcParams:
    """What :class:`~drake_etnmpc.nmpc.et_nmpc.EventTriggeredNmpc` takes of a scenario.

    Attributes:
        trigger: the trigger (α, β, σ, weights, ε, period, the ancillary feedback's settings).
        nmpc: the NMPC's parameters: ``horizon_min`` (horizon rule), and the weights and
            tension bounds the ancillary feedback uses.
        reference: the reference of the predicted tracking errors (and of the predicted
            state before the first plan).
        payload_mass: kg; the hover wrench sent before the first plan, the feedback's model.
        gravity: m/s².
        attachments: (N, 3) attachment points (payload frame, m), for the feedback's
            tension check.
        ack_delay: robust variant under ``[comm]``: the channel's delay (s); the NMPC reads the
            team's acknowledged message (input ``team_plan``), resends a plan lost on the way and
            sends the ancillary correction as a message. None: no acknowledgement (the paper's
            scheme, and no ``[comm]``).
        ack_substeps: on a lossy acknowledged channel, the steps per period at which a lost
            message goes again (``[trigger] resend_substeps``); 1: at the next check only.
        ack_repeat: on a lossy acknowledged channel with a delay longer than one of those steps,
            each new plan goes again at the first of them (``[trigger] repeat_plans``; a shorter
            delay has its loss known there already).
    """

    trigger: TriggerParams
    nmpc: NmpcParams
    reference: ReferenceParams
    payload_mass: float
    gravity: float
    attachments: np.ndarray
    ack_delay: float | None = None
    ack_substeps: int = 1
    ack_repeat: bool = False

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> "EtNmpcParams":
        """The parameters of ``scenario``; ``[nmpc] robust`` turns the feedback between solves on
        (under ``[comm]`` it travels in the messages; docs/robust.md)."""
        sysp = scenario.system
        trigger = scenario.trigger
        if scenario.feedback_between_solves and not trigger.ancillary:
            trigger = dataclasses.replace(trigger, ancillary=True)
        ack_delay = float(scenario.comm.delay) if scenario.nmpc.robust and scenario.comm.active else None
        lossy = ack_delay is not None and scenario.comm.loss_probability > 0.0
        return cls(trigger=trigger, nmpc=scenario.nmpc, reference=scenario.reference,
                   payload_mass=sysp.payload_mass, gravity=sysp.gravity, attachments=sysp.attachments,
                   ack_delay=ack_delay, ack_substeps=int(trigger.resend_substeps) if lossy else 1,
                   ack_repeat=bool(lossy and trigger.repeat_plans and trigger.resend_substeps > 1
                                   and ack_delay > (trigger.period or scenario.nmpc.dt) / trigger.resend_substeps + 1e-12))

    @property
    def robust(self) -> bool:
        """The robust variant (``[nmpc] robust``): estimate, disturbance and covariance inputs."""
        return bool(self.nmpc.robust)

    @property
    def hover_wrench(self) -> np.ndarray:
        """``[0, 0, m_L g, 0, 0, 0]``: the wrench that holds the payload."""
        w = np.zeros(WRENCH_SIZE)
        w[2] = self.payload_mass * self.gravity
        return w
