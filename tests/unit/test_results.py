"""``results.compute_summary`` on small trajectories built by hand.

Every closed-loop test reads its pass/fail numbers through ``compute_summary``; here each
metric is checked against a value worked out by hand for a synthetic trajectory. The
trajectories have the arrays and shapes ``simulate`` logs (``t`` (T,), ``payload_state`` and
``payload_reference`` (T, 13), ``quad_state`` (T, N, 13), ``cable_tension`` (T, N),
``quad_command`` and ``quad_command_raw`` (T, N, 4), ``wrench`` and ``payload_disturbance``
(T, 6)), sampled every 1/64 s like the loggers. The base is the paper-circle team at rest:
payload at ``P0``, level, every cable vertical at its length, tension 0.5 N, thrust 1 N.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.math import RollPitchYaw, RotationMatrix

from drake_etnmpc.analysis.results import compute_summary
from drake_etnmpc.config.loading import scenario_from_dict

DT = 1.0 / 64.0
P0 = np.array([1.0, 0.0, 0.5])  # paper-circle's reference start
# The paper-circle team (scenario input, used to place the quadrotors): attachment points on
# the payload's top face and 1 m cables.
ATT = np.array([[0.3048, 0.3048, 0.2286], [-0.3048, 0.3048, 0.2286],
                [-0.3048, -0.3048, 0.2286], [0.3048, -0.3048, 0.2286]])
LENGTH = 1.0
N = 4


def quat_wxyz(R: RotationMatrix) -> np.ndarray:
    q = R.ToQuaternion()
    return np.array([q.w(), q.x(), q.y(), q.z()])


def rest_traj(T: int, payload_pos=P0, yaw: float = 0.0) -> dict:
    """T samples of the team at rest: payload at ``payload_pos`` with yaw ``yaw``, every
    quadrotor straight above its (rotated) attachment point at the cable length."""
    R = RotationMatrix.MakeZRotation(yaw)
    x = np.zeros((T, 13))
    x[:, :3] = payload_pos
    x[:, 3:7] = quat_wxyz(R)
    quads = np.zeros((T, N, 13))
    for i in range(N):
        quads[:, i, :3] = np.asarray(payload_pos) + R.multiply(ATT[i]) + [0.0, 0.0, LENGTH]
        quads[:, i, 3] = 1.0
    cmd = np.zeros((T, N, 4))
    cmd[..., 0] = 1.0
    return {
        "t": np.arange(T) * DT,
        "payload_state": x,
        "payload_reference": x.copy(),
        "quad_state": quads,
        "cable_tension": np.full((T, N), 0.5),
        "quad_command": cmd.copy(),
        "quad_command_raw": cmd,
        "wrench": np.zeros((T, 6)),
        "payload_disturbance": np.zeros((T, 6)),
    }


def summary(traj, tree=None):
    return compute_summary(scenario_from_dict(tree or {}), traj, controller="geometric", solver=None,
                           wall_time_s=1.0)


def test_the_team_data_used_here_is_the_scenarios():
    """The hand-made configurations use paper-circle's attachment points, lengths and limits."""
    s = scenario_from_dict({}).plant_system()
    np.testing.assert_array_equal(s.attachments, ATT)
    np.testing.assert_array_equal(s.cable_lengths, [LENGTH] * N)
    assert (s.thrust_min, s.thrust_max) == (0.48, 4.24)


def test_the_team_at_rest_has_no_error():
    s = summary(rest_traj(64))
    assert s["payload_position_rmse_m"] == 0.0 and s["payload_position_max_error_m"] == 0.0
    assert s["payload_attitude_rmse_rad"] == 0.0
    assert s["slack_events"] == 0 and s["thrust_saturation_fraction"] == 0.0
    assert s["max_cable_length_error_m"] == pytest.approx(0.0, abs=1e-15)
    assert s["min_cable_tension_n"] == s["max_cable_tension_n"] == 0.5
    assert s["finite"] is True
    assert s["min_obstacle_clearance_m"] is None and s["obstacle_collision"] is None
    assert s["duration_s"] == pytest.approx(63 * DT) and s["n_quads"] == 4


