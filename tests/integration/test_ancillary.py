"""The ancillary feedback between solves in closed loop on the cable plant (paper-circle-ancillary):
the wrench sent is the plan's plus the held correction, and the lag state the ET-NMPC propagates
predicts the force the cables apply. The feedback alone is in tests/unit/test_ancillary.py."""
from __future__ import annotations

import numpy as np
import pytest

from drake_etnmpc import load_scenario, simulate
from drake_etnmpc.nmpc.ancillary import AncillaryFeedback
from drake_etnmpc.nmpc import PayloadNmpc
from drake_etnmpc.core.rotations import quat_to_rot


def test_in_closed_loop_the_lag_state_with_the_correction_matches_the_cables(monkeypatch):
    """ET-NMPC (medium) with the feedback acting, on the cable plant: the wrench sent between two
    checks is the plan's input plus the correction set at the first of them (none after a
    solve); the lag state it hands to each solve, propagated from what it sent including the
    corrections, predicts the horizontal force the cables actually apply."""
    scen = load_scenario("paper-circle-ancillary")
    nmpc = PayloadNmpc(scen, solver="osqp")
    seen, plans = [], []
    solve_request = nmpc.solve_request

    def recording(request):
        seen.append((request.t, np.array(request.lag_state)))
        plans.append(solve_request(request))
        return plans[-1]

    nmpc.solve_request = recording
    # Every correction the ET-NMPC holds, as it leaves AncillaryFeedback.limited (the last step,
    # the scaling to the tension bounds), in the order of the checks that set them.
    held = []
    limited = AncillaryFeedback.limited

    def recording_limited(self, *a, **kw):
        fb, scale = limited(self, *a, **kw)
        held.append(np.array(fb))
        return fb, scale

    monkeypatch.setattr(AncillaryFeedback, "limited", recording_limited)
    res = simulate(scen, "etnmpc", 9.0, solver="osqp", trigger="medium", nmpc=nmpc)
    s = res.summary
    assert s["completed"] and s["nmpc_failures"] == 0
    assert s["trigger"]["ancillary"] and s["ancillary_corrections"] == s["trigger_checks"] - s["nmpc_solves"]
    tr = res.trajectory
    t, x = tr["t"], tr["payload_state"]
    # The checks are every 0.1 s from 0; those without a solve set the corrections, in order.
    h = 0.1
    checks = np.arange(s["trigger_checks"]) * h
    solve_times = np.array([p[0] for p in seen])
    solved = np.array([np.any(np.abs(solve_times - tc) < 1e-9) for tc in checks])
    assert solved.sum() == s["nmpc_solves"] == len(plans)
    assert len(held) == s["ancillary_corrections"] == (~solved).sum()
    correction_at_check = {}
    for tc, fb in zip(checks[~solved], held):
        correction_at_check[round(tc / h)] = fb
    # The wrench logged between two checks (the logger samples an instant of a check before its
    # update: those samples are left out) minus the plan's own input is exactly the correction
    # held since the last check, zero after a solve.
    starts = np.array([p.t0 for p in plans])
    own = np.array([plans[np.searchsorted(starts, ti + 1e-9) - 1].input_at(ti)[:6] for ti in t])
    between = np.abs(t / h - np.round(t / h)) > 1e-6
    k = np.floor(t / h + 1e-9).astype(int)
    expected = np.array([correction_at_check.get(int(ki), np.zeros(6)) for ki in k])
    np.testing.assert_allclose((tr["wrench"] - own)[between], expected[between], rtol=0, atol=1e-12)
    # The feedback acted after the start transient, and the summary's largest |ΔF| is the
    # largest held.
    assert np.abs(expected[between & (t >= 2.0), :2]).max() > 0.0
    assert s["ancillary_max_correction_n"] == pytest.approx(max(np.linalg.norm(fb[:3]) for fb in held), abs=1e-15)
    att = np.einsum("tij,nj->tni", quat_to_rot(x[:, 3:7]), scen.plant_system().attachments)
    u = tr["quad_state"][..., :3] - (x[:, None, :3] + att)
    F = np.einsum("tn,tni->ti", tr["cable_tension"], u / np.linalg.norm(u, axis=-1, keepdims=True))
    steady = [np.abs(y[:2] - [np.interp(ts, t, F[:, a]) for a in range(2)]).max() for ts, y in seen if ts >= 2.0]
    assert len(steady) >= 6
    assert max(steady) < 5e-4, max(steady)
