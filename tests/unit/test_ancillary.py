"""The opt-in ancillary feedback between solves (``[trigger] ancillary``, ancillary.py).

References are independent of the code under test where they can be: the gain against a
backward Riccati recursion written here, the correction against ``-K (ξ - ξ*)`` with the
gain read off, the ET-NMPC's bookkeeping against the lag model run by hand, and in closed
loop the lag state the ET-NMPC propagates (feedback included) against the force the plant's
cables apply (logged tensions and cable directions).
"""
from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_etnmpc import load_scenario
from drake_etnmpc.nmpc.ancillary import AncillaryFeedback, delay_matrices, significant
from drake_etnmpc.nmpc.et_nmpc import EventTriggeredNmpc
from drake_etnmpc.nmpc import CableLag, PayloadNmpc
from drake_etnmpc.control.reference import make_reference
from drake_etnmpc.config.params import ScenarioError
from drake_etnmpc.config.loading import scenario_from_dict

LAG = {"input_delay": 0.0, "cable_lag_wn": 9.8, "cable_lag_zeta": 0.785, "cable_lag_tau": 0.067}


@pytest.fixture(scope="module")
def scen():
    return load_scenario("paper-circle-ancillary")


def _riccati_gain(A, B, Q, R, steps=3000):
    """The stationary gain of the finite-horizon LQR, by the backward recursion."""
    P = Q.copy()
    for _ in range(steps):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ (A - B @ K)
    return K


@pytest.mark.parametrize("tau", [0.0, 0.067])
@pytest.mark.parametrize("q_scale", [1.0, 3.0, 10.0])
def test_gains_are_the_infinite_horizon_lqr_of_the_nmpc_weights(scen, tau, q_scale):
    lag = CableLag(9.8, 0.785, scen.system.payload_mass, tau)
    fb = AncillaryFeedback(scen.system.payload_mass, scen.nmpc, 0.1, q_scale, lag=lag)
    nm = scen.nmpc
    Phi, Gam = lag.matrices(0.1)
    Q = np.diag(np.r_[q_scale * nm.q_position, q_scale * nm.q_velocity, np.zeros(lag.n)])
    R = np.array([[nm.r_force]])
    np.testing.assert_allclose(fb.K_horizontal, _riccati_gain(Phi, Gam[:, None], Q, R), rtol=1e-8, atol=1e-10)
    m, h = scen.system.payload_mass, 0.1
    A = np.array([[1.0, h], [0.0, 1.0]])
    B = np.array([[h * h / (2 * m)], [h / m]])
    Kz = _riccati_gain(A, B, np.diag([q_scale * nm.q_position, q_scale * nm.q_velocity]), R)
    np.testing.assert_allclose(fb.K_vertical, Kz, rtol=1e-8, atol=1e-10)
    for M in fb.closed_loop_matrices():
        assert np.max(np.abs(np.linalg.eigvals(M))) < 1.0