# --------------------------------------------------------------------------- position errors


def test_position_rmse_and_rmse_after_the_settle_time():
    """256 samples (0 to 255/64 s). Before 2 s (samples 0-127) the reference is 0.3 m off in x;
    from 2 s on (samples 128-255) it is (0.03, 0.04, 0) m off (0.05 m) on the even samples and
    exact on the odd ones. By hand: RMSE after 2 s = sqrt(64 * 0.05² / 128) = 0.05/√2;
    whole run sqrt((128 * 0.09 + 64 * 0.0025) / 256) = sqrt(0.045625); max 0.3 and 0.05."""
    tr = rest_traj(256)
    ref = tr["payload_reference"]
    ref[:128, 0] -= 0.3
    ref[128::2, :2] += [0.03, 0.04]
    s = summary(tr)
    assert s["settle_time_s"] == 2.0
    assert s["payload_position_rmse_after_settle_m"] == pytest.approx(0.05 / math.sqrt(2.0), rel=1e-12)
    assert s["payload_position_rmse_m"] == pytest.approx(math.sqrt(0.045625), rel=1e-12)
    assert s["payload_position_max_error_m"] == pytest.approx(0.3, rel=1e-12)
    assert s["payload_position_max_error_after_settle_m"] == pytest.approx(0.05, rel=1e-12)


def test_attitude_rmse_is_the_rotation_angle():
    """The reference rolled by 0.3 rad and pitched by 0.4 rad on half the samples (a rotation
    whose angle, from pydrake's angle-axis, is the error there), level on the others:
    RMSE = angle/√2."""
    tr = rest_traj(128)
    R = RotationMatrix(RollPitchYaw(0.3, 0.4, 0.0))
    angle = R.ToAngleAxis().angle()
    tr["payload_reference"][::2, 3:7] = quat_wxyz(R)
    assert summary(tr)["payload_attitude_rmse_rad"] == pytest.approx(angle / math.sqrt(2.0), rel=1e-12)


# --------------------------------------------------------------------------- tensions


def test_two_slack_episodes_are_two_slack_events():
    """Cable 0 slack at samples 10-12 and again at 20, cable 3 never: two taut -> slack
    transitions. A cable slack from the first sample has no transition (a third case below)."""
    tr = rest_traj(64)
    ten = tr["cable_tension"]
    ten[10:13, 0] = 0.0
    ten[20, 0] = 0.0
    ten[30, 2] = 1.25
    s = summary(tr)
    assert s["slack_events"] == 2
    assert s["min_cable_tension_n"] == 0.0 and s["max_cable_tension_n"] == 1.25
    # The same two episodes on two cables, one of them lasting to the end of the log.
    tr = rest_traj(64)
    tr["cable_tension"][10:13, 0] = 0.0
    tr["cable_tension"][40:, 3] = 0.0
    assert summary(tr)["slack_events"] == 2
    # Slack from the start to sample 5: not a transition in the log.
    tr["cable_tension"][:6, 1] = 0.0
    assert summary(tr)["slack_events"] == 2


def test_a_nan_tension_is_not_finite():
    tr = rest_traj(32)
    tr["cable_tension"][17, 2] = np.nan
    assert summary(tr)["finite"] is False
    tr = rest_traj(32)
    tr["quad_command_raw"][3, 1, 2] = np.inf
    assert summary(tr)["finite"] is False


# --------------------------------------------------------------------------- obstacles


