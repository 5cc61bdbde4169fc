"""Event trigger and adaptive prediction horizon as pure functions (numpy only).

Paper §III-A and §III-C, eqs. 16 and 26–31; DESIGN.md section 3.2.

Notation. The trigger is checked at steps ``k`` (every ``h`` seconds). ``k_j``
is the step of the last successful NMPC solve, ``m = k − k_j`` the steps since
then, ``N_kj`` the horizon (in stages) of the plan computed at ``k_j``,
``ξ(k)`` the measured payload state and ``ξ*(k|k_j)`` the plan's prediction of
it.

Weighted state norm. A payload state is ``[p(3), q(4) wxyz, v(3), Ω(3)]``. Its
tangent representation has 12 entries ``[p, θ, v, Ω]`` where ``θ`` is a
rotation vector (rad): for one state, ``θ = log(R(q))``; for the difference of
two states ``x ⊖ x_ref``, ``θ = log(R(q_ref)ᵀ R(q))`` (body frame of
``q_ref``), i.e. the geodesic attitude difference, never ``q − q_ref``. Both
are invariant to the quaternion sign (``q`` and ``−q`` are the same attitude).
With block weights ``W = (w_p, w_q, w_v, w_Ω)`` (``TriggerParams.weights``)

    ‖e‖_W = sqrt(w_p |e_p|² + w_q |e_θ|² + w_v |e_v|² + w_Ω |e_Ω|²),

i.e. ``sqrt(eᵀ diag(W) e)``. The units mix (m, rad, m/s, rad/s); the weights
carry the scaling.

Trigger rule (:func:`should_trigger`), first match wins:

1. ``"first"``: ``k = 0`` or there is no plan yet (``k_j is None``);
2. ``"forced"``: the plan is used up, ``m ≥ N_kj`` (paper: trigger at
   ``k_j + N_kj``); this one ignores ``σ``;
3. ``"threshold"``: ``m ≥ σ`` and ``‖ξ(k) ⊖ ξ*(k|k_j)‖_W > α ‖ξ(k)‖_W + β``
   (paper eq. 16 with eq. 28's minimum inter-execution time ``σ``; robust variant: also before
   ``σ`` when the deviation exceeds ``sigma_waiver`` times the bound);
4. otherwise no trigger (cause ``None``).

Robust variant (``[nmpc] robust``, docs/robust.md): ``ξ(k)`` is the estimator's estimate and the
bound of rule 3 grows by ``κ σ_W``, ``σ_W = sqrt(tr(W P)) = ‖σ‖_W`` of the estimate's standard
deviations ``σ`` (the p, θ, v, Ω blocks of its covariance ``P``). For the estimate's own error
``ẽ`` (mean zero, covariance ``P``), ``E‖ẽ‖²_W = tr(W P)``, so by Markov's inequality
``P(‖ẽ‖_W > κ σ_W) ≤ 1/κ²`` (Gaussian: far less); by the triangle inequality a true deviation
within ``α‖ξ‖_W + β`` then fires the trigger with at most that probability: noise alone does not.

Predicted tracking error ``e*``. For the plan computed at ``k_j`` with states
``X_i`` at times ``t_j + i dt``, ``e*(k_j + i|k_j) = ‖X_i ⊖ ξ_ref(t_j + i dt)‖_W``
(predicted state against the reference, the same weighted norm), see
:func:`predicted_errors`. The terminal region is ``Ω_ε = {e : ‖e‖_W ≤ ε}``.

Horizon shrink (:func:`shrink_horizon`, paper eqs. 29–31), applied at the solve
at ``k_{j+1} = k_j + m`` with the previous plan's errors:

    N̂ = min{ i ∈ [0, N_kj − 1] : e*(k_j + i|k_j) ≤ ε }   (N̂ = N_kj when none)
    n = min(m − 1, N_kj − N̂)                             (n ≥ 0)
    N_next = max(N_min, N_kj − n)

so that ``k_{j+1} + N_next > k_j + N_kj`` (paper eq. 32, the end of the new
horizon lies beyond the old one) whenever ``N_min`` does not bind.

Grow-back (:func:`next_horizon`; the paper's rule only ever shrinks, so a
horizon that has reached ``N_min`` would stay there after a disturbance). The
horizon resets to ``N_max`` when any of

* the previous plan never entered the terminal region (no ``i < N_kj`` with
  ``e* ≤ ε``, i.e. ``N̂ = N_kj``): the horizon was too short for the tracking
  error to reach ``Ω_ε``, which the paper's stability argument requires; or
* the trigger fired on the threshold with a drift far beyond the bound,
  ``‖ξ ⊖ ξ*‖_W > grow_factor · (α‖ξ‖_W + β)`` (default ``grow_factor = 3``):
  the previous prediction, and hence its ``N̂``, no longer describes the
  payload (a disturbance, a model change); or
* the reference over the next ``N_max`` stages is not admissible
  (``admissible=False``: it violates the NMPC's constraints, e.g. it runs
  through an obstacle, :meth:`~drake_etnmpc.nmpc.payload_nmpc.PayloadNmpc.reference_admissible`).
  The shrink rule rests on a terminal region ``Ω_ε`` around the reference that
  lies inside the constraint set; where the reference leaves that set there is
  no such region, and a short horizon sees the constraint too late. Measured on
  ``obstacle`` (6 s, SNOPT): the loose preset shrank to 9 stages at 2.7 s,
  saw the cylinder 0.4 s later and put a quadrotor 10.8 cm inside it (59 slack
  events); with this rule it keeps 20 stages from 0.6 s to 5.0 s and passes.

Otherwise the shrink rule above holds, clamped to ``[N_min, N_max]``.
"""
from __future__ import annotations

