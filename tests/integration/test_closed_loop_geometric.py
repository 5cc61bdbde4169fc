"""The first closed loop: geometric payload controller + allocator + cable controllers + cable plant."""
import dataclasses

import numpy as np
import pytest

from drake_etnmpc import build_diagram, load_scenario, make_simulator, simulate
from drake_etnmpc.config.params import DisturbanceParams
from drake_etnmpc.control.reference import make_reference
from drake_etnmpc.diagram import diagram_loggers, initial_state


def check_physical(s):
    assert s["finite"] and s["completed"]
    assert s["min_cable_tension_n"] > 0.0, "a cable went slack"
    assert s["slack_events"] == 0
    assert s["cable_slack_events_exact"] == 0 and s["cable_jerks"] == 0  # not even between log samples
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


def static_equilibrium(sc, force):
    """The closed loop's rest state under a constant force on the payload, solved from the
    equilibrium equations alone (no simulation): every body at rest, each quadrotor's thrust
    equal to its control force ``u_i`` (its attitude loop has settled), ``u_i − m g e3 + T_i ξ_i
    = 0`` for each quadrotor, ``Σ −T_i ξ_i − m_L g e3 + force = 0`` and ``Σ (R_L r_i) × (−T_i ξ_i)
    = 0`` for the payload, ``|a_i − x_i| = l_i``; with the payload controller's wrench, the
    allocator's cable commands and the cable controllers' ``u_i`` evaluated at that state.

    Returns ``(payload position − reference, payload rotation vector, tensions, commanded
    wrench)``.
    """
    from scipy.optimize import least_squares

    from drake_etnmpc.control.allocation import TensionAllocator
    from drake_etnmpc.control.cable_controller import QuadrotorCableController
    from drake_etnmpc.control.payload_controller import GeometricPayloadController
    from drake_etnmpc.core.rotations import quat_from_axis_angle, quat_to_rot

    sysp = sc.system
    n, e3 = sysp.n_quads, np.array([0.0, 0.0, 1.0])
    r, lengths = np.asarray(sysp.attachments), np.asarray(sysp.cable_lengths)
    payload_ctrl = GeometricPayloadController(sc.system, sc.controller, sc.reference)
    alloc = TensionAllocator(sysp, sc.nmpc)
    ctx = alloc.CreateDefaultContext()
    quads = [QuadrotorCableController(sysp, sc.controller, i, compiled=False) for i in range(n)]
    t, x0 = 5.0, initial_state(sc)

    def unpack(z):
        return z[:3], z[3:6], z[6:6 + 3 * n].reshape(n, 3), z[6 + 3 * n:]

    def residual(z):
        xL, th, xq, T = unpack(z)
        qL = quat_from_axis_angle(th)
        ps = np.concatenate([xL, qL, np.zeros(6)])
        a = xL + r @ quat_to_rot(qL).T
        d = a - xq
        dist = np.linalg.norm(d, axis=1)
        xi = d / dist[:, None]
        alloc.GetInputPort("wrench").FixValue(ctx, payload_ctrl.wrench(t, ps))
        alloc.GetInputPort("payload_state").FixValue(ctx, ps)
        qs = [np.concatenate([xq[i], [1.0, 0.0, 0.0, 0.0], np.zeros(6)]) for i in range(n)]
        for i in range(n):
            alloc.GetInputPort(f"quad_{i}_state").FixValue(ctx, qs[i])
        rows = []
        for i in range(n):
            _, info = quads[i].control(alloc.GetOutputPort(f"cable_{i}_command").Eval(ctx), qs[i], ps)
            rows.append(info["u"] - sysp.quad_mass * sysp.gravity * e3 + T[i] * xi[i])
        on_payload = -T[:, None] * xi
        rows.append(on_payload.sum(0) - sysp.payload_mass * sysp.gravity * e3 + force)
        rows.append(np.cross(a - xL, on_payload).sum(0))
        rows.append(dist - lengths)
        return np.concatenate([np.ravel(v) for v in rows])

    z0 = np.concatenate([x0[:3], np.zeros(3), x0[13:].reshape(n, 13)[:, :3].ravel(), sysp.hover_tensions()])
    sol = least_squares(residual, z0, xtol=1e-14, ftol=1e-14, gtol=1e-14)
    assert np.abs(sol.fun).max() < 1e-10, sol.fun
    xL, th, _, T = unpack(sol.x)
    wrench = payload_ctrl.wrench(t, np.concatenate([xL, quat_from_axis_angle(th), np.zeros(6)]))
    return xL - x0[:3], th, T, wrench


