"""Faults in closed loop (issue #7): geometric runs with the fault scenarios, and the NMPC-only
faults (message loss/delay, solver failures) with the event-triggered NMPC and SNOPT for 1.5 s.
The scenario keys and the fault systems alone are in tests/unit/test_faults.py.

Documented bounds (geometric controller, paper-circle team, default gains):

* gust: lateral force is made only by the payload's PD loop (the quadrotors'
  feed-forward acts along the cables), stiffness ``k_p m_L`` = 1.39 N/m and ζ = 0.82,
  whose response to any 1−cos pulse of peak A stays below the static deflection
  ``A / (k_p m_L)`` times the step overshoot (1.01). Bound: max error over the gust
  and 2 s after it ≤ 1.1 A/(k_p m_L) + 2 cm (tracking error without gust); and the
  gust must show (≥ 0.5 A/(k_p m_L)) and die out (< 5 cm 3 s after it ends).
* payload mass +Δm at t_c, model not told: the vertical loop's stiffness is
  ``k_p (m_L + N m_q)`` (the payload PD plus the quadrotors' own feed-forward of the
  same commanded acceleration), so the payload settles ``Δm g / (k_p (m_L + N m_q))``
  = 9.2 cm low. Bound: max error after t_c ≤ 1.25 × that + 1 cm; the error over the
  last second within 20 % of it.
"""
import math

import numpy as np
import pytest

from drake_etnmpc import load_scenario, simulate
from drake_etnmpc.faults import message_lost
from drake_etnmpc.config.loading import scenario_from_dict


def _check_common(s):
    for k in ("payload_position_rmse_m", "payload_position_max_error_m", "slack_events",
              "thrust_saturation_fraction", "nmpc_failures", "messages_sent", "messages_lost"):
        assert s[k] is not None, k
    assert s["completed"] and s["finite"], s["stopped_because"]
    assert math.isfinite(s["payload_position_rmse_m"]) and math.isfinite(s["payload_position_max_error_m"])



@pytest.fixture
def baseline(closed_loop_runs):
    """paper-circle without faults, 9 s, geometric (read by the gust and mass-change tests)."""
    return closed_loop_runs("paper-circle", "geometric", 9.0).summary


BASELINE = pytest.mark.xdist_group("faults-geometric-baseline")



@BASELINE
def test_wind_gust_stays_within_bound(baseline):
    scen = load_scenario("wind-gust")
    s = simulate(scen, "geometric", 9.0).summary
    _check_common(s)
    f = s["faults"]
    assert f["active"] == ["wind"] and f["wind"]["peak_force_logged_n"] == pytest.approx(0.5, rel=1e-3)
    static = scen.wind.amplitude / (scen.controller.kp * scen.system.payload_mass)
    assert 0.5 * static <= f["wind"]["max_error_m"] <= 1.1 * static + 0.02, (f["wind"]["max_error_m"], static)
    assert f["final_error_m"] < 0.05  # recovered by t = 9 s (gust over at 6 s)
    assert s["payload_position_max_error_m"] >= baseline["payload_position_max_error_m"]



@BASELINE
def test_mass_change_stays_within_bound(baseline):
    scen = load_scenario("mass-change")
    s = simulate(scen, "geometric", 9.0).summary
    _check_common(s)
    mc = s["faults"]["mass_change"]
    sys_ = scen.system
    dm = (scen.mass_change.mass_factor - 1.0) * sys_.payload_mass
    sag = dm * sys_.gravity / (scen.controller.kp * (sys_.payload_mass + sys_.n_quads * sys_.quad_mass))
    assert mc["payload_mass_after_kg"] == pytest.approx(1.3 * 0.232)
    assert mc["max_error_after_m"] <= 1.25 * sag + 0.01, (mc, sag)
    assert abs(s["faults"]["final_error_m"] - sag) <= 0.2 * sag, (s["faults"]["final_error_m"], sag)
    # before the change the run is the fault-free one
    assert s["payload_position_max_error_m"] >= baseline["payload_position_max_error_m"] - 1e-12



def test_thrust_loss_runs_and_reports_the_faulty_quadrotor():
    s = simulate("thrust-loss", "geometric", 7.0).summary
    _check_common(s)
    tl = s["faults"]["thrust_loss"]
    assert tl["quad"] == 0 and tl["limit_n"] == pytest.approx(0.6 * 4.24)
    # 60 % of 4.24 N is less than that quadrotor's hover thrust (3.0 N): it saturates
    assert tl["saturation_fraction"] > 0.5
    assert s["thrust_saturation_fraction"] > 0.0



def test_thrust_loss_is_applied_to_the_plant():
    res = simulate("thrust-loss", "geometric", 6.0)
    tr = res.trajectory
    after = tr["t"] >= 5.0 + 1e-9
    assert np.all(tr["quad_command"][after, 0, 0] <= 0.6 * 4.24 + 1e-12)
    assert np.any(tr["quad_command_raw"][after, 0, 0] > 0.6 * 4.24 + 0.05)