def test_cylinder_clearance_is_the_horizontal_distance():
    """A vertical cylinder, axis through (-2, 0), radius 0.15 m, center height 0; the payload
    at (-2, 0.2, 3) (0.2 m from the axis horizontally, 3 m above the center): clear by 0.05 m
    (3-D it would be 2.86 m). The quadrotors above it are farther from the axis (the nearest,
    at y = 0.2 - 0.3048, is 0.1048 m from the axis in y and 0.3048 m in x: 0.322 m)."""
    tree = {"obstacles": [{"kind": "cylinder", "center": [-2.0, 0.0, 0.0], "radius": 0.15}]}
    tr = rest_traj(16, payload_pos=(-2.0, 0.2, 3.0))
    s = summary(tr, tree)
    assert s["min_obstacle_clearance_m"] == pytest.approx(0.05, abs=1e-12)
    assert s["obstacle_collision"] is False
    # One sample with quadrotor 2 at 0.12 m from the axis (at its own height): inside by 0.03 m.
    tr["quad_state"][7, 2, :3] = [-2.0 + 0.072, -0.096, 4.5]  # horizontal 0.6 * 0.12, 0.8 * 0.12
    s = summary(tr, tree)
    assert s["min_obstacle_clearance_m"] == pytest.approx(-0.03, abs=1e-12)
    assert s["obstacle_collision"] is True


def test_sphere_clearance_is_the_3d_distance():
    """A sphere at (-2, 0, 1), radius 0.3 m; the payload at (-2, 0.3, 1.4): 0.5 m from the center
    (a 3-4-5 triangle), clear by 0.2 m (the horizontal distance alone would give 0). The
    quadrotors, 1.23 m higher, are farther."""
    tree = {"obstacles": [{"kind": "sphere", "center": [-2.0, 0.0, 1.0], "radius": 0.3}]}
    s = summary(rest_traj(16, payload_pos=(-2.0, 0.3, 1.4)), tree)
    assert s["min_obstacle_clearance_m"] == pytest.approx(0.2, abs=1e-12)
    assert s["obstacle_collision"] is False


def test_clearance_is_the_smallest_over_the_obstacles():
    """Both obstacles above, the payload at (-2, 0.2, 1.4): 0.2 m from the cylinder axis (clear
    by 0.05 m), sqrt(0.2² + 0.4²) - 0.3 = 0.147 m from the sphere's surface: 0.05 m."""
    tree = {"obstacles": [{"kind": "sphere", "center": [-2.0, 0.0, 1.0], "radius": 0.3},
                          {"kind": "cylinder", "center": [-2.0, 0.0, 0.0], "radius": 0.15}]}
    s = summary(rest_traj(16, payload_pos=(-2.0, 0.2, 1.4)), tree)
    assert s["min_obstacle_clearance_m"] == pytest.approx(0.05, abs=1e-12)
    # The cylinder's axis moved to (-2, -0.2): the payload is now 0.25 m clear of it and the
    # nearest quadrotor (0.3048 m off in x, 0.0952 m in y) 0.169 m; the sphere's 0.147 m is least.
    tree["obstacles"][1]["center"] = [-2.0, -0.2, 0.0]
    s = summary(rest_traj(16, payload_pos=(-2.0, 0.2, 1.4)), tree)
    assert s["min_obstacle_clearance_m"] == pytest.approx(math.sqrt(0.2) - 0.3, abs=1e-12)


# --------------------------------------------------------------------------- thrust saturation


def test_thrust_saturation_fraction_counts_commands_outside_the_limits():
    """100 samples x 4 quadrotors = 400 pairs: quadrotor 1 commands 5 N (> thrust_max 4.24 N)
    on 10 samples, quadrotor 2 0.3 N (< thrust_min 0.48 N) on 5; exactly 4.24 N and 0.48 N are
    inside. 15 / 400."""
    tr = rest_traj(100)
    f = tr["quad_command_raw"][..., 0]
    f[:10, 1] = 5.0
    f[50:55, 2] = 0.3
    f[60:70, 0] = 4.24
    f[70:80, 3] = 0.48
    s = summary(tr)
    assert s["thrust_saturation_fraction"] == pytest.approx(15 / 400, rel=1e-12)
    assert s["faults"] == {"active": []}


