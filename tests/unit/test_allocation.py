"""Tests of drake_etnmpc.control.allocation: the grasp matrix, the TensionAllocator system and the
CableCommandHold (the cable commands sampled and held at a lower rate)."""
from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from drake_etnmpc.control.allocation import (
    ACCEL_SLICE,
    CABLE_COMMAND_SIZE,
    MU_SLICE,
    OMEGA_DES_SLICE,
    OMEGA_DOT_DES_SLICE,
    XI_DES_SLICE,
    CableCommandHold,
    TensionAllocator,
    allocation_matrices,
)
from drake_etnmpc.plant.payload_plant import PayloadWrenchPlant
from drake_etnmpc.core.rotations import exp_so3, quat_from_axis_angle, quat_to_rot, rot_to_quat
from drake_etnmpc.config.loading import load_scenario
from drake_etnmpc.diagram import initial_state

SCENARIOS = ["triangle-3", "paper-circle", "hexagon-6"]


@pytest.fixture(scope="module", params=SCENARIOS)
def scenario(request):
    return load_scenario(request.param)


@pytest.fixture(scope="module")
def allocator(scenario):
    return TensionAllocator(scenario.system, scenario.nmpc)


def random_payload_state(rng, scale=1.0):
    q = quat_from_axis_angle(rng.normal(size=3) * 0.6 * scale)
    return np.concatenate([rng.normal(size=3), q, rng.normal(size=3) * scale, rng.normal(size=3) * scale])


def quads_on_cables(system, payload_state, xi):
    """Quadrotor states at ``a_i − l_i ξ_i`` (level, at rest)."""
    R = quat_to_rot(payload_state[3:7])
    a = payload_state[:3] + system.attachments @ R.T
    out = np.zeros((system.n_quads, 13))
    out[:, :3] = a - system.cable_lengths[:, None] * xi
    out[:, 3] = 1.0
    return out


def make_context(allocator, system, payload_state, wrench, lam=None, quads=None):
    ctx = allocator.CreateDefaultContext()
    allocator.GetInputPort("payload_state").FixValue(ctx, payload_state)
    allocator.GetInputPort("wrench").FixValue(ctx, wrench)
    if lam is not None:
        allocator.GetInputPort("lambda").FixValue(ctx, lam)
    if quads is None:
        quads = quads_on_cables(system, payload_state, np.tile([0.0, 0.0, -1.0], (system.n_quads, 1)))
    for i in range(system.n_quads):
        allocator.GetInputPort(f"quad_{i}_state").FixValue(ctx, quads[i])
    return ctx


def desired_forces(allocator, ctx, n):
    return allocator.GetOutputPort("cable_forces_desired").Eval(ctx).reshape(n, 3)


def commands(allocator, ctx, n):
    return np.stack([allocator.GetOutputPort(f"cable_{i}_command").Eval(ctx) for i in range(n)])


def net_wrench(system, R, mu):
    """Σ μ_i (world) and Σ r_i × R_Lᵀ μ_i (body)."""
    mb = mu @ R
    return mu.sum(axis=0), np.cross(system.attachments, mb).sum(axis=0)


# --------------------------------------------------------------------------- matrices


@pytest.mark.parametrize("name", SCENARIOS)
def test_allocation_matrices_are_a_pseudo_inverse_and_null_space(name):
    r = load_scenario(name).system.attachments
    mats = allocation_matrices(r)
    n = r.shape[0]
    np.testing.assert_allclose(mats.P @ mats.P_pinv, np.eye(6), atol=1e-12)
    np.testing.assert_allclose(mats.P @ mats.null, 0.0, atol=1e-12)
    np.testing.assert_allclose(mats.null.T @ mats.null, np.eye(3 * n - 6), atol=1e-12)
    assert mats.n_lambda == 3 * n - 6


def test_collinear_attachments_are_refused():
    with pytest.raises(ValueError, match="collinear"):
        allocation_matrices(np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]]))


# --------------------------------------------------------------------------- ports