import numpy as np

from drake_etnmpc.core.rotations import quat_error_vector, quat_normalize

__all__ = [
    "CAUSES",
    "GROW_BACK_FACTOR",
    "state_difference",
    "state_tangent",
    "weighted_tangent_norm",
    "weighted_state_norm",
    "trigger_error",
    "should_trigger",
    "predicted_errors",
    "shrink_horizon",
    "next_horizon",
]

#: The causes :func:`should_trigger` returns. A solve record's ``cause`` (and summary.json's
#: ``trigger_causes``) can also be ``"periodic"``: every solve after the first in the
#: periodic NMPC (:class:`~drake_etnmpc.nmpc.et_nmpc.EventTriggeredNmpc` ``mode="periodic"``),
#: which does not use this rule.
CAUSES = ("first", "forced", "threshold")
GROW_BACK_FACTOR = 3.0
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def state_difference(x: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
    """Tangent difference ``x ⊖ x_ref`` of payload states.

    Args:
        x: state(s) (..., 13) ``[p, q, v, Ω]``.
        x_ref: state(s) (..., 13), broadcast against ``x``.

    Returns:
        (..., 12) ``[p − p_ref (m), log(R_refᵀ R) (rad, body), v − v_ref (m/s),
        Ω − Ω_ref (rad/s)]``. Independent of the sign of either quaternion.
    """
    x = np.asarray(x, dtype=float)
    x_ref = np.asarray(x_ref, dtype=float)
    theta = 2.0 * quat_error_vector(quat_normalize(x[..., 3:7]), quat_normalize(x_ref[..., 3:7]), exact=True)
    return np.concatenate(
        [x[..., 0:3] - x_ref[..., 0:3], theta, x[..., 7:10] - x_ref[..., 7:10], x[..., 10:13] - x_ref[..., 10:13]],
        axis=-1,
    )


def state_tangent(x: np.ndarray) -> np.ndarray:
    """Tangent representation (..., 12) ``[p, log(R(q)), v, Ω]`` of state(s) (..., 13)."""
    x = np.asarray(x, dtype=float)
    theta = 2.0 * quat_error_vector(quat_normalize(x[..., 3:7]), _IDENTITY, exact=True)
    return np.concatenate([x[..., 0:3], theta, x[..., 7:13]], axis=-1)


def weighted_tangent_norm(e: np.ndarray, weights) -> np.ndarray | float:
    """``sqrt(w_p|e_p|² + w_q|e_θ|² + w_v|e_v|² + w_Ω|e_Ω|²)`` of tangent vector(s) (..., 12).

    Args:
        e: (..., 12) ``[p, θ, v, Ω]`` blocks.
        weights: 4 non-negative block weights ``(w_p, w_q, w_v, w_Ω)``.

    Returns:
        A float for one vector, an array (...) for a batch.
    """
    e = np.asarray(e, dtype=float)
    w = np.repeat(np.asarray(weights, dtype=float), 3)
    out = np.sqrt(np.sum(w * e * e, axis=-1))
    return float(out) if out.ndim == 0 else out


def weighted_state_norm(x: np.ndarray, weights, x_ref: np.ndarray | None = None) -> np.ndarray | float:
    """Weighted norm ``‖x‖_W`` of state(s), or ``‖x ⊖ x_ref‖_W`` of a difference.

    Args:
        x: state(s) (..., 13) ``[p, q, v, Ω]``.
        weights: block weights ``(w_p, w_q, w_v, w_Ω)``.
        x_ref: optional state(s) (..., 13); when given, the norm of the proper
            difference :func:`state_difference` (geodesic attitude error).

    Returns:
        A float for one state, an array (...) for a batch.
    """
    e = state_tangent(x) if x_ref is None else state_difference(x, x_ref)
    return weighted_tangent_norm(e, weights)


def trigger_error(x_meas: np.ndarray, x_pred: np.ndarray, params, std=None) -> tuple[float, float]:
    """Both sides of the threshold test (paper eq. 16; with ``std``, the robust variant's).

    Args:
        x_meas: measured (or estimated) payload state ξ(k) (13,).
        x_pred: the plan's prediction ξ*(k|k_j) (13,).
        params: an object with ``alpha``, ``beta``, ``weights`` and (with ``std``) ``kappa``
            (:class:`~drake_etnmpc.config.params.TriggerParams`).
        std: the estimate's standard deviations (at least 12: ``[p, θ, v, Ω]`` per axis), or None.

    Returns:
        ``(error, bound)`` with ``error = ‖ξ ⊖ ξ*‖_W`` and ``bound = α ‖ξ‖_W + β``, plus
        ``κ σ_W`` with ``σ_W = ‖std‖_W = sqrt(tr(W P))`` when ``std`` is given (the
        root-mean-square weighted norm of the estimate's own error, module docstring).
    """
    w = params.weights
    error = weighted_state_norm(x_meas, w, x_pred)
    bound = params.alpha * weighted_state_norm(x_meas, w) + params.beta
    if std is not None:
        bound += params.kappa * weighted_tangent_norm(np.asarray(std, dtype=float)[:12], w)
    return float(error), float(bound)


def should_trigger(k: int, k_j: int | None, N_kj: int, x_meas: np.ndarray, x_pred: np.ndarray | None,
                   params, std=None, errors: tuple[float, float] | None = None) -> tuple[bool, str | None]:
    """The event-trigger rule (module docstring, rules 1–3; ``std``: :func:`trigger_error`).

    Args:
        k: current step (trigger checks counted from 0).
        k_j: step of the last successful solve, or ``None`` when there is no plan.
        N_kj: horizon of that plan, in steps.
        x_meas: measured payload state (13,).
        x_pred: the plan's prediction for step ``k`` (13,); unused without a plan.
        params: ``alpha``, ``beta``, ``sigma`` (steps), ``weights``
            (:class:`~drake_etnmpc.config.params.TriggerParams`).
        errors: ``trigger_error(x_meas, x_pred, params, std)`` when the caller has it already.

    Returns:
        ``(fire, cause)``, cause one of ``"first"``, ``"forced"``,
        ``"threshold"`` when firing, ``None`` otherwise.
    """
    if k_j is None or k == 0:
        return True, "first"
    m = k - k_j
    if m >= N_kj:
        return True, "forced"
    waiver = params.sigma_waiver if std is not None else 0.0  # robust variant only
    if m >= params.sigma or waiver > 0.0:
        error, bound = errors if errors is not None else trigger_error(x_meas, x_pred, params, std)
        if error > bound and (m >= params.sigma or error > waiver * bound):
            return True, "threshold"
    return False, None


def predicted_errors(states: np.ndarray, reference_states: np.ndarray, weights) -> np.ndarray:
    """``e*(k_j + i|k_j) = ‖X_i ⊖ ξ_ref,i‖_W`` along a plan.

    Args:
        states: the plan's predicted states (H+1, 13), ``X_i`` at ``t_j + i dt``.
        reference_states: the reference (H+1, 13) at the same times.
        weights: block weights ``(w_p, w_q, w_v, w_Ω)``.

    Returns:
        (H+1,) predicted weighted tracking errors.
    """
    return np.atleast_1d(weighted_state_norm(states, weights, reference_states))


def _first_inside(N_kj: int, errors_along_plan, epsilon: float) -> int:
    """``N̂``: first stage ``i < N_kj`` with ``e*_i ≤ ε``, ``N_kj`` when none (eq. 29)."""
    e = np.asarray(errors_along_plan, dtype=float).reshape(-1)[: max(int(N_kj), 0)]
    inside = np.flatnonzero(e <= epsilon)
    return int(inside[0]) if inside.size else int(N_kj)


def shrink_horizon(N_kj: int, m: int, errors_along_plan, epsilon: float, N_min: int) -> int:
    """Horizon of the next solve by the paper's shrink rule (eqs. 29–31).

    Args:
        N_kj: horizon of the previous plan (stages).
        m: steps since the previous solve, ``m = k_{j+1} − k_j ≥ 1``.
        errors_along_plan: ``e*(k_j + i|k_j)`` for ``i = 0, 1, …`` (at least
            ``N_kj`` values are read; extra ones, e.g. the terminal stage, are
            ignored as eq. 29 ranges over ``i ∈ [0, N_kj − 1]``).
        epsilon: radius ε of the terminal region (weighted norm).
        N_min: smallest allowed horizon.

    Returns:
        ``max(N_min, N_kj − n)`` with ``n = min(m − 1, N_kj − N̂)`` (and ``n ≥ 0``).
    """
    N_hat = _first_inside(N_kj, errors_along_plan, epsilon)
    n = max(0, min(int(m) - 1, int(N_kj) - N_hat))
    return max(int(N_min), int(N_kj) - n)


def next_horizon(N_kj: int, m: int, errors_along_plan, *, epsilon: float, N_min: int, N_max: int,
                 cause: str | None = None, drift_ratio: float = 0.0,
                 grow_factor: float = GROW_BACK_FACTOR, admissible: bool = True) -> int:
    """Horizon of the next solve: :func:`shrink_horizon` plus the grow-back rule.

    Args:
        N_kj, m, errors_along_plan, epsilon, N_min: as in :func:`shrink_horizon`.
        N_max: the largest (nominal) horizon.
        cause: the trigger cause of this solve.
        drift_ratio: ``‖ξ ⊖ ξ*‖_W / (α‖ξ‖_W + β)`` at this step.
        grow_factor: drift ratio above which a threshold trigger resets the horizon.
        admissible: whether the reference over the next ``N_max`` stages satisfies
            the constraints (module docstring).

    Returns:
        ``N_max`` when the reference ahead is not admissible, when the previous
        plan never entered the terminal region or when ``cause == "threshold"``
        and ``drift_ratio > grow_factor``; otherwise the shrunken horizon,
        clamped to ``[N_min, N_max]``.
    """
    if not admissible:
        return int(N_max)
    if _first_inside(N_kj, errors_along_plan, epsilon) >= N_kj:
        return int(N_max)
    if cause == "threshold" and drift_ratio > grow_factor:
        return int(N_max)
    return min(int(N_max), shrink_horizon(N_kj, m, errors_along_plan, epsilon, N_min))