@pytest.mark.parametrize("delay", [0.0, 0.1, 0.23, 0.3])
def test_delay_model_matches_a_fine_integration(delay):
    """The augmented (p, v, c_1..c_D) step of delay_matrices against the double integrator
    driven by the held corrections delayed by ``delay``, integrated on a 0.1 ms grid."""
    h, m = 0.1, 0.232
    A, B = delay_matrices(h, m, delay)
    D = A.shape[0] - 2
    assert D == int(np.floor(delay / h + 1e-9)) + 1
    rng = np.random.default_rng(1)
    c = rng.normal(size=12)  # the corrections sent at k h, k = 0..11 (zero before)
    z = np.zeros(2 + D)
    p = v = 0.0
    step = 1e-4
    n = int(round(h / step))
    for k in range(8):
        z = A @ z + B[:, 0] * c[k]
        for j in range(n):  # exact for a force constant over each sub-step (switches on the grid)
            t_sent = k * h + (j + 0.5) * step - delay
            f = c[int(np.floor(t_sent / h))] if t_sent >= 0 else 0.0
            p, v = p + v * step + 0.5 * f / m * step * step, v + f / m * step
        np.testing.assert_allclose(z[:2], [p, v], rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(z[2:], c[k::-1][:D] if k + 1 >= D else np.r_[c[k::-1], np.zeros(D - k - 1)])


@pytest.mark.parametrize("delay", [0.0, 0.23])
def test_delay_gain_is_the_lqr_of_the_delay_model(scen, delay):
    fb = AncillaryFeedback(scen.system.payload_mass, scen.nmpc, 0.1, 3.0, delay=delay)
    A, B = delay_matrices(0.1, scen.system.payload_mass, delay)
    nm = scen.nmpc
    Q = np.diag(np.r_[3.0 * nm.q_position, 3.0 * nm.q_velocity, np.zeros(A.shape[0] - 2)])
    np.testing.assert_allclose(fb.K_horizontal, _riccati_gain(A, B, Q, np.array([[nm.r_force]])),
                               rtol=1e-8, atol=1e-10)
    assert fb.n_past == A.shape[0] - 2
    assert np.max(np.abs(np.linalg.eigvals(fb.closed_loop_matrices()[0]))) < 1.0
    # The corrections in flight count: an earlier push still to arrive asks for less now.
    x = make_reference(scen.reference).state(1.0)
    e = x.copy()
    e[0] += 1e-3
    past = np.zeros((fb.n_past, 2))
    past[0, 0] = -0.01
    now = fb.correction(e, x)[0]
    assert now < 0.0 and (delay == 0.0 or fb.correction(e, x, past=past)[0] > now)


def test_significant_part_of_a_deviation():
    """The robust variant's shrink ``e · e² / (e² + σ²)``: the deviation itself far above the
    estimate's std, half of it at one std, (almost) nothing far below, exactly ``e`` at σ = 0."""
    sd = np.array([0.01, 0.01, 0.0])
    out = significant(np.array([1.0, -0.01, 0.003]), sd)
    assert out[0] == pytest.approx(1.0 / (1.0 + 1e-4), rel=1e-12)
    assert out[1] == pytest.approx(-0.005, rel=1e-12)
    assert out[2] == 0.003
    tiny = significant(np.array([1e-4]), np.array([0.01]))[0]
    assert 0.0 < tiny < 1e-7
    assert significant(np.zeros(2), np.zeros(2)).tolist() == [0.0, 0.0]


def test_correction_acts_on_the_significant_deviation(scen):
    """With ``std`` the correction is ``-K`` on the shrunk position and velocity deviations: a
    velocity deviation of one std gives half the velocity feedback, a large one all of it."""
    fb = AncillaryFeedback(scen.system.payload_mass, scen.nmpc, 0.1, 3.0, delay=0.23)
    x = np.zeros(13)
    x[3] = 1.0
    std = np.zeros(18)
    std[0:3], std[6:9] = 0.001, 0.02
    e = x.copy()
    e[7], e[9] = 0.02, 0.02  # v_x and v_z at one std
    kv_h, kv_v = fb.K_horizontal[0, 1], fb.K_vertical[0, 1]
    out = fb.correction(e, x, std=std)
    assert out[0] == pytest.approx(-0.5 * kv_h * 0.02, rel=1e-12)
    assert out[2] == pytest.approx(-0.5 * kv_v * 0.02, rel=1e-12)
    assert np.array_equal(fb.correction(e, x), np.r_[-kv_h * 0.02, 0.0, -kv_v * 0.02, 0.0, 0.0, 0.0])
    big = x.copy()
    big[0] = 1.0  # p_x 1000 std off
    assert fb.correction(big, x, std=std)[0] == pytest.approx(-fb.K_horizontal[0, 0], rel=1e-5)


def test_limited_keeps_the_commanded_tensions_within_bounds(scen):
    from drake_etnmpc.control.allocation import allocation_matrices

    alloc = allocation_matrices(scen.system.attachments)
    fb = AncillaryFeedback(scen.system.payload_mass, scen.nmpc, 0.1, 3.0, delay=0.23)
    tmin, tmax = scen.nmpc.tension_min, scen.nmpc.tension_max
    u = np.r_[0.0, 0.0, scen.system.payload_mass * scen.system.gravity, np.zeros(3), np.zeros(alloc.null.shape[1])]
    R = np.eye(3)

    def tensions(du):
        m = alloc.P_pinv @ np.r_[R.T @ (u[:3] + du[:3]), u[3:6]] + alloc.null @ u[6:]
        return np.linalg.norm(m.reshape(-1, 3), axis=1)

    small = np.r_[0.05, 0.0, 0.0, 0.0, 0.0, 0.0]
    out, scale = fb.limited(small, u, R, alloc, tmin, tmax)
    assert scale == 1.0 and np.array_equal(out, small)
    big = np.r_[0.0, 0.0, -2.5, 0.0, 0.0, 0.0]  # would pull every cable below t_min
    out, scale = fb.limited(big, u, R, alloc, tmin, tmax)
    assert 0.0 < scale < 1.0
    assert np.all(tensions(out) >= tmin - 1e-12) and np.all(tensions(out) <= tmax + 1e-12)
    assert np.any(tensions((scale + 0.05) * big) < tmin)  # and not more than needed (grid 0.05)


def test_stiffer_with_the_state_weight_scale(scen):
    lag = CableLag(9.8, 0.785, scen.system.payload_mass, 0.067)
    kp = [AncillaryFeedback(scen.system.payload_mass, scen.nmpc, 0.1, q, lag=lag).K_horizontal[0, 0]
          for q in (1.0, 3.0, 10.0)]
    assert kp[0] < kp[1] < kp[2], kp


@pytest.mark.parametrize("robust", [False, True])
def test_the_feedback_weights_are_the_variants_own(robust):
    """--ancillary takes [trigger] ancillary_q_scale (3: the paper-circle tables of results.md), the
    robust variant robust_q_scale (2: docs/robust.md, "Feedback between solves")."""
    tree = {"trigger": {"ancillary": not robust, "ancillary_q_scale": 3.0, "robust_q_scale": 2.0},
            "nmpc": {"robust": robust}}
    s = scenario_from_dict(tree)
    fb = EventTriggeredNmpc.from_scenario(s, nmpc=PayloadNmpc(s, solver="osqp")).feedback
    want = AncillaryFeedback(s.system.payload_mass, s.nmpc, 0.1, 2.0 if robust else 3.0, delay=s.nmpc.input_delay)
    other = AncillaryFeedback(s.system.payload_mass, s.nmpc, 0.1, 3.0 if robust else 2.0, delay=s.nmpc.input_delay)
    np.testing.assert_array_equal(fb.K_horizontal, want.K_horizontal)
    assert np.abs(fb.K_horizontal - other.K_horizontal).max() > 1e-3


def test_correction_is_a_linear_restoring_force(scen):
    lag = CableLag(9.8, 0.785, scen.system.payload_mass, 0.067)
    fb = AncillaryFeedback(scen.system.payload_mass, scen.nmpc, 0.1, 3.0, lag=lag)
    rng = np.random.default_rng(3)
    x_pred = make_reference(scen.reference).state(1.0)
    y_plan = rng.normal(size=lag.size) * 0.05
    zero = fb.correction(x_pred, x_pred, lag_state=y_plan, plan_lag_state=y_plan)
    np.testing.assert_array_equal(zero, np.zeros(6))
    for axis in range(3):  # a position error gives a force back towards the plan
        x = x_pred.copy()
        x[axis] += 1e-3
        d = fb.correction(x, x_pred, lag_state=y_plan, plan_lag_state=y_plan)
        assert d[axis] < 0.0 and np.count_nonzero(d) == 1
    # Superposition and the gain as read off: ΔF = -K (e_p, e_v, Δy) per axis.
    e = rng.normal(size=13) * 1e-3
    dy = rng.normal(size=lag.size) * 1e-3
    d = fb.correction(x_pred + e, x_pred, lag_state=y_plan + dy, plan_lag_state=y_plan)
    Y = dy.reshape(lag.n, 2)
    for a in range(2):
        assert d[a] == pytest.approx(-fb.K_horizontal[0] @ np.r_[e[a], e[7 + a], Y[:, a]], rel=1e-12)
    assert d[2] == pytest.approx(-fb.K_vertical[0] @ np.r_[e[2], e[9]], rel=1e-12)
    assert np.all(d[3:] == 0.0)  # the attitude stays open loop


@pytest.mark.parametrize("tree, words", [
    ({"nmpc": LAG, "trigger": {"ancillary": True}, "comm": {"loss_probability": 0.1}},
     ["[trigger] ancillary", "[comm]"]),
    ({"nmpc": LAG, "trigger": {"ancillary": 1}}, ["[trigger] ancillary", "true or false"]),
    ({"nmpc": LAG, "trigger": {"ancillary": True, "ancillary_q_scale": 0.0}},
     ["[trigger] ancillary_q_scale", "> 0"]),
])
def test_bad_ancillary_settings_are_named(tree, words):
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(tree)
    for w in words:
        assert w in str(err.value), (w, str(err.value))


def _leaf(scen, mode="event"):
    nmpc = PayloadNmpc(scen, solver="osqp")
    sys = EventTriggeredNmpc.from_scenario(scen, mode=mode, nmpc=nmpc)
    sim = Simulator(sys)
    ctx = sim.get_mutable_context()
    sys.get_payload_state_input_port().FixValue(ctx, make_reference(scen.reference).state(0.0))
    return sys, sim, ctx


def _off_plan(sys, ctx, plan, t, axis, offset):
    """Fix the measured payload state to the plan's prediction at ``t`` moved by ``offset``."""
    x = np.array(plan.state_at(t))
    x[axis] += offset
    sys.get_payload_state_input_port().FixValue(ctx, x)
    return x


def test_between_solves_the_output_is_the_plan_plus_the_held_correction(scen):
    sys, sim, ctx = _leaf(scen)
    sim.AdvanceTo(0.05)  # the first solve, at t = 0
    plan = sys.get_plan(ctx)
    fb = AncillaryFeedback(scen.system.payload_mass, scen.nmpc, sys.period, scen.trigger.ancillary_q_scale,
                           lag=sys.nmpc.cable_lag)
    wrench = sys.get_wrench_output_port()
    np.testing.assert_array_equal(wrench.Eval(ctx), plan.input_at(0.05)[:6])  # nothing to correct yet
    # The payload 0.5 mm off the plan along x at the check of t = 0.1 (m = 1 < σ: no solve;
    # then below the threshold α|ξ| + β > β = 2 mm).
    x = _off_plan(sys, ctx, plan, 0.1, 0, 5e-4)
    sim.AdvanceTo(0.15)
    s = sys.get_run_state(ctx)
    assert s.solves == 1
    np.testing.assert_array_equal(s.lag_state, s.plan_lag_state)  # no correction sent before 0.1
    expected = fb.correction(x, plan.state_at(0.1), lag_state=s.lag_state, plan_lag_state=s.plan_lag_state)
    assert expected[0] < -1e-3 and np.all(expected[1:] == 0.0)
    for t in (0.1, 0.13, 0.1999):  # held over the trigger period
        ctx.SetTime(t)
        np.testing.assert_allclose(wrench.Eval(ctx), plan.input_at(t)[:6] + expected, rtol=0, atol=1e-12)
    ctx.SetTime(0.15)
    # At the next check the lag state under what was sent differs from the plan's by the lag
    # response to the held correction alone (the lag model is linear).
    _off_plan(sys, ctx, plan, 0.2, 0, 5e-4)
    sim.AdvanceTo(0.25)
    s = sys.get_run_state(ctx)
    assert s.solves == 1
    lag = sys.nmpc.cable_lag
    np.testing.assert_allclose(s.lag_state - s.plan_lag_state,
                               lag.propagate(np.zeros(lag.size), expected[:2], sys.period), rtol=0, atol=1e-12)
    # A new plan clears the correction: push the payload far off so that the threshold fires.
    _off_plan(sys, ctx, plan, 0.3, 0, 0.2)
    sim.AdvanceTo(0.35)
    s = sys.get_run_state(ctx)
    assert s.solves == 2 and s.feedback is None
    np.testing.assert_array_equal(s.plan_lag_state, s.lag_state)
    np.testing.assert_array_equal(wrench.Eval(ctx), sys.get_plan(ctx).input_at(0.35)[:6])


def test_delay_model_the_solve_receives_the_corrections_in_flight():
    """Input-delay model (the default NMPC): each correction is part of what the payload receives
    L later, so a solve's committed inputs contain the corrections sent in [t - L, t - L + 2 dt);
    and each correction knows of those sent since the plan's solve."""
    scen = scenario_from_dict({"trigger": {"ancillary": True}})
    nmpc = PayloadNmpc(scen, solver="osqp")
    calls = []
    solve_request = nmpc.solve_request

    def recording(request):
        calls.append((request.t, request))
        return solve_request(request)

    nmpc.solve_request = recording
    sys = EventTriggeredNmpc.from_scenario(scen, nmpc=nmpc)
    L, h = nmpc.input_delay, sys.period
    assert L == pytest.approx(0.23) and nmpc.committed_stages == 2
    sim = Simulator(sys)
    ctx = sim.get_mutable_context()
    port = sys.get_payload_state_input_port()
    port.FixValue(ctx, make_reference(scen.reference).state(0.0))
    sim.AdvanceTo(0.05)
    plan = sys.get_plan(ctx)
    fb = AncillaryFeedback(scen.system.payload_mass, scen.nmpc, h, scen.trigger.ancillary_q_scale, delay=L)
    sent = {}
    for t in (0.1, 0.2, 0.3):  # the payload 0.5 mm off the plan along y: below the threshold
        x = _off_plan(sys, ctx, plan, t, 1, 5e-4)
        sim.AdvanceTo(t + 0.05)
        s = sys.get_run_state(ctx)
        assert s.solves == 1
        past = np.zeros((fb.n_past, 2))
        for i, tp in enumerate((t - h, t - 2 * h, t - 3 * h)):
            if tp > 1e-9 and i < fb.n_past:
                past[i] = sent[round(tp, 6)][:2]
        expected = fb.correction(x, plan.state_at(t), past=past)
        np.testing.assert_allclose(s.feedback, expected, rtol=0, atol=1e-15)
        sent[round(t, 6)] = expected
        ctx.SetTime(t + 0.05)
        np.testing.assert_allclose(sys.get_wrench_output_port().Eval(ctx), plan.input_at(t + 0.05)[:6] + expected,
                                   rtol=0, atol=1e-12)
    assert sent[0.2][1] != sent[0.1][1]  # the one in flight changed the next one
    # A solve at 0.4 (pushed far off): its first committed stage [0.4, 0.5) is what was sent over
    # [0.17, 0.27): 30 % of the correction held from 0.1 and 70 % of the one from 0.2.
    _off_plan(sys, ctx, plan, 0.4, 1, 0.2)
    sim.AdvanceTo(0.45)
    t, request = calls[-1]
    assert t == pytest.approx(0.4) and len(calls) == 2
    taus = 0.4 + (np.arange(20) + 0.5) * 0.1 / 20 - L
    own = np.mean([plan.input_at(tau)[:2] for tau in taus], axis=0)
    np.testing.assert_allclose(request.u_committed[0][:2] - own, 0.3 * sent[0.1][:2] + 0.7 * sent[0.2][:2],
                               rtol=0, atol=1e-12)
    assert sys.get_run_state(ctx).feedback is None


def test_periodic_mode_never_corrects(scen):
    sys, sim, ctx = _leaf(scen, mode="periodic")
    x = make_reference(scen.reference).state(0.0)
    x[0] += 0.01
    sys.get_payload_state_input_port().FixValue(ctx, x)
    for t in np.arange(0.05, 0.6, 0.1):
        sim.AdvanceTo(t)
        assert sys.get_run_state(ctx).feedback is None
    assert sys.get_run_state(ctx).solves == 6