def test_ports(scenario, allocator):
    n = scenario.n_quads
    names = [allocator.get_input_port(k).get_name() for k in range(allocator.num_input_ports())]
    assert names == ["wrench", "lambda", "payload_state"] + [f"quad_{i}_state" for i in range(n)]
    sizes = [allocator.get_input_port(k).size() for k in range(allocator.num_input_ports())]
    assert sizes == [6, 3 * n - 6, 13] + [13] * n
    outs = [allocator.get_output_port(k).get_name() for k in range(allocator.num_output_ports())]
    assert outs == [f"cable_{i}_command" for i in range(n)] + ["cable_forces_desired"]
    assert [allocator.get_output_port(k).size() for k in range(n)] == [CABLE_COMMAND_SIZE] * n
    assert allocator.GetOutputPort("cable_forces_desired").size() == 3 * n
    ctx = allocator.CreateDefaultContext()
    assert ctx.num_total_states() == 0
    # Direct feedthrough from the wrench and payload state to every output.
    assert allocator.HasDirectFeedthrough(0, 0) and allocator.HasDirectFeedthrough(2, n)


# --------------------------------------------------------------------------- the wrench


def test_desired_forces_reproduce_the_wrench(scenario, allocator):
    sys = scenario.system
    n = sys.n_quads
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = random_payload_state(rng)
        wrench = np.concatenate([rng.normal(size=3) * 3.0, rng.normal(size=3) * 0.5])
        lam = rng.normal(size=3 * n - 6)
        ctx = make_context(allocator, sys, x, wrench, lam)
        mu = desired_forces(allocator, ctx, n)
        F, M = net_wrench(sys, quat_to_rot(x[3:7]), mu)
        np.testing.assert_allclose(F, wrench[:3], atol=1e-9)
        np.testing.assert_allclose(M, wrench[3:], atol=1e-9)


def test_null_space_forces_have_zero_net_wrench(scenario, allocator):
    sys = scenario.system
    n = sys.n_quads
    rng = np.random.default_rng(4)
    x = random_payload_state(rng)
    R = quat_to_rot(x[3:7])
    for k in range(3 * n - 6):
        lam = np.zeros(3 * n - 6)
        lam[k] = 1.0
        mu = desired_forces(allocator, make_context(allocator, sys, x, np.zeros(6), lam), n)
        F, M = net_wrench(sys, R, mu)
        np.testing.assert_allclose(F, 0.0, atol=1e-12)
        np.testing.assert_allclose(M, 0.0, atol=1e-12)
        # An orthonormal basis direction: the internal forces have unit norm together.
        assert np.linalg.norm(mu) == pytest.approx(1.0, rel=1e-12)


def test_hover_gives_the_hover_tensions(scenario, allocator):
    sys = scenario.system
    x = initial_state(scenario)[:13]
    ctx = make_context(allocator, sys, x, np.r_[0.0, 0.0, sys.payload_mass * sys.gravity, 0.0, 0.0, 0.0])
    mu = desired_forces(allocator, ctx, sys.n_quads)
    np.testing.assert_allclose(mu[:, 2], sys.hover_tensions(), rtol=1e-9)
    np.testing.assert_allclose(mu[:, :2], 0.0, atol=1e-12)
    cmd = commands(allocator, ctx, sys.n_quads)
    np.testing.assert_allclose(cmd[:, XI_DES_SLICE], np.tile([0.0, 0.0, -1.0], (sys.n_quads, 1)), atol=1e-12)
    np.testing.assert_allclose(cmd[:, OMEGA_DES_SLICE], 0.0, atol=1e-12)
    np.testing.assert_allclose(cmd[:, OMEGA_DOT_DES_SLICE], 0.0, atol=1e-12)
    np.testing.assert_allclose(cmd[:, ACCEL_SLICE], np.tile([0.0, 0.0, sys.gravity], (sys.n_quads, 1)), atol=1e-12)


# --------------------------------------------------------------------------- default λ


def violating_feasible_wrenches(system, nmpc, count, seed):
    """Body wrenches produced by forces inside the tension bounds whose minimum-norm forces are not."""
    mats = allocation_matrices(system.attachments)
    n = system.n_quads
    rng = np.random.default_rng(seed)
    lo, hi = nmpc.tension_min, nmpc.tension_max
    out = []
    while len(out) < count:
        dirs = rng.normal(size=(n, 3)) * 0.4 + [0.0, 0.0, 1.0]
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        m = dirs * rng.uniform(lo + 0.05, hi - 0.1, size=(n, 1))
        w = mats.P @ m.ravel()
        t0 = np.linalg.norm((mats.P_pinv @ w).reshape(n, 3), axis=1)
        if np.any(t0 < lo) or np.any(t0 > hi):
            out.append(w)
    return out


