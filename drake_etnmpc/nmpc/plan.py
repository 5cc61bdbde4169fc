"""The NMPC's solution, :class:`Plan`, and the reference wrench its input cost tracks.

A plan is what the NMPC hands to the event-triggered system and what the team receives: the
predicted payload states and the wrench inputs over the horizon (docs/nmpc.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drake_etnmpc.core.rotations import cross, quat_normalize
from drake_etnmpc.core.state import Q_SLICE

__all__ = ["Plan", "wrench_reference"]


@dataclass
class Plan:
    """An NMPC solution: predicted states and inputs over the horizon.

    Attributes:
        t0: time of ``states[0]`` (s).
        dt: step (s).
        states: (H + 1, 13) predicted payload states ``[p, q, v, Ω]``.
        inputs: (H, 6 + n_lambda) ``[F world (N), M body (N m), λ]``, held
            constant over each step.
        horizon: ``H``.
        cost: objective value at the returned point.
        success: the solver converged and the point satisfies the constraints.
        status: solver status text.
        iterations: SQP: QPs solved; SNOPT/IPOPT: evaluations of the
            constraint Jacobian (≈ iterations; pydrake does not report the
            iteration count of these solvers).
        solve_time_s: wall time of ``solve`` (s), updates included.
        solver: ``"snopt"``, ``"ipopt"`` or ``"osqp"``.
        max_violation: largest constraint violation at the returned point
            (state units for dynamics, N and m for the norm constraints).
        u_prev: the input ``U_(-1)`` the rate term of ``U_0`` was measured
            against (``None`` for plans not made by :class:`PayloadNmpc`).
    """

    t0: float
    dt: float
    states: np.ndarray
    inputs: np.ndarray
    horizon: int
    cost: float
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    solver: str
    max_violation: float = float("nan")
    u_prev: np.ndarray | None = None

    def input_at(self, t: float) -> np.ndarray:
        """Input held at time ``t`` (zero-order hold, clamped to the stages)."""
        k = int(math.floor((t - self.t0) / self.dt + 1e-9))
        k = min(max(k, 0), self.horizon - 1)
        return self.inputs[k].copy()

    def state_at(self, t: float) -> np.ndarray:
        """Predicted state at ``t``: linear interpolation, unit quaternion."""
        s = min(max((t - self.t0) / self.dt, 0.0), float(self.horizon))
        k = min(int(math.floor(s)), self.horizon - 1)
        a = s - k
        x = (1.0 - a) * self.states[k] + a * self.states[k + 1]
        x[Q_SLICE] = quat_normalize(x[Q_SLICE])
        return x

    def states_at(self, ts: np.ndarray) -> np.ndarray:
        """:meth:`state_at` of every time in ``ts`` (T,): (T, 13), the same arithmetic batched."""
        s = np.clip((np.asarray(ts, dtype=float) - self.t0) / self.dt, 0.0, float(self.horizon))
        k = np.minimum(np.floor(s).astype(int), self.horizon - 1)
        a = (s - k)[:, None]
        x = (1.0 - a) * self.states[k] + a * self.states[k + 1]
        x[:, Q_SLICE] = quat_normalize(x[:, Q_SLICE])
        return x

    def inputs_at(self, ts: np.ndarray) -> np.ndarray:
        """:meth:`input_at` of every time in ``ts`` (T,): (T, nu)."""
        k = np.floor((np.asarray(ts, dtype=float) - self.t0) / self.dt + 1e-9).astype(int)
        return self.inputs[np.clip(k, 0, self.horizon - 1)]


def wrench_reference(system, ref) -> np.ndarray:
    """Reference wrench ``[mL(a + g e3), JL α + Ω × JL Ω]`` (T, 6) of a RefSample batch."""
    F = system.payload_mass * (ref.acceleration + np.array([0.0, 0.0, system.gravity]))
    Jw = ref.omega @ system.payload_inertia.T
    M = ref.alpha @ system.payload_inertia.T + cross(ref.omega, Jw)
    return np.concatenate([F, M], axis=-1)

