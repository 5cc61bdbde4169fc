"""The robust variant's payload estimator (nmpc/ekf.py, nmpc/estimator.py) on analytic rigid-body
motions: the EKF's Jacobian against finite differences, convergence from a wrong start, the
disturbance estimate of a known push, its 3σ on a noisy hover, and velocities from the pose only."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_etnmpc import load_scenario
from drake_etnmpc.core.rotations import quat_error_vector
from drake_etnmpc.nmpc.ekf import ERROR_SIZE, ESTIMATE_SIZE, PayloadEkf, box_minus, box_plus
from drake_etnmpc.nmpc.cable_lag import CableLag
from drake_etnmpc.nmpc.estimator import PayloadEstimator

RATE = 256.0
SC = load_scenario("paper-circle")
SYS = SC.system
M = SYS.payload_mass
G = SYS.gravity
PUSH = np.array([0.47, 0.0, 0.0])


def _ekf(compiled=False):
    e = SC.estimator
    return PayloadEkf(M, SYS.payload_inertia, G, np.concatenate([
        np.full(3, e.acceleration_noise), np.full(3, e.angular_acceleration_noise),
        np.asarray(e.force_rate_noise, dtype=float), np.full(3, e.moment_rate_noise)]), compiled=compiled)


def test_transition_is_the_jacobian_of_propagate():
    ekf = _ekf()
    rng = np.random.default_rng(3)
    x = np.zeros(ESTIMATE_SIZE)
    x[0:3], x[7:10], x[10:13] = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    q = rng.normal(size=4)
    x[3:7] = q / np.linalg.norm(q)
    x[13:19] = 0.3 * rng.normal(size=6)
    u = np.concatenate([[0.1, -0.2, M * G], [0.01, 0.02, -0.01]])
    dt = 1.0 / 64.0
    Phi = ekf.transition(x, u, dt)
    x1 = ekf.propagate(x, u, dt)
    eps = 1e-6
    fd = np.empty((ERROR_SIZE, ERROR_SIZE))
    for j in range(ERROR_SIZE):
        d = np.zeros(ERROR_SIZE)
        d[j] = eps
        xp = ekf.propagate(box_plus(x, d), u, dt)
        xm = ekf.propagate(box_plus(x, -d), u, dt)
        fd[:, j] = (box_minus(xp, x1) - box_minus(xm, x1)) / (2 * eps)
    np.testing.assert_allclose(Phi, fd, atol=1e-7, rtol=1e-6)


def test_compiled_steps_equal_the_python_reference():
    ekf_py, ekf_c = _ekf(False), _ekf(True)
    x = np.zeros(ESTIMATE_SIZE)
    x[3], x[10:13], x[13] = 1.0, [0.2, -0.1, 0.3], 0.2
    P = np.eye(ERROR_SIZE) * 1e-2
    u = np.array([0.0, 0.1, M * G, 0.0, 0.0, 0.01])
    a = ekf_py.predict(x, P, u, 1 / RATE)
    b = ekf_c.predict(x, P, u, 1 / RATE)
    np.testing.assert_allclose(a[0], b[0], rtol=0, atol=1e-14)
    np.testing.assert_allclose(a[1], b[1], rtol=0, atol=1e-14)
    z = x[:13].copy()
    z[0] += 0.01
    for pose in (False, True):
        ca, cb = ekf_py.correct(a[0], a[1], z, np.full(12, 0.01), pose), ekf_c.correct(b[0], b[1], z, np.full(12, 0.01), pose)
        np.testing.assert_allclose(ca[0], cb[0], rtol=0, atol=1e-13)
        np.testing.assert_allclose(ca[1], cb[1], rtol=0, atol=1e-13)


_PURE_PYTHON_STEPS = """
import json, sys
import numpy as np
from drake_etnmpc.nmpc import ekf as kernels
from drake_etnmpc.nmpc.ekf import ERROR_SIZE, ESTIMATE_SIZE, PayloadEkf
assert not hasattr(kernels.propagate, "py_func") and not hasattr(kernels.box_plus, "py_func")  # plain Python
a = json.loads(sys.stdin.read())
ekf = PayloadEkf(a["m"], np.array(a["J"]), a["g"], np.array(a["q"]), compiled=False)
x, P = ekf.predict(np.array(a["x"]), np.array(a["P"]), np.array(a["u"]), a["dt"])
import drake_etnmpc
out = {"x": x.tolist(), "P": P.tolist(), "package": drake_etnmpc.__file__}
for pose in (False, True):
    xc, Pc, r = ekf.correct(x, P, np.array(a["z"]), np.array(a["R"]), pose)
    out[str(pose)] = [xc.tolist(), Pc.tolist()]