def test_default_lambda_is_zero_when_minimum_norm_is_inside_the_bounds(scenario):
    sys = scenario.system
    alloc = TensionAllocator(sys, scenario.nmpc)
    rng = np.random.default_rng(5)
    x = random_payload_state(rng, scale=0.3)
    wrench = np.r_[0.3, -0.2, sys.payload_mass * sys.gravity, 0.01, -0.02, 0.0]
    ctx_default = make_context(alloc, sys, x, wrench)
    ctx_zero = make_context(alloc, sys, x, wrench, np.zeros(3 * sys.n_quads - 6))
    np.testing.assert_array_equal(desired_forces(alloc, ctx_default, sys.n_quads),
                                  desired_forces(alloc, ctx_zero, sys.n_quads))
    assert alloc.stats["qp_solves"] == 0


def test_default_lambda_keeps_tensions_inside_the_bounds_when_feasible(scenario):
    sys, nmpc = scenario.system, scenario.nmpc
    alloc = TensionAllocator(sys, nmpc)
    n = sys.n_quads
    rng = np.random.default_rng(6)
    for wb in violating_feasible_wrenches(sys, nmpc, 8, seed=7):
        x = random_payload_state(rng, scale=0.5)
        R = quat_to_rot(x[3:7])
        wrench = np.concatenate([R @ wb[:3], wb[3:]])
        ctx = make_context(alloc, sys, x, wrench)
        mu = desired_forces(alloc, ctx, n)
        t = np.linalg.norm(mu, axis=1)
        assert np.all(t >= nmpc.tension_min - 1e-6) and np.all(t <= nmpc.tension_max + 1e-6), t
        F, M = net_wrench(sys, R, mu)
        np.testing.assert_allclose(F, wrench[:3], atol=1e-9)
        np.testing.assert_allclose(M, wrench[3:], atol=1e-9)
    assert alloc.stats["qp_solves"] == 8 and alloc.stats["qp_infeasible"] == 0


def test_default_lambda_falls_back_to_minimum_norm_when_infeasible():
    sc = load_scenario("paper-circle")
    sys = sc.system
    alloc = TensionAllocator(sys, sc.nmpc)
    x = initial_state(sc)[:13]
    # Ten times the payload's weight: no distribution stays below tension_max.
    wrench = np.r_[0.0, 0.0, 10 * sys.payload_mass * sys.gravity, 0.0, 0.0, 0.0]
    mu = desired_forces(alloc, make_context(alloc, sys, x, wrench), sys.n_quads)
    np.testing.assert_allclose(mu[:, 2], 10 * sys.hover_tensions(), rtol=1e-9)
    assert alloc.stats["qp_infeasible"] == 1


# --------------------------------------------------------------------------- projection and rates


def test_projection_onto_the_actual_cable(scenario, allocator):
    sys = scenario.system
    n = sys.n_quads
    rng = np.random.default_rng(8)
    x = random_payload_state(rng, scale=0.3)
    wrench = np.r_[rng.normal(size=2) * 0.3, sys.payload_mass * sys.gravity, rng.normal(size=3) * 0.05]
    # Quadrotors exactly on the desired cables: the projection changes nothing.
    mu_des = desired_forces(allocator, make_context(allocator, sys, x, wrench), n)
    xi_des = -mu_des / np.linalg.norm(mu_des, axis=1, keepdims=True)
    ctx = make_context(allocator, sys, x, wrench, quads=quads_on_cables(sys, x, xi_des))
    cmd = commands(allocator, ctx, n)
    np.testing.assert_allclose(cmd[:, MU_SLICE], mu_des, atol=1e-12)
    np.testing.assert_allclose(cmd[:, XI_DES_SLICE], xi_des, atol=1e-12)
    # Quadrotors elsewhere: μ_i = ξ_i ξ_iᵀ μ_i,des along the actual cable.
    xi = rng.normal(size=(n, 3)) * 0.3 + [0.0, 0.0, -1.0]
    xi /= np.linalg.norm(xi, axis=1, keepdims=True)
    ctx = make_context(allocator, sys, x, wrench, quads=quads_on_cables(sys, x, xi))
    cmd = commands(allocator, ctx, n)
    expected = xi * np.einsum("ij,ij->i", xi, mu_des)[:, None]
    np.testing.assert_allclose(cmd[:, MU_SLICE], expected, atol=1e-12)
    np.testing.assert_allclose(cmd[:, XI_DES_SLICE], xi_des, atol=1e-12)  # ξ_des does not depend on the quads


