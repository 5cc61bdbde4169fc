"""The robust variant's offset-free prediction (nmpc/model.py, transcription.py, payload_nmpc.py)
and its trigger bound (nmpc/trigger.py)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from drake_etnmpc import load_scenario
from drake_etnmpc.nmpc.model import PayloadModel
from drake_etnmpc.nmpc.payload_nmpc import PayloadNmpc
from drake_etnmpc.nmpc.trigger import should_trigger, trigger_error, weighted_tangent_norm

SC = load_scenario("paper-circle")
PUSH = np.array([0.47, 0.0, 0.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def nmpc():
    return PayloadNmpc(SC, solver="osqp")


def test_zero_disturbance_is_the_papers_problem():
    t = 3.0
    first, second = PayloadNmpc(SC, solver="osqp"), PayloadNmpc(SC, solver="osqp")  # the same warm start
    x0 = first.references(t, 2)[0][0]
    a = first.solve(t, x0, converge=True)
    b = second.solve(t, x0, converge=True, disturbance=np.zeros(6))
    np.testing.assert_array_equal(np.asarray(a.states), np.asarray(b.states))
    np.testing.assert_array_equal(np.asarray(a.inputs), np.asarray(b.inputs))


def test_a_constant_disturbance_is_compensated(nmpc):
    t = 3.0
    Xref, Uref = nmpc.references(t, nmpc.max_horizon)
    plan = nmpc.solve(t, Xref[0], converge=True, disturbance=PUSH)
    U, X = np.asarray(plan.inputs), np.asarray(plan.states)
    # The plan's cable force cancels the push: F = F_ref − F_d (to the tracking cost's balance).
    np.testing.assert_allclose(U[:, :3], Uref[:U.shape[0], :3] - PUSH[:3], atol=0.03)
    # Its prediction is the model's with the push, and stays on the reference.
    m = nmpc.model
    m.set_disturbance(PUSH)
    x = X[0].copy()
    for k in range(U.shape[0]):
        x = m.step(x, U[k])[0]
        np.testing.assert_allclose(x[:3], X[k + 1, :3], atol=1e-9)
    m.set_disturbance(np.zeros(6))
    assert np.abs(X[:, :3] - Xref[:X.shape[0], :3]).max() < 1e-3
    # Without the disturbance in the model the same plan leaves the reference.
    x = X[0].copy()
    for k in range(U.shape[0]):
        x = m.step(x, U[k])[0]
    assert np.linalg.norm(x[:3] - X[-1, :3]) > 0.05


def test_moment_offset_in_the_compiled_and_numpy_rotational_step():
    fast, ref = PayloadModel(SC.system, SC.nmpc, compiled=True), PayloadModel(SC.system, SC.nmpc, compiled=False)
    rng = np.random.default_rng(0)
    S = rng.normal(size=(5, 7))
    S[:, :4] /= np.linalg.norm(S[:, :4], axis=1, keepdims=True)
    M = 0.01 * rng.normal(size=(5, 3))
    d = np.array([0.1, 0.0, 0.0, 0.004, -0.002, 0.001])
    for m in (fast, ref):
        m.set_disturbance(d)
    (a, Ga), (b, Gb) = fast.rot_step(S, M), ref.rot_step(S, M)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-13)
    np.testing.assert_allclose(Ga, Gb, rtol=0, atol=1e-12)
    ref.set_disturbance(np.zeros(6))
    np.testing.assert_allclose(ref.rot_step(S, M + d[3:], jac=False), b, rtol=0, atol=1e-15)  # M_d adds to M


def test_bad_disturbance_is_refused(nmpc):
    with pytest.raises(ValueError, match="disturbance"):
        nmpc.solve(3.0, nmpc.references(3.0, 2)[0][0], disturbance=np.zeros(5))


# --------------------------------------------------------------------------- trigger


def test_trigger_bound_grows_by_kappa_sigma_w():
    p = dataclasses.replace(SC.trigger, kappa=3.0)
    rng = np.random.default_rng(1)
    x = np.concatenate([[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0], np.zeros(6)])
    x_pred = x.copy()
    x_pred[0] += 0.003
    std = np.abs(rng.normal(size=18)) * 1e-3
    e0, b0 = trigger_error(x, x_pred, p)
    e1, b1 = trigger_error(x, x_pred, p, std)
    assert e1 == e0
    np.testing.assert_allclose(b1 - b0, 3.0 * weighted_tangent_norm(std[:12], p.weights), rtol=1e-12)
    np.testing.assert_allclose(trigger_error(x, x_pred, p, np.zeros(18))[1], b0, rtol=0, atol=0)
    # σ_W = sqrt(tr(W P)) of the p, θ, v, Ω blocks; the disturbance's std does not count.
    np.testing.assert_allclose(b1 - b0, 3.0 * np.sqrt(np.sum(np.repeat(p.weights, 3) * std[:12] ** 2)), rtol=1e-12)
    std2 = std.copy()
    std2[12:] = 1.0
    assert trigger_error(x, x_pred, p, std2)[1] == b1


def test_a_deviation_far_beyond_the_bound_fires_before_sigma_in_the_robust_variant_only():
    """σ gives way to a deviation beyond sigma_waiver × the bound with the estimate's std (the robust
    trigger); the paper's rule (no std) waits σ steps whatever the deviation."""
    p = dataclasses.replace(SC.trigger, sigma=4, sigma_waiver=20.0)
    x = np.concatenate([[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0], np.zeros(6)])
    std = np.zeros(18)
    bound = trigger_error(x, x, p, std)[1]

    def pred(ratio):  # a plan off along x by ratio × the bound (‖·‖_W with w_p)
        xp = x.copy()
        xp[0] += ratio * bound / np.sqrt(p.weights[0])
        return xp

    for m in (1, 3):
        assert should_trigger(m, 0, 20, x, pred(25.0), p, std) == (True, "threshold")
        assert should_trigger(m, 0, 20, x, pred(15.0), p, std) == (False, None)
        assert should_trigger(m, 0, 20, x, pred(25.0), p) == (False, None)
    assert should_trigger(4, 0, 20, x, pred(1.5), p, std) == (True, "threshold")
    off = dataclasses.replace(p, sigma_waiver=0.0)
    assert should_trigger(1, 0, 20, x, pred(1e6), off, std) == (False, None)


