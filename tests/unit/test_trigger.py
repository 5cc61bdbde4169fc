"""Trigger rule and horizon shrink (drake_etnmpc.nmpc.trigger) on hand-made sequences."""
import dataclasses

import numpy as np
import pytest

from drake_etnmpc.core.rotations import quat_from_axis_angle
from drake_etnmpc.config.params import TriggerParams
from drake_etnmpc.nmpc.trigger import (
    next_horizon,
    predicted_errors,
    shrink_horizon,
    should_trigger,
    state_difference,
    trigger_error,
    weighted_state_norm,
)


def state(p=(0, 0, 0), rotvec=(0, 0, 0), v=(0, 0, 0), w=(0, 0, 0)):
    return np.concatenate([p, quat_from_axis_angle(np.asarray(rotvec, float)), v, w]).astype(float)


PARAMS = TriggerParams(alpha=0.0, beta=0.1, sigma=3, weights=(1.0, 1.0, 1.0, 1.0))


# --------------------------------------------------------------------------- norm


def test_weighted_norm_blocks_by_hand():
    w = (4.0, 9.0, 1.0, 0.25)
    x = state(p=(1, 0, 0), rotvec=(0, 0.2, 0), v=(0, 3, 0), w=(0, 0, 2))
    expected = np.sqrt(4 * 1 + 9 * 0.04 + 1 * 9 + 0.25 * 4)
    assert weighted_state_norm(x, w) == pytest.approx(expected, rel=1e-12)


def test_attitude_difference_is_geodesic_and_sign_invariant():
    w = (0.0, 1.0, 0.0, 0.0)
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    a = state(rotvec=0.3 * axis)
    b = state(rotvec=1.1 * axis)
    # Same axis: the geodesic distance is the angle difference.
    assert weighted_state_norm(b, w, a) == pytest.approx(0.8, abs=1e-12)
    # q and -q are the same attitude, for the state itself and for differences.
    b_neg = b.copy()
    b_neg[3:7] *= -1
    assert weighted_state_norm(b_neg, w) == pytest.approx(weighted_state_norm(b, w), abs=1e-12)
    assert weighted_state_norm(b_neg, w, a) == pytest.approx(0.8, abs=1e-12)
    assert weighted_state_norm(b_neg, w, b) == pytest.approx(0.0, abs=1e-9)
    # A naive q1 - q2 would not be zero here.
    assert np.linalg.norm(b_neg[3:7] - b[3:7]) > 1.9


def test_attitude_difference_across_pi():
    w = (0.0, 1.0, 0.0, 0.0)
    # 170 deg and -170 deg about z are 20 deg apart, not 340.
    a = state(rotvec=(0, 0, np.deg2rad(170)))
    b = state(rotvec=(0, 0, np.deg2rad(-170)))
    assert weighted_state_norm(a, w, b) == pytest.approx(np.deg2rad(20), abs=1e-9)
    d = state_difference(a, b)
    assert d[5] == pytest.approx(-np.deg2rad(20), abs=1e-9)  # a is b rotated by -20 deg about z


def test_norm_is_batched():
    xs = np.stack([state(p=(i, 0, 0)) for i in range(4)])
    np.testing.assert_allclose(weighted_state_norm(xs, (1, 1, 1, 1)), [0, 1, 2, 3])
    np.testing.assert_allclose(predicted_errors(xs, xs[::-1], (1, 1, 1, 1)), [3, 1, 1, 3])


# --------------------------------------------------------------------------- trigger


def test_first_fires_without_plan_or_at_zero():
    x = state()
    assert should_trigger(0, None, 20, x, None, PARAMS) == (True, "first")
    assert should_trigger(7, None, 20, x, None, PARAMS) == (True, "first")
    assert should_trigger(0, 0, 20, x, x, PARAMS) == (True, "first")


