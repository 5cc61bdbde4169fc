"""The optimised paths of the NMPC against their straightforward references (docs/speed.md).

The compiled model kernels (nmpc/kernels.py) against the batched numpy of PayloadModel
(``compiled=False``), values and Jacobians, on random stages of every team size and with
obstacles; the batched plan sampling against the per-time one; the in-place CSC refill
against a fresh matrix. The numpy Jacobians themselves are checked against finite
differences in tests/test_nmpc.py; here one finite-difference check of the compiled Jacobian
guards against a bug shared by both forms.
"""
import numpy as np
import pytest

from drake_etnmpc.config.loading import load_scenario
from drake_etnmpc.nmpc.kernels import rot_step, stage_rows
from drake_etnmpc.nmpc.model import PayloadModel
from drake_etnmpc.nmpc.plan import Plan
from drake_etnmpc.nmpc.transcription import CscPattern


SCENARIOS = ["paper-circle", "obstacle", "triangle-3", "hexagon-6"]


def _models(name):
    sc = load_scenario(name)
    return (PayloadModel(sc.system, sc.nmpc, sc.obstacles),
            PayloadModel(sc.system, sc.nmpc, sc.obstacles, compiled=False))


def _stage_inputs(model, rng, K=6):
    p = rng.normal(size=(K, 3))
    q = rng.normal(size=(K, 4))  # not unit: the functions are homogeneous in q
    U = rng.normal(size=(K, model.nu))
    U[:, 2] += 3.0
    return p, q, U


@pytest.mark.parametrize("name", SCENARIOS)
def test_compiled_stage_rows_match_numpy(name):
    mc, mn = _models(name)
    assert mc.compiled and not mn.compiled
    rng = np.random.default_rng(7)
    for _ in range(3):
        p, q, U = _stage_inputs(mc, rng)
        g_c, J_c = mc.stage(p, q, U)
        g_n, J_n = mn.stage(p, q, U)
        assert g_c.shape == g_n.shape == (p.shape[0], mc.n_stage)
        assert J_c.shape == J_n.shape == (p.shape[0], mc.n_stage, 7 + mc.nu)
        np.testing.assert_allclose(g_c, g_n, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(J_c, J_n, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(mc.stage(p, q, U, jac=False), g_n, rtol=1e-13, atol=1e-13)


def test_obstacle_rows_are_compared():
    mc, _ = _models("obstacle")
    assert mc.n_obs > 0 and mc.n_stage == mc.n + mc.n_pairs + mc.n * mc.n_obs


@pytest.mark.parametrize("name", ["paper-circle", "triangle-3"])
def test_compiled_rot_step_matches_numpy(name):
    mc, mn = _models(name)
    rng = np.random.default_rng(3)
    S = rng.normal(size=(9, 7))
    M = rng.normal(size=(9, 3))
    Sn_c, G_c = mc.rot_step(S, M)
    Sn_n, G_n = mn.rot_step(S, M)
    np.testing.assert_allclose(Sn_c, Sn_n, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(G_c, G_n, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(mc.rot_step(S, M, jac=False), Sn_n, rtol=1e-14, atol=1e-14)


def test_compiled_jacobians_against_finite_differences():
    mc, _ = _models("obstacle")
    rng = np.random.default_rng(11)
    p, q, U = _stage_inputs(mc, rng, K=2)
    _, J = mc.stage(p, q, U)
    Z = np.concatenate([p, q, U], axis=1)
    e = 1e-6
    for j in range(Z.shape[1]):
        Zp, Zm = Z.copy(), Z.copy()
        Zp[:, j] += e
        Zm[:, j] -= e
        fd = (mc.stage(Zp[:, :3], Zp[:, 3:7], Zp[:, 7:], jac=False)
              - mc.stage(Zm[:, :3], Zm[:, 3:7], Zm[:, 7:], jac=False)) / (2 * e)
        np.testing.assert_allclose(J[:, :, j], fd, rtol=1e-6, atol=1e-6)
    S = rng.normal(size=(2, 7))
    M = rng.normal(size=(2, 3))
    _, G = mc.rot_step(S, M)
    SM = np.concatenate([S, M], axis=1)
    for j in range(10):
        Sp, Sm = SM.copy(), SM.copy()
        Sp[:, j] += e
        Sm[:, j] -= e
        fd = (mc.rot_step(Sp[:, :7], Sp[:, 7:], jac=False) - mc.rot_step(Sm[:, :7], Sm[:, 7:], jac=False)) / (2 * e)
        np.testing.assert_allclose(G[:, :, j], fd, rtol=1e-6, atol=1e-6)


def test_kernels_are_compiled_by_the_policy():
    for fn in (rot_step, stage_rows):
        assert fn.targetoptions["nopython"] is True
        assert fn.stats.cache_path is not None


def test_batched_plan_sampling_matches_per_time():
    rng = np.random.default_rng(0)
    plan = Plan(t0=0.3, dt=0.1, states=rng.normal(size=(21, 13)), inputs=rng.normal(size=(20, 12)), horizon=20,
                cost=0.0, success=True, status="", iterations=1, solve_time_s=0.0, solver="osqp")
    for t in (0.3, 0.4, 0.35, 0.3 + 1e-12, 1.7, 2.3, 0.0):
        ts = t + np.arange(15) * 0.1
        assert np.array_equal(plan.states_at(ts), np.array([plan.state_at(x) for x in ts]))
        assert np.array_equal(plan.inputs_at(ts), np.array([plan.input_at(x) for x in ts]))


def test_csc_refill_matches_a_fresh_matrix():
    rng = np.random.default_rng(1)
    rows = rng.integers(0, 30, size=200)
    cols = rng.integers(0, 40, size=200)
    pat = CscPattern(rows, cols, 30, 40)
    for _ in range(3):
        vals = rng.normal(size=200)
        A = pat.refill(vals)
        B = pat.matrix(vals)
        assert np.array_equal(A.toarray(), B.toarray())
        z = rng.normal(size=40)
        assert np.array_equal(A @ z, B @ z)


def test_plant_witness_margin_compiled_matches_numpy():
    """The plant's one witness (cable_mode_change): the compiled margin against the numpy form,
    and its zero crossings are the per-cable ones (slack: |d| - l from below 0, taut: from
    above -slack_tolerance)."""
    from drake_etnmpc.plant import kernel

    rng = np.random.default_rng(5)
    tol = 1e-5
    for _ in range(50):
        n = int(rng.integers(3, 9))
        err = rng.normal(scale=1e-4, size=n)
        flags = np.concatenate([rng.integers(0, 2, size=n).astype(float), [3.0, 7.0]])  # + the two counters
        want = float(np.min(np.where(flags[:n] > 0.5, err + tol, -err)))
        assert kernel.mode_margin(err, flags, tol) == want
    assert kernel.mode_margin.targetoptions["nopython"] is True
    # A slack cable reaching its length and a taut one shortening past the tolerance both bring
    # the margin to zero from above.
    assert kernel.mode_margin(np.array([-1e-6, 0.0]), np.array([0.0, 1.0, 0.0, 0.0]), tol) == 1e-6
    assert kernel.mode_margin(np.array([0.0, -1e-5]), np.array([0.0, 1.0, 0.0, 0.0]), tol) == 0.0
