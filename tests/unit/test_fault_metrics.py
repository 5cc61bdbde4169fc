"""The summary's fault metrics (``summary["faults"]``) on trajectories built by hand (issue #17).

The trajectory is tests/unit/test_results.py's team at rest, 9 s at 64 Hz (samples k = 0 … 576,
t = k/64), with the reference moved along x so that the position error is, by construction,
0.01 m everywhere except: 0.1 m over 2 s ≤ t ≤ 3 s (k = 128 … 192), 0.2 m at t = 4.5 s (k = 288),
0.5 m at t = 6 s (k = 384) and 0.03 m at t = 8.5 s (k = 544). Every expected value is worked out
from that list: the error after the onset (max and RMSE), the final error (the MEAN over the
last second, k = 512 … 576), the gust's window (the gust and the 2 s after it: k = 128 … 320),
the mass change's after-change window and the thrust loss's saturation inside its window.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from drake_etnmpc.analysis.results import FINAL_WINDOW_S, GUST_RECOVERY_S
from tests.unit.test_results import rest_traj, summary

T = 577  # 0 … 9 s
BASE = 0.01
SPIKES = {288: 0.2, 384: 0.5, 544: 0.03}
GUST = range(128, 193)


def error_traj() -> dict:
    tr = rest_traj(T)
    e = np.full(T, BASE)
    e[GUST.start:GUST.stop] = 0.1
    for k, v in SPIKES.items():
        e[k] = v
    tr["payload_reference"][:, 0] -= e
    return tr


def rms(values_and_counts) -> float:
    """RMS of a multiset given as ((value, count), ...)."""
    n = sum(c for _, c in values_and_counts)
    return math.sqrt(sum(v * v * c for v, c in values_and_counts) / n)


def test_the_windows_used_here_are_the_summary_s():
    assert (GUST_RECOVERY_S, FINAL_WINDOW_S) == (2.0, 1.0)


def test_wind_gust_window_includes_its_recovery_and_final_error_is_a_mean():
    """Gust 2 s to 3 s: onset 2 s; its window ends at 3 + 2 = 5 s, so it holds the 0.2 m at 4.5 s
    (not the gust alone: 0.1 m) and not the 0.5 m at 6 s; after the onset (k = 128 … 576, 449
    samples): max 0.5 m, RMSE of {0.1 × 65, 0.2, 0.5, 0.03, 0.01 × 381}; final error: the mean of
    {0.03, 0.01 × 64} over k = 512 … 576 (the max would be 0.03)."""
    s = summary(error_traj(), {"wind": {"amplitude": 0.5, "t_start": 2.0, "duration": 1.0}})
    f = s["faults"]
    assert f["active"] == ["wind"] and f["onset_s"] == 2.0
    assert f["wind"]["max_error_m"] == pytest.approx(0.2, rel=1e-12)
    assert (f["wind"]["t_start"], f["wind"]["t_end"]) == (2.0, 3.0)
    assert f["payload_position_max_error_after_onset_m"] == pytest.approx(0.5, rel=1e-12)
    assert f["payload_position_rmse_after_onset_m"] == pytest.approx(
        rms([(0.1, 65), (0.2, 1), (0.5, 1), (0.03, 1), (BASE, 449 - 68)]), rel=1e-12)
    assert f["final_error_m"] == pytest.approx((0.03 + 64 * BASE) / 65, rel=1e-12)


def test_mass_change_window_starts_at_the_change():
    """Change at 4 s (k = 256 … 576, 321 samples): max 0.5 m, RMSE of {0.2, 0.5, 0.03,
    0.01 × 318}; onset 4 s, so the gust-like 0.1 m before it is not counted."""
    s = summary(error_traj(), {"mass_change": {"time": 4.0, "mass_factor": 1.5, "inertia_factor": 2.0}})
    f = s["faults"]
    assert f["onset_s"] == 4.0
    mc = f["mass_change"]
    assert mc["max_error_after_m"] == pytest.approx(0.5, rel=1e-12)
    assert mc["rmse_after_m"] == pytest.approx(rms([(0.2, 1), (0.5, 1), (0.03, 1), (BASE, 318)]), rel=1e-12)
    assert f["payload_position_rmse_after_onset_m"] == pytest.approx(mc["rmse_after_m"], rel=1e-12)
    assert mc["payload_mass_after_kg"] == pytest.approx(0.232 * 1.5, rel=1e-12)
    assert (mc["mass_factor"], mc["inertia_factor"]) == (1.5, 2.0)


def test_thrust_loss_saturation_counts_the_faulty_quadrotor_inside_its_window():
    """Quad 1 limited to 0.5 × 4.24 = 2.12 N over 3 s ≤ t < 5 s (k = 192 … 319, 128 samples);
    it asks for 3 N on k = 192 … 223 (32 samples, saturated: 0.25 of the window) and on
    k = 400 … 409 (after the window, where 3 N is inside the full limit: not counted). Max error
    after 3 s: 0.5 m."""
    tr = error_traj()
    tr["quad_command_raw"][192:224, 1, 0] = 3.0
    tr["quad_command_raw"][400:410, 1, 0] = 3.0
    s = summary(tr, {"thrust_loss": {"quad": 1, "fraction": 0.5, "t_start": 3.0, "t_end": 5.0}})
    tl = s["faults"]["thrust_loss"]
    assert tl["saturation_fraction"] == pytest.approx(0.25, rel=1e-12)
    assert tl["limit_n"] == pytest.approx(2.12, rel=1e-12)
    assert tl["max_error_after_m"] == pytest.approx(0.5, rel=1e-12)
    assert s["thrust_saturation_fraction"] == pytest.approx(32 / (T * 4), rel=1e-12)
    assert s["faults"]["final_error_m"] == pytest.approx((0.03 + 64 * BASE) / 65, rel=1e-12)