def test_sequence_threshold_respects_sigma():
    """A drift that exceeds the bound from step 1 on fires only at m = σ."""
    pred = [state(p=(0.1 * i, 0, 0)) for i in range(20)]
    meas = [state(p=(0.1 * i + (0.5 if i >= 1 else 0.0), 0, 0)) for i in range(20)]
    fired = [should_trigger(k, 0, 20, meas[k], pred[k], PARAMS) for k in range(1, 6)]
    assert fired == [(False, None), (False, None), (True, "threshold"), (True, "threshold"), (True, "threshold")]


def test_threshold_is_strict_and_uses_alpha_beta():
    params = TriggerParams(alpha=0.1, beta=0.05, sigma=1, weights=(1.0, 0.0, 0.0, 0.0))
    x_meas = state(p=(2.0, 0, 0))  # |ξ|_W = 2, bound = 0.1*2 + 0.05 = 0.25
    just_inside = state(p=(2.0 - 0.25 + 1e-9, 0, 0))
    just_outside = state(p=(2.0 - 0.25 - 1e-9, 0, 0))
    assert trigger_error(x_meas, just_inside, params)[1] == pytest.approx(0.25)
    assert should_trigger(1, 0, 20, x_meas, just_inside, params) == (False, None)
    assert should_trigger(1, 0, 20, x_meas, just_outside, params) == (True, "threshold")


def test_the_callers_errors_are_the_ones_compared():
    """``errors``: the (error, bound) the caller computed (the NMPC's check) decide, not a recomputation."""
    params = TriggerParams(alpha=0.1, beta=0.05, sigma=1, weights=(1.0, 0.0, 0.0, 0.0))
    x, far = state(), state(p=(3.0, 0, 0))
    assert should_trigger(1, 0, 20, x, x, params, errors=trigger_error(x, far, params)) == (True, "threshold")
    assert should_trigger(1, 0, 20, x, far, params, errors=trigger_error(x, x, params)) == (False, None)


def test_attitude_drift_triggers_but_sign_flip_does_not():
    params = TriggerParams(alpha=0.0, beta=0.1, sigma=1, weights=(1.0, 1.0, 1.0, 1.0))
    pred = state(rotvec=(0.0, 0.0, 0.5))
    flipped = pred.copy()
    flipped[3:7] *= -1
    assert should_trigger(2, 0, 20, flipped, pred, params) == (False, None)
    tilted = state(rotvec=(0.0, 0.2, 0.5))
    assert should_trigger(2, 0, 20, tilted, pred, params)[0]


def test_forced_at_kj_plus_N_even_before_sigma():
    x = state()
    params = dataclasses.replace(PARAMS, sigma=8)
    k_j, N = 10, 5
    causes = [should_trigger(k, k_j, N, x, x, params) for k in range(11, 17)]
    assert causes == [(False, None)] * 4 + [(True, "forced"), (True, "forced")]


def test_forced_beats_threshold():
    far = state(p=(5, 0, 0))
    assert should_trigger(5, 0, 5, far, state(), PARAMS) == (True, "forced")


def test_event_sequence_by_hand():
    """Replay a run: solves at the steps the rules give, k_j advancing on each."""
    params = TriggerParams(alpha=0.0, beta=0.1, sigma=2, weights=(1.0, 0.0, 0.0, 0.0))
    N = 6
    drift = {3: 0.05, 4: 0.2, 7: 0.5, 8: 0.5}  # meas - pred offset at step k
    solves, k_j = [], None
    for k in range(16):
        off = drift.get(k, 0.0)
        fire, cause = should_trigger(k, k_j, N, state(p=(off, 0, 0)), state(), params)
        if fire:
            solves.append((k, cause))
            k_j = k
    # 0 first; 4 threshold (m=4, 0.2 > 0.1; step 3 is inside); 7 is m=3 with 0.5 -> threshold;
    # 8 m=1 < σ; then nothing until forced at 7+6 = 13.
    assert solves == [(0, "first"), (4, "threshold"), (7, "threshold"), (13, "forced")]


# --------------------------------------------------------------------------- horizon