def test_lateral_disturbance_settles_at_the_static_equilibrium():
    force = np.array([0.5, 0.0, 0.0])
    sc = load_scenario("hover")
    sc = sc.replace(disturbance=DisturbanceParams(force=tuple(force), t_start=1.0))
    res = simulate(sc, "geometric", 10.0)
    s = res.summary
    check_physical(s)
    tr = res.trajectory
    e = tr["payload_state"][:, :3] - tr["payload_reference"][:, :3]
    late = tr["t"] > 8.5
    assert np.all(np.abs(e[late] - e[late].mean(0)) < 1e-3), "not settled"
    offset, tilt, tensions, wrench = static_equilibrium(sc, force)
    # The PD law alone would settle at F / (kp m_L) = 0.359 m. The rest state is nearer: the
    # quadrotors feed the payload's commanded acceleration F/m_L − g e3 forward (DESIGN.md 3.4's
    # a_i,c), and with the payload held still by the push that share of their thrust reaches it
    # through the cables: at rest they apply 0.50 N sideways (the push) for 0.38 N commanded.
    # Measured over 8.5-10 s: the mean offset agrees with the equilibrium equations (0.2762 m)
    # to 1e-5 m (what is left of the transient swings by 0.3 mm about it), the tensions to 2e-5 N.
    assert e[late].mean(0) == pytest.approx(offset, abs=2e-4)
    assert tr["cable_tension"][late].mean(0) == pytest.approx(tensions, abs=5e-4)
    assert -wrench[0] < 0.8 * force[0]  # the commanded force is well short of the push it balances
    assert offset[0] < 0.8 * force[0] / (sc.controller.kp * sc.system.payload_mass)


def test_hover_with_a_yawed_reference_stays_at_the_fixed_point():
    """``hover`` with ``[reference] yaw = 0.7``: the initial state (payload turned 0.7 rad about z,
    each quadrotor above its turned attachment point, all at rest) is the closed loop's fixed
    point: zero position and attitude error give the wrench (0, 0, m_L g, 0, 0, 0), the allocator
    the hover tensions m_L g / 4 along the vertical cables, the cable controllers hover thrust.
    A controller that read the yaw wrongly (an unturned reference or attachment) would push or
    twist the payload away from it.

    Measured over 1 s: the payload moves 7e-18 m and turns 4e-17 rad, the quadrotors do not
    move, the tensions equal m_L g / 4 to 5e-15 N: only rounding, ~1e-16 N of force imbalance
    on 0.232 kg for 1 s is ~1e-15 m. The bounds (1e-12 m, 1e-12 rad, 1e-12 N) allow 1000x that.
    """
    from drake_etnmpc.core.rotations import quat_error_vector

    base = load_scenario("hover")
    sc = base.replace(reference=dataclasses.replace(base.reference, yaw=0.7))
    x0 = initial_state(sc)
    res = simulate(sc, "geometric", 1.0)
    s, tr = res.summary, res.trajectory
    assert s["completed"] and s["finite"] and s["slack_events"] == 0
    assert tr["t"][-1] == pytest.approx(1.0)
    x = tr["payload_state"]
    assert np.abs(x[:, :3] - x0[:3]).max() <= 1e-12
    assert (2.0 * np.linalg.norm(quat_error_vector(x[:, 3:7], x0[3:7], exact=True), axis=1)).max() <= 1e-12
    assert np.abs(x[:, 7:]).max() <= 1e-12
    quads0 = x0[13:].reshape(-1, 13)[:, :3]
    assert np.abs(tr["quad_state"][..., :3] - quads0).max() <= 1e-12
    mLg = sc.system.payload_mass * sc.system.gravity
    np.testing.assert_allclose(tr["cable_tension"], mLg / 4, atol=1e-12)
    np.testing.assert_allclose(tr["wrench"], np.broadcast_to([0.0, 0.0, mLg, 0.0, 0.0, 0.0], tr["wrench"].shape),
                               atol=1e-12)


def test_team_closed_loop_smoke():
    """Geometric controller + allocator + cable controllers on the team plant (CableSuspendedPayloadPlant)."""
    sc = load_scenario("paper-circle")
    diagram = build_diagram(sc, "geometric")
    sim = make_simulator(diagram, sc)
    sim.AdvanceTo(6.0)
    logs = diagram_loggers(diagram)
    ps = logs["payload_state"].FindLog(sim.get_context())
    T, X = ps.sample_times(), ps.data().T
    err = np.linalg.norm(X[:, :3] - make_reference(sc.reference).evaluate_many(T).position, axis=1)
    tensions = logs["cable_tensions"].FindLog(sim.get_context()).data()
    # Starts at rest on a moving reference (0.42 m/s): a transient, then millimetres.
    assert err.max() < 0.2
    assert np.sqrt(np.mean(err[T > 4.0] ** 2)) < 0.01
    assert tensions.min() > sc.nmpc.tension_min and tensions.max() < sc.nmpc.tension_max