def test_desired_cable_rates_match_finite_differences(scenario, allocator):
    """ξ̇_des, ω_des and ω̇_des against central differences along the payload's rotation."""
    sys = scenario.system
    n = sys.n_quads
    rng = np.random.default_rng(9)
    x = random_payload_state(rng)
    wrench = np.concatenate([rng.normal(size=3) + [0, 0, 3.0], rng.normal(size=3) * 0.2])
    lam = rng.normal(size=3 * n - 6) * 0.3
    R = quat_to_rot(x[3:7])
    W = x[10:13]
    J = sys.payload_inertia
    Wd = np.linalg.solve(J, wrench[3:] - np.cross(W, J @ W))

    def at(t):
        # R(t) = R exp(Ω t + ½ Ω̇ t²) and Ω(t) = Ω + Ω̇ t agree with the motion to O(t³), O(t²).
        xt = x.copy()
        xt[3:7] = rot_to_quat(R @ exp_so3(W * t + 0.5 * Wd * t * t))
        xt[10:13] = W + Wd * t
        return commands(allocator, make_context(allocator, sys, xt, wrench, lam), n)

    h = 1e-5
    c0, cp, cm = at(0.0), at(h), at(-h)
    xi_dot_fd = (cp[:, XI_DES_SLICE] - cm[:, XI_DES_SLICE]) / (2 * h)
    om_fd = np.cross(c0[:, XI_DES_SLICE], xi_dot_fd)
    om_dot_fd = (cp[:, OMEGA_DES_SLICE] - cm[:, OMEGA_DES_SLICE]) / (2 * h)
    assert np.abs(om_fd).max() > 0.05  # a real test: the directions do turn
    np.testing.assert_allclose(c0[:, OMEGA_DES_SLICE], om_fd, atol=1e-6)
    # ξ̇_des = ω_des × ξ_des, the form the controller uses.
    np.testing.assert_allclose(np.cross(c0[:, OMEGA_DES_SLICE], c0[:, XI_DES_SLICE]), xi_dot_fd, atol=1e-6)
    np.testing.assert_allclose(c0[:, OMEGA_DOT_DES_SLICE], om_dot_fd, atol=1e-5)


def test_feed_forward_acceleration_is_the_attachment_acceleration(scenario, allocator):
    """a_i,c = ä_i + g e3 for the payload driven by the commanded wrench."""
    sys = scenario.system
    n = sys.n_quads
    rng = np.random.default_rng(10)
    x = random_payload_state(rng)
    wrench = np.concatenate([rng.normal(size=3) + [0, 0, 3.0], rng.normal(size=3) * 0.2])
    cmd = commands(allocator, make_context(allocator, sys, x, wrench), n)
    plant = PayloadWrenchPlant(sys)
    pctx = plant.CreateDefaultContext()
    pctx.SetContinuousState(x)
    plant.GetInputPort("wrench").FixValue(pctx, wrench)
    xdot = plant.EvalTimeDerivatives(pctx).CopyToVector()
    R = quat_to_rot(x[3:7])
    W, Wd = x[10:13], xdot[10:13]
    r = sys.attachments
    a_dd = xdot[7:10] + (np.cross(Wd, r) + np.cross(W, np.cross(W, r))) @ R.T
    np.testing.assert_allclose(cmd[:, ACCEL_SLICE], a_dd + [0.0, 0.0, sys.gravity], atol=1e-10)


def test_zero_desired_force_is_finite():
    sc = load_scenario("paper-circle")
    sys = sc.system
    alloc = TensionAllocator(sys, sc.nmpc)
    x = initial_state(sc)[:13]
    x[10:13] = [0.3, -0.2, 0.1]
    cmd = commands(alloc, make_context(alloc, sys, x, np.zeros(6), np.zeros(3 * sys.n_quads - 6)), sys.n_quads)
    assert np.all(np.isfinite(cmd))
    np.testing.assert_allclose(cmd[:, XI_DES_SLICE], np.tile([0.0, 0.0, -1.0], (sys.n_quads, 1)), atol=1e-12)
    np.testing.assert_allclose(cmd[:, OMEGA_DES_SLICE], 0.0)