def test_noise_alone_rarely_exceeds_kappa_sigma_w():
    """An estimate error of the reported covariance exceeds κ σ_W with probability ≤ 1/κ²
    (Markov on E‖ẽ‖²_W = tr(W P)); Gaussian: far less."""
    p = dataclasses.replace(SC.trigger, alpha=0.0, beta=0.0, kappa=3.0)
    rng = np.random.default_rng(2)
    std = np.concatenate([np.full(3, 0.004), np.full(3, 0.003), np.full(3, 0.02), np.full(3, 0.03), np.zeros(6)])
    x_pred = np.concatenate([[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0], np.zeros(6)])
    fired = 0
    n = 2000
    for _ in range(n):
        e = rng.normal(size=12) * std[:12]
        x = x_pred.copy()
        x[0:3] += e[0:3]
        x[3:7] = [1.0, *(0.5 * e[3:6])]
        x[3:7] /= np.linalg.norm(x[3:7])
        x[7:13] += e[6:12]
        err, bound = trigger_error(x, x_pred, p, std)
        fired += err > bound
    assert fired / n <= 1 / 9
    assert fired / n < 0.01  # Gaussian errors


def test_compensated_disturbance_gates_the_force_estimate_by_its_norm():
    """[nmpc] disturbance_threshold: no force compensation below the threshold, all of it from
    twice it, continuous in between, by the norm (not per axis); the moment is passed as is."""
    from drake_etnmpc.nmpc.et_nmpc import compensated_disturbance

    thr = 0.05
    m = np.array([0.001, -0.002, 0.003])
    direction = np.array([0.6, -0.8, 0.0])
    for r, scale in ((0.5, 0.0), (1.0, 0.0), (1.5, 0.5), (2.0, 1.0), (10.0, 1.0)):
        d = np.concatenate([r * thr * direction, m])
        out = compensated_disturbance(d, thr)
        np.testing.assert_allclose(out[:3], scale * d[:3], atol=1e-15)
        np.testing.assert_array_equal(out[3:], m)
    # by the norm: each axis below the threshold, the vector at 1.5x it
    d = np.concatenate([np.full(3, 1.5 * thr / np.sqrt(3.0)), m])
    np.testing.assert_allclose(compensated_disturbance(d, thr)[:3], 0.5 * d[:3])
    d = np.concatenate([[0.01, -0.02, 0.03], m])
    np.testing.assert_array_equal(compensated_disturbance(d, 0.0), d)  # 0: all of it
