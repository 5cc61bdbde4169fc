"""The first closed loop: geometric payload controller + allocator + cable controllers + cable plant."""
import dataclasses

import numpy as np
import pytest

from drake_etnmpc import load_scenario, simulate
from drake_etnmpc.scenario import DisturbanceParams


def check_physical(s):
    assert s["finite"] and s["completed"]
    assert s["min_cable_tension_n"] > 0.0, "a cable went slack"
    assert s["slack_events"] == 0
    assert s["thrust_saturation_fraction"] == 0.0
    assert s["max_cable_length_error_m"] <= 1e-4


@pytest.fixture(scope="module")
def circle_run():
    return simulate(load_scenario("paper-circle"), "geometric", 15.0)


def test_paper_circle_tracks(circle_run):
    s = circle_run.summary
    check_physical(s)
    assert s["payload_position_rmse_after_settle_m"] <= 0.05
    assert s["payload_attitude_rmse_rad"] < 0.05
    assert s["min_inter_robot_distance_m"] > 0.4


@pytest.mark.parametrize("name", ["triangle-3", "hexagon-6", "paper-rectangle"])
def test_other_teams_and_references(name):
    s = simulate(load_scenario(name), "geometric", 8.0).summary
    check_physical(s)
    assert s["payload_position_rmse_after_settle_m"] <= 0.05


def test_lateral_disturbance_gives_bounded_steady_error():
    sc = load_scenario("hover")
    sc = sc.replace(disturbance=DisturbanceParams(force=(0.5, 0.0, 0.0), t_start=1.0))
    res = simulate(sc, "geometric", 8.0)
    s = res.summary
    check_physical(s)
    tr = res.trajectory
    e = tr["payload_state"][:, :3] - tr["payload_reference"][:, :3]
    late = tr["t"] > 6.0
    # A PD law without integral action settles at the offset F / (kp mL) along the push.
    kp = sc.controller.kp
    expected = 0.5 / (kp * sc.system.payload_mass)
    assert np.all(np.abs(e[late, 0] - e[late, 0].mean()) < 0.01), "not settled"
    assert 0.3 * expected < e[late, 0].mean() < 1.5 * expected, (e[late, 0].mean(), expected)
    assert np.abs(e[late, 1:]).max() < 0.05