def test_compiled_allocation_is_the_python_source(scenario):
    """The allocator runs ``_allocation_core`` compiled; the same source in Python
    gives the same outputs, with λ given and with the default λ (minimum-norm forces inside
    and outside the tension bounds)."""
    from drake_etnmpc.control import allocation

    allocator = TensionAllocator(scenario.system, scenario.nmpc)
    assert allocator._core is allocation._allocation_core_compiled is not allocation._allocation_core
    python = TensionAllocator(scenario.system, scenario.nmpc, compiled=False)
    assert python._core is allocation._allocation_core
    system, n = scenario.system, scenario.n_quads
    rng = np.random.default_rng(11)
    violating = violating_feasible_wrenches(system, scenario.nmpc, 4, seed=5)
    for k in range(24):
        x = random_payload_state(rng)
        xi = rng.normal(size=(n, 3)) * 0.2 + [0.0, 0.0, -1.0]
        quads = quads_on_cables(system, x, xi / np.linalg.norm(xi, axis=1, keepdims=True))
        if k < len(violating):
            R = quat_to_rot(x[3:7])
            wb = violating[k]
            wrench, lam = np.r_[R @ wb[:3], wb[3:]], None
        else:
            wrench = np.r_[rng.normal(size=3) * 0.5 + [0.0, 0.0, 2.3], rng.normal(size=3) * 0.05]
            lam = rng.normal(size=3 * n - 6) * 0.2 if k % 2 else None
        a, b = (make_context(s, system, x, wrench, lam, quads) for s in (allocator, python))
        got = np.r_[commands(allocator, a, n).ravel(), desired_forces(allocator, a, n).ravel()]
        want = np.r_[commands(python, b, n).ravel(), desired_forces(python, b, n).ravel()]
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert allocator.stats["qp_solves"] >= len(violating) and python.stats == allocator.stats


class _Clock(LeafSystem):
    """``cable_{i}_command`` = (t + i) in every entry: shows when a sample was taken."""

    def __init__(self, n):
        super().__init__()
        for i in range(n):
            self.DeclareVectorOutputPort(f"cable_{i}_command", CABLE_COMMAND_SIZE,
                                         lambda c, o, i=i: o.SetFromVector(np.full(o.size(), c.get_time() + i)))



class _Reader(LeafSystem):
    """A 256 Hz discrete system that stores the first entry of its input (like a quad controller)."""

    def __init__(self):
        super().__init__()
        self._u = self.DeclareVectorInputPort("u", CABLE_COMMAND_SIZE)
        self._x = self.DeclareDiscreteState(BasicVector([-1.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / 256.0, 0.0, self._update)
        self.DeclareStateOutputPort("y", self._x)

    def _update(self, context, xd):
        xd.get_mutable_vector(self._x).SetFromVector([self._u.Eval(context)[0]])



def test_hold_ports_and_samples():
    n = 3
    b = DiagramBuilder()
    clock = b.AddSystem(_Clock(n))
    hold = b.AddSystem(CableCommandHold(n, 1.0 / 64.0))
    reader = b.AddSystem(_Reader())
    for i in range(n):
        b.Connect(clock.GetOutputPort(f"cable_{i}_command"), hold.GetInputPort(f"cable_{i}_command"))
    b.Connect(hold.GetOutputPort("cable_0_command"), reader.get_input_port())
    log = LogVectorOutput(reader.get_output_port(), b, 1.0 / 256.0)
    d = b.Build()
    assert [hold.get_input_port(k).get_name() for k in range(n)] == [f"cable_{i}_command" for i in range(n)]
    assert [hold.get_output_port(k).get_name() for k in range(n)] == [f"cable_{i}_command" for i in range(n)]
    assert not any(hold.HasDirectFeedthrough(k, j) for k in range(n) for j in range(n))
    sim = Simulator(d)
    sim.AdvanceTo(0.1)
    ctx = hold.GetMyContextFromRoot(sim.get_context())
    # Initialization latched t = 0, the periodic latch every 1/64 s since.
    for i in range(n):
        np.testing.assert_array_equal(hold.GetOutputPort(f"cable_{i}_command").Eval(ctx),
                                      np.full(CABLE_COMMAND_SIZE, np.floor(0.1 * 64) / 64 + i))
    # The 256 Hz reader at a hold instant already sees that instant's sample (the latch is an
    # unrestricted update, applied before the discrete updates of the same time).
    L = log.FindLog(sim.get_context())
    t, y = L.sample_times(), L.data()[0]
    seen = {round(tk * 256): yk for tk, yk in zip(t, y)}  # reader state after its update at k/256 is logged at (k+1)/256
    for k in range(1, 24):
        sample_time = np.floor((k - 1) / 4) / 64  # update at (k-1)/256 read the hold latched at floor(...)
        assert seen[k] == pytest.approx(sample_time), k
    with pytest.raises(ValueError, match="period"):
        CableCommandHold(n, 0.0)
