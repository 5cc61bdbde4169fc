"""The NMPC's cable-lag model in closed loop on the cable plant: the lag state the ET-NMPC
propagates predicts the force the cables apply (logged tensions and cable directions). The model
alone is in tests/unit/test_cable_lag.py."""
from __future__ import annotations

import numpy as np

from drake_etnmpc import simulate
from drake_etnmpc.nmpc import PayloadNmpc
from drake_etnmpc.core.rotations import quat_to_rot


def test_et_lag_state_follows_the_force_the_cables_apply(lag_circle):
    """In closed loop on the cable plant, the lag state the ET-NMPC propagates from the inputs it
    sent predicts the horizontal force the cables actually apply (from tensions and directions)."""
    nmpc = PayloadNmpc(lag_circle, solver="osqp")
    seen = []
    solve_request = nmpc.solve_request

    def recording(request):
        seen.append((request.t, np.array(request.lag_state)))
        return solve_request(request)

    nmpc.solve_request = recording
    res = simulate(lag_circle, "periodic-nmpc", 5.0, solver="osqp", nmpc=nmpc)
    assert res.summary["completed"] and res.summary["nmpc_failures"] == 0
    tr = res.trajectory
    t, x = tr["t"], tr["payload_state"]
    att = np.einsum("tij,nj->tni", quat_to_rot(x[:, 3:7]), lag_circle.plant_system().attachments)
    u = tr["quad_state"][..., :3] - (x[:, None, :3] + att)
    F = np.einsum("tn,tni->ti", tr["cable_tension"], u / np.linalg.norm(u, axis=-1, keepdims=True))
    transient, steady = [], []
    for ts, y in seen:
        if ts < 0.5:
            continue
        Fi = [np.interp(ts, t, F[:, a]) for a in range(2)]  # the log is at 1/64 s, solves at 0.1 s
        (transient if ts < 2.0 else steady).append(np.abs(y[:2] - Fi).max())
    assert len(steady) >= 20 and len(transient) >= 10
    # Measured: <= 0.16 mN from 2 s on (forces of 20-40 mN); up to 11 mN in the initial
    # transient, where the forces reach 255 mN (the model is linear, the cable loop is not).
    assert max(steady) < 5e-4, max(steady)
    assert max(transient) < 0.1 * np.abs(F[(t >= 0.5) & (t < 2.0), :2]).max(), max(transient)