def test_sensor_noise_runs_and_is_seeded():
    a = simulate("sensor-noise", "geometric", 3.0)
    _check_common(a.summary)
    nz = a.summary["faults"]["noise"]
    # Statistical bound. Position noise: 3 independent N(0, σ²) axes, σ = 1 cm, one fresh draw per
    # noise period (the controller's 1/256 s); the 1/64 s log sees n distinct draws (193 over 3 s).
    # R² = mean of |n_p|² over them is σ² χ²(3n) / n: mean 3σ², variance 6σ⁴/n. So R has mean
    # ≈ sqrt(3) σ and (delta method) standard error sqrt(6σ⁴/n) / (2 sqrt(3) σ) = σ / sqrt(2n),
    # relative 1/sqrt(6n) = 2.9 % at n = 193. Bound: 5 standard errors (14.7 %); measured
    # 0.017271 against 0.017321 (-0.29 %, 0.1 standard error).
    sc = load_scenario("sensor-noise")
    rate = sc.noise.rate_hz or sc.controller.rate_hz  # 0: the controllers' rate
    n = np.unique(np.floor(a.trajectory["t"] * rate + 1e-6)).size
    assert nz["position_error_rms_m"] == pytest.approx(math.sqrt(3) * 0.01, rel=5.0 / math.sqrt(6 * n)), n
    b = simulate("sensor-noise", "geometric", 3.0)
    c = simulate(load_scenario("sensor-noise").replace(seed=1), "geometric", 3.0)
    assert np.array_equal(a.trajectory["payload_state"], b.trajectory["payload_state"])
    assert not np.array_equal(a.trajectory["payload_state"], c.trajectory["payload_state"])
    # the allocator and cable controllers use the true state; only the payload controller sees noise
    d = a.trajectory["payload_state_measured"] - a.trajectory["payload_state"]
    assert np.abs(d[:, :3]).max() > 0.005



def test_obstacle_scenario_reports_clearance():
    s = simulate("obstacle", "geometric", 5.0).summary
    _check_common(s)
    # the geometric baseline does not avoid obstacles: it goes through the cylinder at t = 3.75 s
    assert s["min_obstacle_clearance_m"] is not None and s["min_obstacle_clearance_m"] < 0
    assert s["obstacle_collision"] is True



def test_comm_with_geometric_is_reported_as_not_applicable():
    s = simulate("comm-loss", "geometric", 0.5).summary
    _check_common(s)
    assert s["faults"]["comm"]["applies"] is False and s["messages_lost"] == 0



def test_message_loss_completes_and_counts():
    scen = load_scenario("comm-loss")
    res = simulate(scen, "etnmpc", 1.5, solver="snopt")
    s = res.summary
    _check_common(s)
    assert s["messages_sent"] >= 1
    sent = [r["t"] for r in res.solves if r["success"]]
    assert s["messages_sent"] == len(sent)
    expect = sum(message_lost(scen.comm, scen.seed, t, scen.nmpc.dt) for t in sent)
    assert s["messages_lost"] == expect
    assert s["messages_lost"] + s["messages_delivered"] + s["messages_in_flight"] == s["messages_sent"]



def test_solver_failures_keep_the_previous_plan_and_are_counted():
    from drake_etnmpc.diagram import build_diagram
    from drake_etnmpc.simulation import make_simulator

    scen = scenario_from_dict({"name": "sf", "seed": 3,
                               "solver_faults": {"failure_probability": 0.6, "t_start": 0.15}})
    d = build_diagram(scen, "etnmpc", solver="snopt")
    sim = make_simulator(d, scen)
    sim.AdvanceTo(1.2)
    nmpc = d.GetSubsystemByName("nmpc")
    stats = nmpc.get_statistics(sim.get_context())
    rec = stats["solves"]
    fails = [r for r in rec if not r["success"]]
    assert fails and all(r["status"].startswith("injected failure") for r in fails)
    assert stats["nmpc_failures"] == len(fails) and stats["messages_sent"] == len(rec) - len(fails)
    # the plan in use is the last accepted one, and a failure does not reset k_j
    last_ok = [r for r in rec if r["success"]][-1]
    assert nmpc.get_plan(sim.get_context()).t0 == pytest.approx(last_ok["t"])
    for a, b in zip(rec, rec[1:]):
        if not a["success"] and a["steps_since_last"] >= 0:
            assert b["steps_since_last"] == a["steps_since_last"] + (b["step"] - a["step"])



def test_iteration_limit_failures_do_not_stop_the_run():
    scen = scenario_from_dict({"name": "it1", "nmpc": {"max_iterations": 1}})
    s = simulate(scen, "etnmpc", 1.0, solver="snopt").summary
    _check_common(s)
    assert s["nmpc_solves"] >= 5 and s["nmpc_failures"] >= 1
    assert s["messages_sent"] == s["nmpc_solves"] - s["nmpc_failures"]



def test_lossless_channel_in_the_loop_equals_the_direct_connection():
    """[comm] active but with a negligible loss probability (no message lost): same run as without."""
    plain = simulate("paper-circle", "etnmpc", 0.8, solver="snopt")
    scen = scenario_from_dict({"name": "paper-circle", "comm": {"loss_probability": 1e-12}})
    chan = simulate(scen, "etnmpc", 0.8, solver="snopt")
    assert chan.summary["messages_lost"] == 0 and chan.summary["messages_sent"] == plain.summary["messages_sent"]
    for k in ("payload_state", "wrench", "quad_command"):
        assert np.array_equal(chan.trajectory[k], plain.trajectory[k]), k



@pytest.mark.parametrize("name", ["comm-delay", "solver-faults"])
def test_nmpc_fault_builtins_run_to_the_end(name):
    scen = load_scenario(name)
    res = simulate(scen, "etnmpc", 1.5, solver="snopt")
    s = res.summary
    _check_common(s)
    assert s["faults"]["active"] == scen.active_faults()
    if name == "comm-delay":
        sent = [r["t"] for r in res.solves if r["success"]]
        assert s["messages_delivered"] == sum(1 for t in sent if t + 0.2 <= s["duration_s"] + 1e-9)
        assert s["messages_in_flight"] == len(sent) - s["messages_delivered"] and s["messages_lost"] == 0
    else:
        assert s["injected_solver_failures"] == s["nmpc_failures"] - sum(
            1 for r in res.solves if not r["success"] and not r["status"].startswith("injected"))