@pytest.mark.parametrize(
    "N_kj, m, first_inside, N_min, expected",
    [
        (20, 5, None, 5, 20),  # never inside: N̂ = N, n = min(4, 0) = 0
        (20, 5, 10, 5, 16),  # N̂ = 10, n = min(4, 10) = 4
        (20, 15, 10, 5, 10),  # n = min(14, 10) = 10
        (20, 15, 3, 5, 6),  # n = min(14, 17) = 14 -> 6
        (20, 20, 0, 5, 5),  # n = min(19, 20) = 19 -> 1, clamped to N_min
        (8, 10, 0, 5, 5),  # n = min(9, 8) = 8 -> 0, clamped
        (12, 1, 0, 5, 12),  # m = 1: no shrink at all
        (12, 4, 11, 2, 11),  # n = min(3, 1) = 1
    ],
)
def test_shrink_horizon_hand_cases(N_kj, m, first_inside, N_min, expected):
    eps = 0.02
    errors = np.full(N_kj + 1, 1.0)
    if first_inside is not None:
        errors[first_inside:] = 0.01
    assert shrink_horizon(N_kj, m, errors, eps, N_min) == expected


def test_shrink_uses_first_entry_and_ignores_terminal_stage():
    eps = 0.1
    # Inside at 2, out again at 3..: N̂ is the first entry (eq. 29 is an inf).
    errors = [0.5, 0.3, 0.1, 0.4, 0.05, 0.05, 0.05]
    assert shrink_horizon(6, 5, errors, eps, 1) == 6 - min(4, 6 - 2)
    # Only the terminal stage X_N is inside: i ranges over [0, N - 1], so N̂ = N.
    errors = [0.5] * 6 + [0.0]
    assert shrink_horizon(6, 5, errors, eps, 1) == 6


def test_shrink_keeps_new_horizon_end_beyond_old():
    rng = np.random.default_rng(0)
    for _ in range(300):
        N = int(rng.integers(2, 30))
        m = int(rng.integers(1, N + 1))
        errors = rng.uniform(0, 1, N + 1)
        N_next = shrink_horizon(N, m, errors, 0.3, 1)
        assert 1 <= N_next <= N
        assert m + N_next > N  # k_{j+1} + N_{k_{j+1}} > k_j + N_{k_j} (paper eq. 32)


def test_grow_back_rules():
    eps = 0.02
    inside = np.r_[np.full(3, 1.0), np.full(10, 0.0)]  # N̂ = 3
    never = np.full(13, 1.0)
    kw = dict(epsilon=eps, N_min=5, N_max=20)
    # Normal shrink: N = 12, m = 4 -> n = min(3, 9) = 3 -> 9.
    assert next_horizon(12, 4, inside, cause="forced", **kw) == 9
    assert next_horizon(12, 4, inside, cause="threshold", drift_ratio=2.9, **kw) == 9
    # Drift far beyond the bound resets to N_max.
    assert next_horizon(12, 4, inside, cause="threshold", drift_ratio=3.5, **kw) == 20
    assert next_horizon(12, 4, inside, cause="threshold", drift_ratio=3.5, grow_factor=5.0, **kw) == 9
    # A forced trigger never resets on the drift ratio.
    assert next_horizon(12, 4, inside, cause="forced", drift_ratio=10.0, **kw) == 9
    # A plan that never entered the terminal region (N̂ = N) resets to N_max.
    assert next_horizon(12, 4, never, cause="forced", **kw) == 20
    assert shrink_horizon(12, 4, never, eps, 5) == 12
    # A reference ahead that leaves the constraint set (an obstacle) keeps the full horizon,
    # whatever the cause; an admissible one changes nothing.
    assert next_horizon(12, 4, inside, cause="forced", admissible=False, **kw) == 20
    assert next_horizon(5, 4, inside, cause="threshold", drift_ratio=0.5, admissible=False, **kw) == 20
    assert next_horizon(12, 4, inside, cause="forced", admissible=True, **kw) == 9
