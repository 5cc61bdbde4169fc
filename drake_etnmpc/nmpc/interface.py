"""The interface between :class:`~drake_etnmpc.nmpc.et_nmpc.EventTriggeredNmpc` and an NMPC, and the record
of one solve (:class:`SolveRecord`).

The event-triggered system asks for a plan with a :class:`SolveRequest` and relies on the
attributes of :class:`NmpcInterface` and nothing else: ``PayloadNmpc``, the fault-injecting
wrapper and the stand-ins of the tests all derive from it. An NMPC declares its lower-layer model
here (an input delay with committed stages, or a cable lag); the system then sends the delayed
channels early and fills in ``u_committed``, or propagates the lag state and fills in
``lag_state`` (docs/nmpc.md, "Input delay and committed stages" and "Cable lag").
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from drake_etnmpc.nmpc.cable_lag import CableLag
from drake_etnmpc.nmpc.plan import Plan

__all__ = ["SolveRequest", "SolveRecord", "NmpcInterface"]


@dataclass(frozen=True, eq=False)
class SolveRequest:
    """One solve the event-triggered system asks of its NMPC.

    Attributes:
        t: time of the solve (s); the plan starts here.
        x0: payload state (13,) ``[p, q, v, Ω]`` the plan starts from (the measurement).
        horizon: stages of the plan, ``1 ≤ horizon ≤ max_horizon``.
        u_prev: the input ``[F, M, λ]`` (6 + n_lambda,) the payload received over the last
            step, the reference of the input-rate term of ``U_0``.
        u_committed: with an input or plan arrival delay, the inputs (committed_stages, 6 +
            n_lambda) the payload receives over the first stages, already on their way; None
            otherwise.
        lag_state: with a cable lag, the lag state (``cable_lag.size``,) of the horizontal
            force the payload receives at ``t``; None otherwise.
        sqp_iterations: real-time QPs of this solve where the reference ahead is not
            admissible (OSQP; other solvers ignore it); None: the NMPC's own number.
        disturbance: the robust variant's estimated disturbance wrench ``[F_d world (N),
            M_d body (N m)]`` (6,) for the offset-free prediction; None: none.
    """

    t: float
    x0: np.ndarray
    horizon: int
    u_prev: np.ndarray | None = None
    u_committed: np.ndarray | None = None
    lag_state: np.ndarray | None = None
    sqp_iterations: int | None = None
    disturbance: np.ndarray | None = None


class NmpcInterface:
    """What :class:`~drake_etnmpc.nmpc.et_nmpc.EventTriggeredNmpc` uses of an NMPC.

    A subclass sets ``dt``, ``max_horizon`` and ``n_lambda`` and implements
    :meth:`solve_request`; the other members default to the paper's scheme (no input delay,
    no cable lag, every reference admissible).

    Attributes:
        dt: stage length (s) of the plans.
        max_horizon: the longest horizon (stages).
        n_lambda: null-space coefficients per stage, ``3N - 6``.
        input_delay: delay ``L`` (s) with which the lower layer realises the delayed channels
            (0: none).
        committed_stages: whole stages of ``L`` (plus ``arrival_delay``) a request fills in as
            ``u_committed``.
        arrival_delay: how late (s) a plan reaches the team (``Scenario.plan_arrival_delay``;
            0: at once); every channel of its first ``arrival_stages`` whole stages is committed.
        delayed_channels: (6 + n_lambda,) bool, the channels sent ``L`` early; None: all.
        cable_lag: the cable-lag model of F_x, F_y (exclusive with the delay), or None.
    """

    dt: float
    max_horizon: int
    n_lambda: int
    input_delay: float = 0.0
    committed_stages: int = 0
    arrival_delay: float = 0.0
    arrival_stages: int = 0
    delayed_channels: np.ndarray | None = None
    cable_lag: CableLag | None = None

    def reference_admissible(self, t: float, horizon: int) -> bool:
        """Whether the reference over ``[t, t + horizon dt]`` satisfies the NMPC's constraints
        (the horizon must not shrink where it does not)."""
        return True

    def solve_request(self, request: SolveRequest) -> Plan:
        """The plan for ``request``; never raises because of the solver (``success`` False)."""
        raise NotImplementedError(f"{type(self).__name__}.solve_request")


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
