"""The same event-triggered closed loop with the two ways of solving the NMPC.

SNOPT solves the full nonlinear program to convergence at every solve; OSQP runs real-time
SQP iterations (one QP from the shifted plan, more only where needed). If the real-time
iterations were a poor approximation, the OSQP runs would trigger differently or track worse.
paper-circle, 15 s, the default SNOPT (the README's headline table) against OSQP (the speed
runs and most tests), medium and tight: the same solves, and the RMSE after 2 s within the
README's "within 0.01 mm" (measured 0.6342/0.6387 and 0.3374/0.3454 mm). The OSQP runs are
test_closed_loop_nmpc's (the session's ``closed_loop_runs``, the same xdist group).
"""
import pytest

from tests.runs import PAPER_CIRCLE_15S


@PAPER_CIRCLE_15S
@pytest.mark.parametrize("trigger", ["medium", "tight"])
def test_snopt_and_osqp_give_the_same_closed_loop(closed_loop_runs, trigger):
    a, b = (closed_loop_runs.summary("paper-circle", "etnmpc", 15.0, solver=solver, trigger=trigger)
            for solver in ("osqp", "snopt"))
    assert a["nmpc_failures"] == 0 and b["nmpc_failures"] == 0
    assert a["nmpc_solves"] == b["nmpc_solves"], (a["nmpc_solves"], b["nmpc_solves"])
    da = abs(a["payload_position_rmse_after_settle_m"] - b["payload_position_rmse_after_settle_m"])
    assert da <= 1e-5, (a["payload_position_rmse_after_settle_m"], b["payload_position_rmse_after_settle_m"])
    # Over the whole run (the 0-2 s start transient dominates, ~3 cm) they agree to 0.1 mm.
    assert abs(a["payload_position_rmse_m"] - b["payload_position_rmse_m"]) <= 1e-4
