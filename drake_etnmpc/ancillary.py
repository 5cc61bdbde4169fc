"""Ancillary feedback about the stored plan between solves (opt-in, ``[trigger] ancillary``).

The paper's ET-NMPC (DESIGN.md 3.2) applies the stored plan open loop between
solves. Whatever the plan did not predict (the force the cable layer really
delivers, disturbances) then grows unchecked for the whole open-loop window,
0.6-0.9 s at the default horizons, and the event-triggered error settles at
2-6x the periodic one (issue #5). This module is the standard remedy of
tube MPC (Mayne, Seron and Raković, Automatica 2005) that robust
event-triggered MPC builds on (Brunner, Heemels and Allgöwer, IEEE TAC 2017):
``u(k) = u*(k|k_j) + K (x(k) − x*(k|k_j))``, a fixed linear
feedback on the deviation of the measured state from the plan's prediction,
added to the plan's input at every trigger check. It needs no message: every
robot that checks the trigger has the measured state and the plan, and can
compute the same correction.

What it acts on. Only the translational part of the payload, which is the
part of the prediction model that is linear: per horizontal axis the state
``(p, v, lag)`` of :class:`~drake_etnmpc.nmpc.CableLag` (double integrator
behind the cable-lag model, the lag state being the difference between the
lag state under what was sent, feedback included, and the one under the plan
alone), vertically the double integrator ``(p_z, v_z)``. The attitude stays
open loop. The gain is the infinite-horizon discrete LQR gain at the trigger
period ``h`` (Drake's ``DiscreteTimeLinearQuadraticRegulator``) with the
NMPC's own stage weights, ``Q = q_scale · diag(q_position, q_velocity, 0)``
and ``R = r_force``: with ``q_scale = 1`` it is the unconstrained limit of
what a re-solve every ``h`` would do about the plan.

Why the lag model is required. With the pure input delay (the default
model) the correction, like the plan's horizontal force, reaches the payload
``L = 0.23 s`` later, which a static gain does not know. On paper-circle a
PD correction with per-unit-mass gains kp = 16 s⁻², kd = 8 s⁻¹ made the loose
preset diverge and doubled the medium error (1.24 against 0.63 mm); 9 and 6
left loose at 10.6 mm. With the lag model the lag state makes the delay part of the LQR's
state, and the ET-NMPC propagates the lag state from what it sent, feedback
included, so the next plan starts from where the correction left the cables.

Measured (paper-circle 15 s, OSQP, RMSE after 2 s with solves; scenario
``paper-circle-ancillary``: the lag model with ``r_force = 30``, see its file):

============  ==========  ============  ============  ============
q_scale       periodic    loose         medium        tight
============  ==========  ============  ============  ============
no feedback   0.220 mm    0.907 (18)    0.600 (21)    0.245 (46)
1             0.220       0.262 (17)    0.251 (21)    0.212 (42)
3 (default)   0.220       0.186 (17)    0.207 (21)    0.201 (42)
============  ==========  ============  ============  ============

The periodic NMPC solves at every check, so the feedback never acts there.
The event-triggered runs beat it after 2 s because their start transient
(2-3 s) settles faster, while from 5 s on their error stays about 1.8x the
periodic one (0.16 against 0.09 mm; tight 0.06). With ``r_force = 25`` the
sweep of ``q_scale`` 1 / 3 / 10 gave loose 0.24 / 0.17 / 0.15 mm and medium
0.22 / 0.19 / 0.16 mm (periodic 0.18 mm); there, under the ``sensor-noise``
scenario, 10 amplified the noise (medium 20 mm against 12.5 mm without the
feedback) and 3 did not (12.5 mm); on ``wind-gust`` and ``mass-change``
every gain helped (medium 104 -> 83 mm and 68 -> 48 mm at 3). Hence the
default ``q_scale = 3``.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from pydrake.systems.controllers import DiscreteTimeLinearQuadraticRegulator

from .nmpc import P_IDX, V_IDX

if TYPE_CHECKING:
    from .nmpc import CableLag
    from .scenario import NmpcParams

__all__ = ["AncillaryFeedback"]


class AncillaryFeedback:
    """The ancillary force correction ``ΔF = −K (ξ − ξ*)`` of the module docstring.

    Args:
        lag: the NMPC's cable-lag model of the horizontal force.
        mass: payload mass (kg), the NMPC's model.
        weights: the NMPC's parameters (``q_position``, ``q_velocity``, ``r_force``).
        period: the trigger period ``h`` (s), the feedback's sample-and-hold period.
        q_scale: factor on the state weights (> 0).
    """

    def __init__(self, lag: "CableLag", mass: float, weights: "NmpcParams", period: float, q_scale: float):
        if not q_scale > 0.0:
            raise ValueError(f"q_scale = {q_scale}: must be > 0")
        if not period > 0.0:
            raise ValueError(f"period = {period}: must be > 0")
        self.lag = lag
        self.period = float(period)
        R = np.array([[float(weights.r_force)]])
        qp, qv = q_scale * float(weights.q_position), q_scale * float(weights.q_velocity)
        # Horizontal axes: s = (p, v, lag) over one held step of the command.
        Phi, Gam = lag.matrices(self.period)
        Q = np.diag(np.r_[qp, qv, np.zeros(lag.n)])
        self.K_horizontal, _ = DiscreteTimeLinearQuadraticRegulator(Phi, Gam[:, None], Q, R)
        # Vertical axis: the double integrator (the vertical force acts at once).
        h, m = self.period, float(mass)
        A = np.array([[1.0, h], [0.0, 1.0]])
        B = np.array([[0.5 * h * h / m], [h / m]])
        self.K_vertical, _ = DiscreteTimeLinearQuadraticRegulator(A, B, np.diag([qp, qv]), R)
        self._Phi, self._Gam, self._A, self._B = Phi, Gam, A, B

    def closed_loop_matrices(self):
        """``(horizontal, vertical)`` closed-loop step matrices ``Φ − Γ K`` (for checks)."""
        return (self._Phi - self._Gam[:, None] @ self.K_horizontal, self._A - self._B @ self.K_vertical)

    def correction(self, x_meas, x_pred, lag_state, plan_lag_state) -> np.ndarray:
        """The wrench correction (6,): ``[ΔF world (N), 0, 0, 0]``.

        Args:
            x_meas, x_pred: measured and predicted payload states (13,).
            lag_state: the lag state under what was sent (``CableLag.size``).
            plan_lag_state: the lag state under the plan alone.
        """
        e = np.asarray(x_meas, dtype=float) - np.asarray(x_pred, dtype=float)
        n = self.lag.n
        dy = (np.asarray(lag_state, dtype=float) - np.asarray(plan_lag_state, dtype=float)).reshape(n, 2)
        ep, ev = e[P_IDX], e[V_IDX]
        S = np.vstack([ep[:2], ev[:2], dy])  # (2 + n, 2): columns x, y
        out = np.zeros(6)
        out[:2] = -(self.K_horizontal @ S)[0]
        out[2] = -(self.K_vertical @ np.array([ep[2], ev[2]]))[0]
        return out
