"""The robust variant in closed loop (short OSQP runs): noise does not fire its trigger, a constant
push is corrected (offset-free), and the estimate and disturbance are logged."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from drake_etnmpc import load_scenario, simulate
from tests.runs import PAPER_CIRCLE_15S


def _noisy_hover():
    sc = load_scenario("hover")
    noise = load_scenario("sensor-noise").noise  # 1 cm, 0.01 rad, 2 cm/s, 0.02 rad/s
    return sc.replace(noise=noise, seed=0)


@pytest.fixture(scope="module")
def noisy_hover_runs():
    sc = _noisy_hover()
    return {robust: simulate(sc, "etnmpc", 4.0, solver="osqp", trigger="tight", robust=robust)
            for robust in (False, True)}


def test_noise_does_not_fire_the_robust_trigger(noisy_hover_runs):
    s = noisy_hover_runs[True].summary
    r = s["robust"]
    assert r["trigger_checks"] == 40
    assert r["threshold_triggers"] <= r["trigger_checks"] / 10
    # The paper's trigger on the raw measurement fires on the noise (the issue's "tight solves at
    # every check"): the test would not notice a robust trigger that fell back to it.
    paper_threshold = sum(1 for x in noisy_hover_runs[False].solves if x["cause"] == "threshold")
    assert paper_threshold > r["trigger_checks"] / 4


def test_estimate_is_logged_and_inside_its_3_sigma(noisy_hover_runs):
    res = noisy_hover_runs[True]
    tr = res.trajectory
    n = tr["t"].size
    assert tr["payload_estimate"].shape == (n, 13) and tr["estimate_std"].shape == (n, 18)
    assert tr["disturbance_estimate"].shape == (n, 6) and tr["external_wrench_estimate"].shape == (n, 6)
    assert res.summary["robust"]["external_wrench_estimate_final"] == list(tr["external_wrench_estimate"][-1])
    within = res.summary["robust"]["estimate_within_3sigma"]
    assert within["position"] >= 0.97
    # Better than the measurement it filters.
    err = np.linalg.norm(tr["payload_estimate"][:, :3] - tr["payload_state"][:, :3], axis=1)
    meas = np.linalg.norm(tr["payload_state_measured"][:, :3] - tr["payload_state"][:, :3], axis=1)
    assert np.sqrt(np.mean(err[64:] ** 2)) < 0.5 * np.sqrt(np.mean(meas[64:] ** 2))


def test_constant_push_is_corrected():
    """0.47 N along +x from t = 0 (constant-push): the paper's scheme keeps an offset of tens of
    centimetres; offset-free, the mean error over the last 2 s of 8 is below 2 cm, and from 4 s on
    ET medium solves at most at a third of the checks. Issue #15's force target: the external
    estimate (fed the cables' measured wrench) within 10 % of the push by 3 s and after it; the
    NMPC's own disturbance is the push as its model sees it (0.77 of it, docs/robust.md)."""
    res = simulate("constant-push", "etnmpc", 8.0, solver="osqp", trigger="medium", robust=True)
    tr = res.trajectory
    t = tr["t"]
    err = np.linalg.norm(tr["payload_state"][:, :3] - tr["payload_reference"][:, :3], axis=1)
    assert err[t >= 6.0].mean() < 0.02
    d = tr["disturbance_estimate"][t >= 6.0, :3].mean(axis=0)
    assert 0.25 < d[0] < 0.55 and abs(d[1]) < 0.05  # the push along +x, as the NMPC's model sees it
    push = np.asarray(res.scenario.disturbance.force)
    ext = tr["external_wrench_estimate"][t >= 3.0, :3]
    assert np.linalg.norm(ext - push, axis=1).max() <= 0.1 * np.linalg.norm(push)
    rb = res.summary["robust"]  # what the realistic suite's push table reads
    assert rb["external_force_error_max_from_3s_n"] == pytest.approx(np.linalg.norm(ext - push, axis=1).max())
    assert rb["external_force_at_3s"] == list(ext[0])
    # Issue #15's solve target (50 of 150 checks) once the start transient is over: the pitch
    # moment the cable layer's force shortfall leaves must be in the estimate, or every plan
    # predicts a rotation that does not come and the threshold fires at every σ.
    late = [r for r in res.solves if r["t"] >= 4.0 - 1e-9]
    assert 3 * len(late) <= res.summary["trigger_checks"] * (8.0 - 4.0) / 8.0


def test_the_push_estimate_holds_its_target_with_noisy_load_cells():
    """[noise] tension_std = 0.1 N per cable at 256 Hz: the external estimate of constant-push
    stays within 10 % of the push from 3 s on (measured 15 s: largest error 0.036 N against 0.016
    without the noise; the filter averages it), and the NMPC's run is unchanged."""
    sc = load_scenario("constant-push")
    noisy = sc.replace(noise=dataclasses.replace(sc.noise, tension_std=0.1))
    res = simulate(noisy, "etnmpc", 5.0, solver="osqp", trigger="medium", robust=True)
    rb = res.summary["robust"]
    assert rb["external_force_error_max_from_3s_n"] <= 0.1 * np.linalg.norm(sc.disturbance.force)
    exact = simulate(sc, "etnmpc", 5.0, solver="osqp", trigger="medium", robust=True)
    np.testing.assert_array_equal(res.trajectory["payload_state"], exact.trajectory["payload_state"])
    assert not np.array_equal(res.trajectory["external_wrench_estimate"], exact.trajectory["external_wrench_estimate"])


@pytest.mark.parametrize("scenario", ["sensor-noise", "mocap-noise"])
def test_noise_costs_the_robust_et_at_most_the_issue_target(scenario):
    """Issue #15's sensor-noise target, 6 mm RMSE after 2 s with --robust (the paper's periodic
    NMPC: 8.9 mm), for ET medium --robust in 8 s, with at most the suite's solve budget (50 in
    15 s). mocap-noise (the pose only, 2 mm and 0.005 rad) is held to the same bound: its
    position noise is a fifth of sensor-noise's. The estimator's noise densities set this:
    with the old acceleration_noise 0.5 sensor-noise gave 7.4 mm, with
    angular_acceleration_noise 3.0 mocap-noise's attitude ran away (27.6 mm)."""
    res = simulate(scenario, "etnmpc", 8.0, solver="osqp", trigger="medium", robust=True)
    s = res.summary
    assert s["nmpc_solves"] <= 50 * 8.0 / 15.0
    assert s["payload_position_rmse_after_settle_m"] <= 0.006


def _rmse_after_2s(runs, scenario, controller, robust, **kw):
    """RMSE after 2 s of a 15 s OSQP run, through the session's runs (the paper's periodic run on
    paper-circle is test_closed_loop_nmpc's)."""
    if robust:
        kw["robust"] = True
    return runs(scenario, controller, 15.0, solver="osqp", **kw).summary["payload_position_rmse_after_settle_m"]


@PAPER_CIRCLE_15S
@pytest.mark.parametrize("preset", ["medium", "loose"])
def test_robust_does_not_hurt_without_a_disturbance(closed_loop_runs, preset):
    """Issue #15: on the nominal paper-circle (nothing to be robust against) ET medium and loose
    --robust track within 1.1x the paper's periodic NMPC after 2 s (the start transient's cable
    shortfall must not stay in the compensated disturbance; loose: its σ = 4 must give way in the
    start transient, the preset's sigma_waiver 5.5; with 20, 0.56 mm against 0.31)."""
    periodic = _rmse_after_2s(closed_loop_runs, "paper-circle", "periodic-nmpc", False)
    robust = _rmse_after_2s(closed_loop_runs, "paper-circle", "etnmpc", True, trigger=preset)
    assert robust <= 1.1 * periodic


def test_robust_periodic_under_comm_loss_is_not_worse_than_the_paper(closed_loop_runs):
    """Issue #15: under comm-loss the robust periodic NMPC tracks within 1.1x the paper's (the
    estimator's input is the team's received command; the cable layer's lag must be modelled)."""
    periodic = _rmse_after_2s(closed_loop_runs, "comm-loss", "periodic-nmpc", False)
    robust = _rmse_after_2s(closed_loop_runs, "comm-loss", "periodic-nmpc", True)
    assert robust <= 1.1 * periodic


def _late_rmse(res, t0: float) -> float:
    tr = res.trajectory
    err = np.linalg.norm(tr["payload_state"][:, :3] - tr["payload_reference"][:, :3], axis=1)
    return float(np.sqrt(np.mean(err[tr["t"] >= t0] ** 2)))


def test_a_modelled_comm_delay_keeps_the_loop_and_the_saving(closed_loop_runs):
    """comm-delay (plans reach the team 0.2 s late), --robust, 7 s: the NMPC commits every channel
    of the stages before its plan arrives (docs/robust.md), so the plans predict what the payload
    receives. Without that the same runs diverge (the paper's periodic NMPC: 18 m RMSE); with the
    horizontal force committed over L only, 69 mm at 5-6 s. The periodic NMPC then tracks over
    5-7 s within 2x the delay-free run (its remaining error: feedback 0.2 s older), without a
    failure or a slack cable; ET medium and loose with at most the suite's budget (50 of 150
    checks) and within the issue's 1.1x of the periodic run after 2 s: the feedback between
    solves runs with the delay in its model (without it, loose 10.2 mm against 6.1)."""
    periodic = closed_loop_runs("comm-delay", "periodic-nmpc", 7.0, solver="osqp", robust=True)
    nominal = closed_loop_runs("paper-circle", "periodic-nmpc", 7.0, solver="osqp", robust=True)
    s = periodic.summary
    assert s["nmpc_failures"] == 0 and s["slack_events"] == 0
    assert _late_rmse(periodic, 5.0) <= 2.0 * _late_rmse(nominal, 5.0)
    key = "payload_position_rmse_after_settle_m"
    for preset in ("medium", "loose"):
        et = closed_loop_runs("comm-delay", "etnmpc", 7.0, solver="osqp", trigger=preset, robust=True).summary
        assert et["robust"]["feedback"] and et["nmpc_failures"] == 0 and et["nmpc_solves"] <= 50 * 7.0 / 15.0
        assert et[key] <= 1.1 * s[key], preset


@pytest.mark.parametrize("delay", [0.2, 0.05])
def test_under_delay_and_loss_the_nmpc_records_what_the_team_applies(delay):
    """comm-delay with loss 0.3 (each plan sent twice, corrections in the messages), the real
    NMPC, ET medium --robust, 3 s. At every 5 ms the NMPC's ``expected_wrench`` is the team's
    input with its delayed channels as applied L = 0.23 s earlier, except at the instant a lost
    message is due (the update that finds it lost runs there); each solve's ``u_prev`` and
    committed stages are what the team applies over them, whenever no message sent before the
    solve is lost and not yet due. Needs the NMPC's history to reach L + D + dt back (with D
    only, 0.43 N off in u_prev and most samples off); with 0.05 s, shorter than a period, a lost
    correction goes again between checks, and a plan that ends a held correction must leave the
    record with it when it is lost (it stayed: 17 samples off; both found by review)."""
    from drake_etnmpc.config.loading import load_scenario
    from drake_etnmpc.diagram import build_diagram
    from drake_etnmpc.nmpc.et_nmpc import EventTriggeredNmpc
    from drake_etnmpc.simulation import make_simulator, prepare_scenario

    sc = load_scenario("comm-delay")
    sc = prepare_scenario(sc.replace(comm=dataclasses.replace(sc.comm, loss_probability=0.3, delay=delay)),
                          solver="osqp", trigger="medium", robust=True)
    d = build_diagram(sc, "etnmpc")
    nmpc = next(s for s in d.GetSystems() if isinstance(s, EventTriggeredNmpc))
    ch = d.GetSubsystemByName("plan_channel")
    requests = []
    solve = nmpc.nmpc.solve_request
    nmpc.nmpc.solve_request = lambda r: requests.append(r) or solve(r)
    sim = make_simulator(d, sc)
    sim.Initialize()
    lead, mask = nmpc.nmpc.input_delay, np.asarray(nmpc.nmpc.delayed_channels, dtype=bool)
    n_lead, D = round(lead / 0.005), sc.comm.delay
    team, off = {}, []
    for i in range(1, 601):
        sim.AdvanceTo(i * 0.005)
        ctx = sim.get_context()
        c = ch.GetMyContextFromRoot(ctx)
        team[i] = np.concatenate([ch.GetOutputPort("wrench").Eval(c), ch.GetOutputPort("lambda").Eval(c)])
        expected = nmpc.GetOutputPort("expected_wrench").Eval(nmpc.GetMyContextFromRoot(ctx))
        if i > n_lead and not np.allclose(expected, received(team, i, n_lead, mask)[:6], rtol=0, atol=1e-9):
            off.append(i)
    stats = nmpc.get_statistics(nmpc.GetMyContextFromRoot(sim.get_context()))
    sent = sorted([r["t"] for r in stats["solves"] if r["success"]] + list(stats["message_times"]))
    due_lost = {round((t + D) / 0.005) for t in sent if ch.lost(t)}
    assert stats["messages_resent"] >= 10 and stats["ancillary_corrections"] >= 5 and len(due_lost) >= 8
    assert set(off) <= due_lost, [0.005 * i for i in off if i not in due_lost]
    checked = 0
    for r in requests:
        i0 = round(r.t / 0.005)
        if any(t < r.t < t + D + 1e-9 and ch.lost(t) for t in sent) or i0 - 20 <= n_lead:
            continue  # a lost message not yet due at the solve: the NMPC cannot know
        every = np.ones_like(mask)
        rows = [(r.u_prev, np.mean([received(team, i, n_lead, mask) for i in range(i0 - 20, i0)], axis=0), every)]
        # Committed: every channel of the stages before the plan arrives, the delayed ones after.
        rows += [(r.u_committed[k], np.mean([received(team, i, n_lead, mask) for i in range(i0 + 20 * k, i0 + 20 * k + 20)],
                                            axis=0), every if k < nmpc.nmpc.arrival_stages else mask)
                 for k in range(len(r.u_committed)) if i0 + 20 * k + 19 in team]
        for got, want, sel in rows:
            np.testing.assert_allclose(got[sel], want[sel], rtol=0, atol=1e-9, err_msg=f"solve at {r.t:.2f} s")
            checked += 1
    assert checked >= 5


def received(team, i, n_lead, mask):
    """What the payload receives at sample ``i``: the team's input, its delayed channels as
    applied ``n_lead`` samples earlier."""
    w = team[i].copy()
    w[mask] = team[i - n_lead][mask]
    return w
