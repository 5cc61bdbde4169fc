"""Ancillary feedback about the stored plan between solves (opt-in, ``[trigger] ancillary``).

The paper's ET-NMPC (DESIGN.md 3.2) applies the stored plan open loop between
solves. Whatever the plan did not predict (the force the cable layer really
delivers, disturbances) then grows unchecked for the whole open-loop window,
0.6-0.9 s at the default horizons, and the event-triggered error settles at
2-6x the periodic one (the project's target: at most 1.25x). This module
is the standard remedy of tube MPC (Mayne, Seron and Raković, Automatica
2005) that robust
event-triggered MPC builds on (Brunner, Heemels and Allgöwer, IEEE TAC 2017):
``u(k) = u*(k|k_j) + K (x(k) − x*(k|k_j))``, a fixed linear
feedback on the deviation of the measured state from the plan's prediction,
added to the plan's input at every trigger check. It needs no message: every
robot that checks the trigger has the measured state and the plan, and can
compute the same correction.

What it acts on. Only the translational part of the payload, which is the
part of the prediction model that is linear. Per horizontal axis the model is
the NMPC's own:

* cable lag (``[nmpc] cable_lag_wn > 0``): the state ``(p, v, lag)`` of
  :class:`~drake_etnmpc.nmpc.cable_lag.CableLag`, the lag part being the difference
  between the lag state under what was sent (corrections included) and the
  one under the plan alone;
* input delay ``L`` (the default): the correction reaches the payload ``L``
  later, like the plan's horizontal force, so the state is ``(p, v, c_1, …,
  c_D)`` with the corrections sent over the last ``D = floor(L / h) + 1``
  checks that the plan does not know of (:func:`delay_matrices`, exact for
  held corrections). The ET-NMPC counts the corrections in what the payload
  receives, so a solve's committed inputs contain those in flight.

Vertically (not delayed in either model) the double integrator ``(p_z, v_z)``.
The attitude stays open loop. The gain is the infinite-horizon discrete LQR
gain at the trigger period ``h`` (Drake's
``DiscreteTimeLinearQuadraticRegulator``) with the NMPC's own stage weights,
``Q = q_scale · diag(q_position, q_velocity, 0…)`` and ``R = r_force``: with
``q_scale = 1`` it is the unconstrained limit of what a re-solve every ``h``
would do about the plan. A correction that would take a commanded cable force
outside the NMPC's tension bounds is scaled down (:meth:`AncillaryFeedback.limited`;
it never had to on the scenarios below).

A static gain that ignores the delay does not work: on paper-circle a PD
correction with per-unit-mass gains kp = 16 s⁻², kd = 8 s⁻¹, added without
counting it in the committed inputs, made the loose preset diverge and
doubled the medium error (1.24 against 0.63 mm).

Measured (paper-circle 15 s, OSQP, RMSE after 2 s with solves). Input-delay
model (paper-circle, ``[trigger] ancillary = true``): periodic 0.284 mm (150);
without the feedback loose / medium / tight 1.628 (26) / 0.634 (30) / 0.337
(49); with it (q_scale 3) 0.618 (26) / 0.280 (30) / 0.281 (48), q_scale 1
0.484 / 0.293 / 0.287. Loose keeps its slower start transient (2-3 s: 2.2 mm,
the plan's own error, which the feedback does not touch); from 3 s on every
condition stays within 0.13 mm (periodic 0.10-0.12). Cable-lag model (scenario
``paper-circle-ancillary``: the lag model with ``r_force = 30``, see its file):

============  ==========  ============  ============  ============
q_scale       periodic    loose         medium        tight
============  ==========  ============  ============  ============
no feedback   0.220 mm    0.907 (18)    0.600 (21)    0.245 (46)
1             0.220       0.262 (17)    0.251 (21)    0.212 (42)
3 (default)   0.220       0.186 (17)    0.207 (21)    0.201 (42)
============  ==========  ============  ============  ============

The periodic NMPC solves at every check, so there the feedback acts only
after a failed solve, about the plan kept (its column is the same with and
without the feedback).
The event-triggered runs beat it after 2 s because their start transient
(2-3 s) settles faster, while from 5 s on their error stays about 1.8x the
periodic one (0.16 against 0.09 mm; tight 0.06). With the lag model and
``r_force = 25`` the sweep of ``q_scale`` 1 / 3 / 10 gave loose 0.24 / 0.17 / 0.15 mm and medium
0.22 / 0.19 / 0.16 mm (periodic 0.18 mm); there, under the ``sensor-noise``
scenario, 10 amplified the noise (medium 20 mm against 12.5 mm without the
feedback) and 3 did not (12.5 mm); on ``wind-gust`` and ``mass-change``
every gain helped (medium 104 -> 83 mm and 68 -> 48 mm at 3). Hence the
default ``q_scale = 3``.

On ``obstacle`` (OSQP, 6 s; measured before that scenario got ``[nmpc]
r_lambda_rate = 3000`` and the ET-NMPC kept its full horizon where the
reference ahead is not admissible; with both, every run of the delay model is
clear and taut with and without the feedback, see the README section
"Obstacle") every event-triggered run without the feedback kept slackening
cables from the avoidance on (84-161 slack events; the periodic NMPC none);
with it and the delay model medium and tight stayed taut and clear of the
cylinder (2.6 and 6.8 cm), loose was clear (5.0 cm, against −0.9 cm and 3
failed solves without) but still slackened. With the lag model the ET medium
run lost track (119 failed solves, 15 s), and the lag model alone failed
solves there too.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from pydrake.systems.controllers import DiscreteTimeLinearQuadraticRegulator

from drake_etnmpc.control.allocation import cable_forces_body
from drake_etnmpc.core.state import P_SLICE, V_SLICE

if TYPE_CHECKING:
    from drake_etnmpc.nmpc.cable_lag import CableLag
    from drake_etnmpc.config.params import NmpcParams

__all__ = ["AncillaryFeedback", "delay_matrices", "significant"]


_SCALES = np.linspace(1.0, 0.0, 21)


def _force_interval(h: float, m: float, a: float, b: float) -> np.ndarray:
    """``(Δp, Δv)`` at the end of a step ``h`` of a unit force on mass ``m`` acting over
    ``[a, b)`` of the step (``0 ≤ a ≤ b ≤ h``)."""
    return np.array([((h - a) ** 2 - (h - b) ** 2) / (2.0 * m), (b - a) / m])


def delay_matrices(h: float, m: float, delay: float):
    """``(A, B)`` of one check step of a horizontal axis whose force arrives ``delay`` late.

    State ``z = (p, v, c_1, …, c_D)``, ``c_i`` the correction sent ``i`` checks ago,
    ``D = floor(delay / h) + 1``; input: the correction sent now. With ``delay = d h + r``
    (``0 ≤ r < h``), over the step the payload receives ``c_{d+1}`` for the first ``r``
    seconds and then ``c_d`` (the input itself when ``d = 0``); exact for held corrections.
    """
    d = int(np.floor(delay / h + 1e-9))
    r = max(delay - d * h, 0.0)
    D = d + 1
    A = np.zeros((2 + D, 2 + D))
    B = np.zeros((2 + D, 1))
    A[:2, :2] = [[1.0, h], [0.0, 1.0]]
    A[:2, 1 + D] += _force_interval(h, m, 0.0, r)  # c_D = c_{d+1}
    if d >= 1:
        A[:2, 1 + d] += _force_interval(h, m, r, h)  # c_d
    else:
        B[:2, 0] = _force_interval(h, m, r, h)
    B[2, 0] = 1.0  # c_1 <- the correction sent now
    for k in range(1, D):
        A[2 + k, 1 + k] = 1.0  # c_{k+1} <- c_k
    return A, B


def significant(e, std) -> np.ndarray:
    """``e · e² / (e² + σ²)`` per entry: the part of a deviation ``e`` of the estimate from the plan
    that its own error (standard deviation ``σ``) does not explain (docs/robust.md, "Feedback
    between solves"): about ``e`` for ``|e| ≫ σ``, about ``e³/σ²`` (nothing) for ``|e| ≪ σ``."""
    e = np.asarray(e, dtype=float)
    e2 = e * e
    s2 = np.asarray(std, dtype=float) ** 2
    return np.where(e2 + s2 > 0.0, e * e2 / np.maximum(e2 + s2, 1e-300), 0.0)


class AncillaryFeedback:
    """The ancillary force correction ``ΔF = −K (ξ − ξ*)`` of the module docstring.

    The horizontal model is the NMPC's: the cable lag (``lag``) or the input delay
    (``delay`` seconds, 0 for none; :func:`delay_matrices`).

    Args:
        mass: payload mass (kg), the NMPC's model.
        weights: the NMPC's parameters (``q_position``, ``q_velocity``, ``r_force``).
        period: the trigger period ``h`` (s), the feedback's sample-and-hold period.
        q_scale: factor on the state weights (> 0).
        lag: the NMPC's cable-lag model of the horizontal force, or None.
        delay: the NMPC's input delay of the horizontal force (s) when ``lag`` is None.
    """

    def __init__(self, mass: float, weights: "NmpcParams", period: float, q_scale: float, *,
                 lag: "CableLag | None" = None, delay: float = 0.0):
        if not q_scale > 0.0:
            raise ValueError(f"q_scale = {q_scale}: must be > 0")
        if not period > 0.0:
            raise ValueError(f"period = {period}: must be > 0")
        if not delay >= 0.0:
            raise ValueError(f"delay = {delay}: must be >= 0")
        self.lag = lag
        self.delay = 0.0 if lag is not None else float(delay)
        self.period = h = float(period)
        m = float(mass)
        R = np.array([[float(weights.r_force)]])
        qp, qv = q_scale * float(weights.q_position), q_scale * float(weights.q_velocity)
        if lag is not None:  # s = (p, v, lag) over one held step of the command
            Phi, Gam = lag.matrices(h)
            Ah, Bh = Phi, Gam[:, None]
            self.n_past = 0
        else:
            Ah, Bh = delay_matrices(h, m, self.delay)
            self.n_past = Ah.shape[0] - 2
        Q = np.diag(np.r_[qp, qv, np.zeros(Ah.shape[0] - 2)])
        self.K_horizontal, _ = DiscreteTimeLinearQuadraticRegulator(Ah, Bh, Q, R)
        # Vertical axis: the double integrator (the vertical force acts at once in both models).
        A = np.array([[1.0, h], [0.0, 1.0]])
        B = np.array([[0.5 * h * h / m], [h / m]])
        self.K_vertical, _ = DiscreteTimeLinearQuadraticRegulator(A, B, np.diag([qp, qv]), R)
        self._mats = (Ah, Bh, A, B)

    def closed_loop_matrices(self):
        """``(horizontal, vertical)`` closed-loop step matrices ``A − B K`` (for checks)."""
        Ah, Bh, A, B = self._mats
        return Ah - Bh @ self.K_horizontal, A - B @ self.K_vertical

    def limited(self, delta: np.ndarray, u_sent: np.ndarray, R: np.ndarray, alloc, t_min: float,
                t_max: float) -> tuple[np.ndarray, float]:
        """``(s Δ, s)``: the correction scaled by the largest ``s`` of ``1, 0.95, …, 0`` for which
        the cable forces commanded with it stay within ``[t_min, t_max]``.

        The forces are those of DESIGN.md 3.1 for the wrench sent plus ``s Δ``: ``P⁺ [Rᵀ(F +
        s ΔF); M] + Nₚ λ`` (``u_sent = [F, M, λ]``, ``R`` the payload attitude, ``alloc`` the
        :class:`~drake_etnmpc.control.allocation.AllocationMatrices`). A cable already outside the
        bounds without the correction only has to get no further outside.
        """
        u = np.asarray(u_sent, dtype=float)
        m0 = cable_forces_body(alloc, np.r_[R.T @ u[:3], u[3:6]], u[6:])
        d = (alloc.P_pinv[:, :3] @ (R.T @ delta[:3])).reshape(m0.shape)  # the forces' part from ΔF
        s = _SCALES[:, None, None]
        t = np.linalg.norm(m0[None] + s * d[None], axis=-1)  # (scales, N)
        t0 = t[-1]
        over = np.maximum(t - t_max, 0.0) + np.maximum(t_min - t, 0.0)
        ok = np.all(over <= np.maximum(t0 - t_max, 0.0) + np.maximum(t_min - t0, 0.0) + 1e-12, axis=1)
        k = int(np.argmax(ok))  # the first (largest) scale that is fine; s = 0 always is
        return _SCALES[k] * delta, float(_SCALES[k])

    def correction(self, x_meas, x_pred, *, lag_state=None, plan_lag_state=None, past=None,
                   std=None) -> np.ndarray:
        """The wrench correction (6,): ``[ΔF world (N), 0, 0, 0]``.

        Args:
            x_meas, x_pred: measured and predicted payload states (13,).
            lag_state: lag model: the lag state under what was sent (``CableLag.size``).
            plan_lag_state: lag model: the lag state under the plan alone.
            past: delay model: ``(n_past, 2)`` horizontal corrections sent 1 … n_past
                checks ago that the plan does not know of (zero rows for the others);
                None: all zero.
            std: robust variant: the estimate's standard deviations (at least 9: ``[p, θ, v]``
                per axis); each position and velocity deviation ``e`` is then shrunk to
                :func:`significant` ``(e, σ)``. None: used as it is.
        """
        e = np.asarray(x_meas, dtype=float) - np.asarray(x_pred, dtype=float)
        ep, ev = e[P_SLICE], e[V_SLICE]
        if std is not None:
            sd = np.asarray(std, dtype=float)
            ep, ev = significant(ep, sd[0:3]), significant(ev, sd[6:9])
        if self.lag is not None:
            extra = (np.asarray(lag_state, dtype=float) - np.asarray(plan_lag_state, dtype=float)
                     ).reshape(self.lag.n, 2)
        else:
            extra = np.zeros((self.n_past, 2)) if past is None else np.asarray(past, dtype=float)
        S = np.vstack([ep[:2], ev[:2], extra])  # (2 + extra, 2): columns x, y
        out = np.zeros(6)
        out[:2] = -(self.K_horizontal @ S)[0]
        out[2] = -(self.K_vertical @ np.array([ep[2], ev[2]]))[0]
        return out