def test_thrust_saturation_inside_a_thrust_loss_window_counts_against_the_reduced_limit():
    """``[thrust_loss]`` quad 0 at half thrust (2.12 N) for 0.5 <= t < 1 s: samples 32-63.
    Quadrotor 0 commands 3 N (inside thrust_max) on samples 40-79: only 40-63 (24 samples) are
    saturated, the rest are after the window; quadrotor 1 commands 3 N on 32-63 too, but its
    limit is still 4.24 N. Of 100 x 4 pairs: 24 / 400; the faulty quadrotor inside its window:
    24 / 32."""
    tree = {"thrust_loss": {"quad": 0, "fraction": 0.5, "t_start": 0.5, "t_end": 1.0}}
    tr = rest_traj(100)
    f = tr["quad_command_raw"][..., 0]
    f[40:80, 0] = 3.0
    f[32:64, 1] = 3.0
    s = summary(tr, tree)
    assert s["thrust_saturation_fraction"] == pytest.approx(24 / 400, rel=1e-12)
    tl = s["faults"]["thrust_loss"]
    assert tl["saturation_fraction"] == pytest.approx(24 / 32, rel=1e-12)
    assert tl["limit_n"] == pytest.approx(2.12, rel=1e-12)
    # The window's first sample (t = 0.5 s) is inside, the one at t_end = 1 s is not.
    f[:] = 1.0
    f[32, 0] = f[64, 0] = 3.0
    s = summary(tr, tree)
    assert s["thrust_saturation_fraction"] == pytest.approx(1 / 400, rel=1e-12)
    assert s["faults"]["thrust_loss"]["saturation_fraction"] == pytest.approx(1 / 32, rel=1e-12)
    # Without the fault the same 3 N commands are all inside the limits.
    assert summary(tr)["thrust_saturation_fraction"] == 0.0


# --------------------------------------------------------------------------- cable length


def test_a_stretched_cable_is_the_length_error():
    """The payload turned by 90° about z (quadrotors above the rotated attachment points, so
    an unrotated attachment would be 0.61 m off), quadrotor 2 raised by 3 mm on samples 5-9
    (its vertical cable 3 mm long). Quadrotor 1 lowered 5 cm while its cable is slack (zero
    tension): a slack cable may be shorter than its length, so that does not count."""
    tr = rest_traj(32, yaw=math.pi / 2)
    tr["quad_state"][5:10, 2, 2] += 0.003
    tr["quad_state"][20:25, 1, 2] -= 0.05
    tr["cable_tension"][20:25, 1] = 0.0
    assert summary(tr)["max_cable_length_error_m"] == pytest.approx(0.003, abs=1e-12)


def test_a_taut_cable_shorter_than_its_length_is_a_length_error():
    """Quadrotor 3 lowered 2 mm while its cable carries tension: |(|d| − l)| = 2 mm."""
    tr = rest_traj(32)
    tr["quad_state"][12, 3, 2] -= 0.002
    assert summary(tr)["max_cable_length_error_m"] == pytest.approx(0.002, abs=1e-12)


def test_cable_length_uses_the_true_attachment_points():
    """``[mismatch]`` moves attachment point 0 by 4 mm in x on the real payload: quadrotors
    placed over the nominal points leave cable 0 sqrt(1 + 0.004²) − 1 long (stretched)."""
    tree = {"mismatch": {"attachment_offsets": [[0.004, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0],
                                                [0.0, 0.0, 0.0]]}}
    s = summary(rest_traj(8), tree)
    assert s["max_cable_length_error_m"] == pytest.approx(math.hypot(1.0, 0.004) - 1.0, rel=1e-9)


# --------------------------------------------------------------------------- inter-robot distance


def test_min_inter_robot_distance():
    """At rest the quadrotors are on a square of side 2 x 0.3048 m (diagonal 0.862 m); on one
    sample quadrotor 3 moves to (0.15, 0.2, 0) m from quadrotor 0: 0.25 m."""
    tr = rest_traj(16)
    assert summary(tr)["min_inter_robot_distance_m"] == pytest.approx(0.6096, abs=1e-12)
    tr["quad_state"][9, 3, :3] = tr["quad_state"][9, 0, :3] + [0.15, 0.2, 0.0]
    assert summary(tr)["min_inter_robot_distance_m"] == pytest.approx(0.25, abs=1e-12)