print(json.dumps(out))
"""


def test_compiled_steps_equal_their_python_source_without_numba():
    """The steps and every helper they call as plain Python (numba's NUMBA_DISABLE_JIT, in a child
    process) against the compiled kernels: ``compiled=False`` alone still runs the compiled
    helpers, so the comparison above does not see a helper that compiles differently."""
    import json
    import os
    import subprocess
    import sys

    rng = np.random.default_rng(5)
    x = np.zeros(ESTIMATE_SIZE)
    x[0:3], x[7:13], x[13:19] = rng.normal(size=3), 0.5 * rng.normal(size=6), 0.1 * rng.normal(size=6)
    q = rng.normal(size=4)
    x[3:7] = q / np.linalg.norm(q)
    A = rng.normal(size=(ERROR_SIZE, ERROR_SIZE))
    P = 1e-3 * (A @ A.T + np.eye(ERROR_SIZE))
    u = np.array([0.1, -0.2, M * G, 0.01, 0.02, -0.01])
    z = x[:13] + 0.01 * rng.normal(size=13)
    z[3:7] /= np.linalg.norm(z[3:7])
    R = np.full(12, 0.01)
    e = SC.estimator
    qd = np.concatenate([np.full(3, e.acceleration_noise), np.full(3, e.angular_acceleration_noise),
                         np.asarray(e.force_rate_noise, dtype=float), np.full(3, e.moment_rate_noise)])
    args = dict(m=M, J=SYS.payload_inertia.tolist(), g=G, q=qd.tolist(), x=x.tolist(), P=P.tolist(),
                u=u.tolist(), dt=1 / RATE, z=z.tolist(), R=R.tolist())
    import drake_etnmpc

    root = os.path.dirname(os.path.dirname(drake_etnmpc.__file__))  # this package, not another copy
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, "-c", _PURE_PYTHON_STEPS], input=json.dumps(args), env=env, cwd=root,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    ref = json.loads(done.stdout)
    assert os.path.samefile(ref["package"], drake_etnmpc.__file__)
    ekf = PayloadEkf(M, SYS.payload_inertia, G, qd, compiled=True)
    xp, Pp = ekf.predict(x, P, u, 1 / RATE)
    np.testing.assert_allclose(xp, ref["x"], rtol=0, atol=1e-13)
    np.testing.assert_allclose(Pp, ref["P"], rtol=0, atol=1e-13)
    for pose in (False, True):
        xc, Pc, _ = ekf.correct(xp, Pp, z, R, pose)
        np.testing.assert_allclose(xc, ref[str(pose)][0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(Pc, ref[str(pose)][1], rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- analytic truths

OMEGA_Z = 0.6  # rad/s about the body z axis (a principal axis: torque-free)
R_CIRCLE, W_CIRCLE = 1.0, 0.5


def _circle(t):
    """A payload on a horizontal circle, spinning about its z axis: (state (13,), wrench (6,))."""
    c, s = np.cos(W_CIRCLE * t), np.sin(W_CIRCLE * t)
    p = np.array([R_CIRCLE * c, R_CIRCLE * s, 1.0])
    v = np.array([-R_CIRCLE * W_CIRCLE * s, R_CIRCLE * W_CIRCLE * c, 0.0])
    a = -W_CIRCLE**2 * np.array([p[0], p[1], 0.0])
    h = 0.5 * OMEGA_Z * t
    x = np.concatenate([p, [np.cos(h), 0.0, 0.0, np.sin(h)], v, [0.0, 0.0, OMEGA_Z]])
    return x, np.concatenate([M * (a + [0.0, 0.0, G]), np.zeros(3)])


def _pushed_hover(t):
    """A payload under the hover wrench and a constant push ``PUSH`` it is not told of."""
    a = PUSH / M
    x = np.concatenate([0.5 * a * t * t, [1.0, 0.0, 0.0, 0.0], a * t, np.zeros(3)])
    return x, np.array([0.0, 0.0, M * G, 0.0, 0.0, 0.0])


def _run(truth, duration, *, noise=None, pose=False, initial_estimate=None, seed=0, input_lag=None, impulse=None):
    """Drive a PayloadEstimator at RATE with ``truth(t)`` (measurement, noisy if ``noise``
    (12,) std) and the truth's wrench (and ``impulse(t)`` on its impulse input); returns
    (t, true states, estimates, stds, disturbances)."""
    nz = dataclasses.replace(SC.noise, measurement="pose" if pose else "full")
    if noise is not None:
        nz = dataclasses.replace(nz, position_std=noise[0], attitude_std=noise[1],
                                 velocity_std=0.0 if pose else noise[2], angular_velocity_std=0.0 if pose else noise[3])
    est = PayloadEstimator(SYS, SC.estimator, nz, period=1 / RATE, initial_estimate=initial_estimate,
                           input_lag=input_lag, impulse_input=impulse is not None)
    sim = Simulator(est)
    ctx = sim.get_mutable_context()
    rng = np.random.default_rng(seed)
    out = {k: [] for k in ("t", "x", "e", "s", "d")}
    for k in range(int(round(duration * RATE))):
        t = k / RATE
        x, u = truth(t)
        z = x.copy()
        if noise is not None:
            z[0:3] += noise[0] * rng.normal(size=3)
            dq = noise[1] * rng.normal(size=3)
            z[3:7] = _qmul(z[3:7], np.concatenate([[1.0], 0.5 * dq]))
            z[3:7] /= np.linalg.norm(z[3:7])
            if not pose:
                z[7:10] += noise[2] * rng.normal(size=3)
                z[10:13] += noise[3] * rng.normal(size=3)
        if pose:  # what a pose-only measurement does not deliver must not be read
            z[7:13] = np.nan
        est.GetInputPort("measurement").FixValue(ctx, z)
        est.GetInputPort("wrench").FixValue(ctx, u)
        if impulse is not None:
            est.GetInputPort("impulse").FixValue(ctx, impulse(t))
        sim.AdvanceTo(t + 1e-9)  # the update at t with this measurement
        out["t"].append(t), out["x"].append(x)
        out["e"].append(est.GetOutputPort("payload_estimate").Eval(ctx).copy())
        out["s"].append(est.GetOutputPort("estimate_std").Eval(ctx).copy())
        out["d"].append(est.GetOutputPort("disturbance_estimate").Eval(ctx).copy())
    return tuple(np.array(out[k]) for k in ("t", "x", "e", "s", "d"))


def _qmul(p, q):
    w0, x0, y0, z0 = p
    w1, x1, y1, z1 = q
    return np.array([w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1, w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
                     w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1, w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1])


def test_converges_from_a_wrong_initial_state_without_noise():
    x0, _ = _circle(0.0)
    wrong = np.zeros(ESTIMATE_SIZE)
    wrong[:13] = x0
    wrong[0:3] += [0.2, -0.1, 0.05]
    wrong[3:7] = _qmul(x0[3:7], [np.cos(0.15), np.sin(0.15), 0.0, 0.0])
    wrong[7:10] += [0.3, 0.2, -0.1]
    wrong[10:13] += [0.2, 0.0, -0.3]
    t, x, e, s, d = _run(_circle, 3.0, initial_estimate=wrong)
    late = t >= 2.0
    assert np.abs(e[late, 0:3] - x[late, 0:3]).max() < 1e-4
    assert np.abs(e[late, 7:10] - x[late, 7:10]).max() < 1e-3
    att = 2 * np.linalg.norm(quat_error_vector(e[late, 3:7], x[late, 3:7], exact=True), axis=1)
    assert att.max() < 1e-4
    assert np.abs(d[late, 0:3]).max() < 0.01  # no push: the disturbance estimate settles near 0


def test_disturbance_estimate_converges_to_a_constant_push():
    t, x, e, s, d = _run(_pushed_hover, 4.0)
    at3 = np.searchsorted(t, 3.0)
    np.testing.assert_allclose(d[at3, 0:3], PUSH, atol=0.1 * np.linalg.norm(PUSH))  # within 10 % by 3 s
    np.testing.assert_allclose(d[-1, 0:3], PUSH, atol=0.02 * np.linalg.norm(PUSH))
    assert np.abs(d[-1, 3:6]).max() < 1e-3


JERK_T, JERK = 1.0 + 0.3 / RATE, np.array([0.01, -0.02, 0.05, 0.0, 0.0, -2e-4])  # N s, N m s


def _jerked_hover(t):
    """A hover that takes the impulse JERK at JERK_T (a cable jerk), between two updates; its
    angular part about the body z axis, a principal one (diagonal inertia): Ω stays constant."""
    after = float(t >= JERK_T)
    dv = JERK[:3] / M * after
    wz = JERK[5] / SYS.payload_inertia[2, 2] * after
    h = 0.5 * wz * (t - JERK_T)
    x = np.concatenate([[0, 0, 1.0] + dv * (t - JERK_T), [np.cos(h), 0, 0, np.sin(h)], dv, [0, 0, wz]])
    return x, np.array([0.0, 0.0, M * G, 0.0, 0.0, 0.0])


def test_an_impulse_on_the_impulse_input_is_not_taken_for_a_disturbance():
    """The plant's cable jerks reach the external estimator as an impulse (cable_impulse), not in
    the sampled wrench: spread over its update interval it leaves the disturbance estimate near
    zero (the only error, the jerk's place inside the interval: |J|/m dt/2 = 0.11 mm of position);
    without it the filter books the velocity step as a force."""
    jerk = lambda t: JERK * (t >= JERK_T)
    t, x, e, s, d = _run(_jerked_hover, 1.5, impulse=jerk)
    *_, d0 = _run(_jerked_hover, 1.5)
    # Without the impulse the force estimate takes up about the impulse per second (0.052 N along
    # z, 1.4e-4 N m); with it, a fiftieth of that at most (measured 2.5e-6 N, 1.4e-9 N m).
    assert np.abs(d0[:, 2]).max() > 0.5 * JERK[2] and np.abs(d0[:, 5]).max() > 0.5 * abs(JERK[5])
    assert np.abs(d[:, :3]).max() < 0.02 * JERK[2] and np.abs(d[:, 3:]).max() < 0.02 * abs(JERK[5])
    np.testing.assert_allclose(e[-1, 7:10], JERK[:3] / M, atol=2e-3)


def test_noisy_hover_error_is_inside_its_3_sigma():
    std = np.array([0.01, 0.01, 0.02, 0.02])  # the sensor-noise scenario's
    hover = lambda t: (np.concatenate([[0, 0, 1.0, 1, 0, 0, 0], np.zeros(6)]), np.array([0, 0, M * G, 0, 0, 0]))
    t, x, e, s, d = _run(hover, 6.0, noise=std, seed=1)
    m = t >= 0.5
    err_p = np.abs(e[m, 0:3] - x[m, 0:3])
    err_v = np.abs(e[m, 7:10] - x[m, 7:10])
    assert np.mean(err_p <= 3 * s[m, 0:3]) >= 0.97
    assert np.mean(err_v <= 3 * s[m, 6:9]) >= 0.97
    assert np.sqrt(np.mean(err_p**2)) < std[0]  # the filter does better than one measurement


def test_pose_only_recovers_velocities():
    # Noise-free: from rest (the first update's v = Ω = 0) to the circle's rates.
    t, x, e, s, d = _run(_circle, 3.0, pose=True)
    m = t >= 1.0
    assert np.abs(e[m, 7:10] - x[m, 7:10]).max() < 2e-3 * (R_CIRCLE * W_CIRCLE)
    assert np.abs(e[m, 10:13] - x[m, 10:13]).max() < 2e-3 * OMEGA_Z
    # Noisy (the mocap-noise scenario's 2 mm, 0.005 rad): the rates' errors inside their reported 3σ.
    t, x, e, s, d = _run(_circle, 4.0, noise=np.array([0.002, 0.005, 0.0, 0.0]), pose=True, seed=2)
    m = t >= 1.0
    assert np.mean(np.abs(e[m, 7:10] - x[m, 7:10]) <= 3 * s[m, 6:9]) >= 0.97
    assert np.mean(np.abs(e[m, 10:13] - x[m, 10:13]) <= 3 * s[m, 9:12]) >= 0.97


def test_first_update_initialises_from_the_measurement():
    x0, u = _circle(0.0)
    est = PayloadEstimator(SYS, SC.estimator, dataclasses.replace(SC.noise, measurement="pose"), period=1 / RATE)
    ctx = est.CreateDefaultContext()
    est.GetInputPort("measurement").FixValue(ctx, x0)
    est.GetInputPort("wrench").FixValue(ctx, u)
    e = est.GetOutputPort("payload_estimate").Eval(ctx)
    np.testing.assert_array_equal(e[:7], x0[:7])
    np.testing.assert_array_equal(e[7:], 0.0)  # pose only: the rates start at rest
    with pytest.raises(ValueError, match="initial_estimate"):
        PayloadEstimator(SYS, SC.estimator, SC.noise, period=1 / RATE, initial_estimate=np.zeros(13))


def _lagged_steps(lag, duration):
    """A payload at rest whose horizontal force is ``lag``'s response (exact, zero-order hold at
    RATE) to commanded steps at 0 s and 0.6 s; truth(t) -> (state, the command)."""
    n = int(round(duration * RATE)) + 1
    t = np.arange(n) / RATE
    u = np.zeros((n, 2))
    u[:] = [0.3, -0.2]  # from the first update on: the lag starts at rest, not at the command
    u[t >= 0.6] = [-0.1, 0.25]
    pv, _ = lag.roll(np.zeros((2, 2)), lag.steady(np.zeros(2)), u[:-1], 1.0 / RATE)

    def truth(tk):
        k = int(round(tk * RATE))
        x = np.concatenate([[pv[k, 0, 0], pv[k, 1, 0], 0.0], [1.0, 0.0, 0.0, 0.0], [pv[k, 0, 1], pv[k, 1, 1], 0.0],
                            np.zeros(3)])
        return x, np.array([u[k, 0], u[k, 1], M * G, 0.0, 0.0, 0.0])
    return truth


def test_input_lag_models_the_cable_layer_between_command_and_force():
    """Fed the command, with the cable-lag model the filter sees no disturbance where the force is
    the lag's; without it the lag's shortfall shows up as one (the comm-loss case before)."""
    e = SC.estimator
    lag = CableLag(e.input_lag_wn, e.input_lag_zeta, M, e.input_lag_tau)
    truth = _lagged_steps(lag, 1.5)
    step = np.linalg.norm([0.3, -0.2])
    d_lag = _run(truth, 1.5, input_lag=lag)[4]
    d_raw = _run(truth, 1.5)[4]
    # exact model: only the trapezoid over a 1/256 s step is left, far below 1 % of the step
    assert np.abs(d_lag[:, 0:3]).max() < 0.01 * step
    assert np.abs(d_raw[:, 0:2]).max() > 0.1 * step  # the test can tell the two apart
