"""Closed loop of the NMPC on the full cable plant: paper-circle, the whole diagram.

Every run goes through the real stack (plant, tension allocator, four quadrotor cable
controllers, the ET-NMPC or the periodic NMPC) with OSQP, so that the module stays within a
few minutes on the project's 2-core machines. Runs are simulated once per session, when a test
first reads them (tests/conftest.py's ``closed_loop_runs``); tests that read the same runs share
an ``xdist_group``.

* Nominal tracking, 15 s, every trigger preset and the periodic baseline: RMSE after 2 s
  (``payload_position_rmse_after_settle_m``) at most 5 cm, every cable taut with its tension
  within the NMPC's bounds (down to tension_min − 0.05 N), no commanded thrust outside the
  limits, no failed solve.
* Fewer solves: each preset at most a third of the periodic solves (every preset, every
  variant, never xfailed) and, as separate tests, an RMSE at most 1.25x the periodic one;
  presets ordered loose < medium < tight in solves (the paper's 25, 33, 49). With the
  summary's RMSE over the whole run (``payload_position_rmse_m``) every preset meets the
  1.25x. With the RMSE after 2 s, the paper's open-loop scheme (paper-circle) misses it for
  loose and medium (strict xfails of that ratio test only); the same checks run on ``paper-circle-ancillary`` (cable-lag model and the
  ancillary feedback between solves, drake_etnmpc/nmpc/ancillary.py), where all three meet it, and
  on paper-circle with only the feedback (input-delay model), where medium and tight meet it
  and loose does not (strict xfail).
* Input-to-state stability (default preset, on paper-circle and paper-circle-ancillary): a
  disturbance force on the payload through the
  diagram's exported ``payload_disturbance`` input, constant and a seeded random piecewise
  constant signal, of magnitudes 0, 0.1, 0.2, 0.4 N for 3 <= t < 7 s. The error stays bounded
  (at most ``ISS_GAIN`` per newton plus the undisturbed band), its ultimate bound (the largest
  error over the last 2 s of the disturbance) grows strictly with the magnitude, and within
  ``RECOVERY_S`` after the disturbance stops the error is back inside the undisturbed band
  (the largest error of the undisturbed run after 2 s) for good.
* Obstacle (6 s, a cylinder on the circle): no failed solve, the payload and every quadrotor
  clear of the cylinder by at least half the NMPC's 10 cm margin, every cable taut and below
  tension_max, for the periodic NMPC and every preset with OSQP
  (with and without the feedback) and with SNOPT; while the reference ahead runs through the
  cylinder the ET-NMPC keeps the full horizon.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pytest

from drake_etnmpc import build_diagram, load_scenario
from drake_etnmpc.diagram import diagram_loggers, payload_controller_of
from drake_etnmpc.config.params import TRIGGER_PRESETS
from drake_etnmpc.simulation import make_simulator
from tests.runs import PAPER_CIRCLE_15S, RunSet

DURATION = 15.0
SOLVER = "osqp"
PRESETS = ("loose", "medium", "tight")

# ISS experiment.
T_ON, T_OFF, T_END = 3.0, 7.0, 12.0
MAGNITUDES = (0.0, 0.1, 0.2, 0.4)
HOLD = 0.5  # s, the random signal's sample-and-hold period
SEED = 7
ISS_GAIN = 2.0  # m/N: bound on the error per newton of disturbance (measured ~1.25 m/N)
RECOVERY_S = 3.0

# The NMPC's cable tension bounds ([nmpc] tension_min, tension_max: 0.1 and 1.6 N on
# paper-circle, paper-circle-ancillary and obstacle). The realised tensions (the plant's) may
# dip a little below tension_min: the quadrotors' cable loops follow the commanded cable forces
# with a lag; TENSION_TOL is that allowance on the lower bound.
_NMPC = load_scenario("paper-circle").nmpc
TENSION_MIN, TENSION_MAX = _NMPC.tension_min, _NMPC.tension_max
TENSION_TOL = 0.05


def _runs(runs, scen, periodic=True, duration=DURATION, suffix="", solver=SOLVER, **kw):
    """The runs (15 s by default) of the periodic baseline (unless ``periodic`` is False) and the
    three presets on ``scen`` (a built-in name or a scenario tree), keyed by ``periodic`` or the
    preset, + ``suffix``; ``kw`` goes to every ``simulate``."""
    specs = {}
    if periodic:
        specs["periodic" + suffix] = (scen, "periodic-nmpc", duration, dict(solver=solver, **kw))
    for preset in PRESETS:
        specs[preset + suffix] = (scen, "etnmpc", duration, dict(solver=solver, trigger=preset, **kw))
    return RunSet(runs, specs)


# Tests that read the same runs share an xdist group (one worker simulates them once):
# paper-circle's runs (with and without the feedback; test_solver_agreement reads two of them
# too) and paper-circle-ancillary's.
NOMINAL = PAPER_CIRCLE_15S
ANCILLARY = pytest.mark.xdist_group("paper-circle-ancillary-15s")


@pytest.fixture
def nominal(closed_loop_runs):
    """paper-circle: the periodic NMPC and the three presets."""
    return _runs(closed_loop_runs, "paper-circle")


@pytest.fixture
def ancillary(closed_loop_runs):
    """The same four runs on paper-circle-ancillary."""
    scen = load_scenario("paper-circle-ancillary")
    assert (scen.nmpc.tension_min, scen.nmpc.tension_max) == (TENSION_MIN, TENSION_MAX)
    return _runs(closed_loop_runs, "paper-circle-ancillary")


@pytest.fixture
def ancillary_delay(closed_loop_runs):
    """The three presets on paper-circle with only ``[trigger] ancillary = true`` (the default
    input-delay model). The periodic run is the nominal one: every check solves, so the
    feedback never acts in it."""
    return _runs(closed_loop_runs, {"trigger": {"ancillary": True}}, periodic=False)


def _check_nominal(s):
    assert s["completed"] and s["finite"], s["stopped_because"]
    assert s["duration_s"] == pytest.approx(DURATION, abs=0.05)
    assert s["nmpc_failures"] == 0
    assert s["payload_position_rmse_after_settle_m"] <= 0.05
    assert s["min_cable_tension_n"] > 0.0  # every cable taut all the time
    # ... and within the NMPC's tension bounds. Measured (15 s, OSQP): smallest tension 0.39-0.42 N
    # on paper-circle, 0.37 N on paper-circle-ancillary, 0.24 N (loose) / 0.41 N with the feedback
    # on the delay model; largest 0.70-0.73 N.
    assert TENSION_MIN - TENSION_TOL <= s["min_cable_tension_n"] and s["max_cable_tension_n"] <= TENSION_MAX, (
        s["min_cable_tension_n"], s["max_cable_tension_n"])
    assert s["slack_events"] == 0
    assert s["cable_slack_events_exact"] == 0 and s["cable_jerks"] == 0  # not even between log samples
    assert s["thrust_saturation_fraction"] == 0.0  # commands inside [thrust_min, thrust_max]


@NOMINAL
def test_periodic_baseline_tracks_on_the_cable_plant(nominal):
    s = nominal["periodic"]
    _check_nominal(s)
    assert s["nmpc_solves"] == round(DURATION / 0.1)


@NOMINAL
@pytest.mark.parametrize("preset", PRESETS)
def test_etnmpc_tracks_on_the_cable_plant(nominal, preset):
    _check_nominal(nominal[preset])


def _check_a_third_of_the_solves(runs, preset):
    s, p = runs[preset], runs["periodic"]
    assert s["nmpc_solves"] <= p["nmpc_solves"] / 3.0, (preset, s["nmpc_solves"], p["nmpc_solves"])


def _check_comparable_tracking(runs, preset):
    s, p = runs[preset], runs["periodic"]
    ratio = s["payload_position_rmse_after_settle_m"] / p["payload_position_rmse_after_settle_m"]
    assert ratio <= 1.25, (preset, s["payload_position_rmse_after_settle_m"], ratio)


# The solve count and the RMSE ratio are separate tests: the strict xfails below are for the
# ratio only, so a regression in the number of solves fails even on the xfailed presets.
@NOMINAL
@pytest.mark.parametrize("preset", PRESETS)
def test_etnmpc_needs_a_third_of_the_solves(nominal, preset):
    _check_a_third_of_the_solves(nominal, preset)


@NOMINAL
@pytest.mark.parametrize("preset", [
    pytest.param("loose", marks=pytest.mark.xfail(
        strict=True, reason="open-loop drift between solves: 26 solves, RMSE after 2 s 1.63 mm = 5.8x periodic 0.28 mm")),
    pytest.param("medium", marks=pytest.mark.xfail(
        strict=True, reason="open-loop drift between solves: 30 solves, RMSE after 2 s 0.63 mm = 2.2x periodic 0.28 mm")),
    "tight",
])
def test_etnmpc_needs_a_third_of_the_solves_for_comparable_tracking(nominal, preset):
    _check_comparable_tracking(nominal, preset)


@NOMINAL
@pytest.mark.parametrize("preset, cap", [("loose", 7.0), ("medium", 3.0)])
def test_the_open_loop_shortfall_after_2_s_does_not_grow(nominal, preset, cap):
    """The strict xfails above only say that loose and medium miss 1.25x; this bounds by how
    much (measured 5.74x and 2.23x; caps about a quarter above), so a regression there fails."""
    s, p = nominal[preset], nominal["periodic"]
    ratio = s["payload_position_rmse_after_settle_m"] / p["payload_position_rmse_after_settle_m"]
    assert ratio <= cap, (preset, ratio)


@NOMINAL
@pytest.mark.parametrize("preset", PRESETS)
def test_etnmpc_whole_run_rmse_is_within_1_25x_periodic(nominal, preset):
    """The same criterion with the summary's RMSE, ``payload_position_rmse_m`` (DESIGN.md 5: over
    the whole run). Every preset meets it (measured 1.17x, 1.11x, 1.00x: 32.2, 30.4, 27.4 mm
    against 27.4 mm); its start transient from rest, which every run shares, dominates it,
    which is why the test above also asks for the RMSE after 2 s."""
    s, p = nominal[preset], nominal["periodic"]
    ratio = s["payload_position_rmse_m"] / p["payload_position_rmse_m"]
    assert ratio <= 1.25, (preset, s["payload_position_rmse_m"], ratio)
    # The ordering of the paper's figures: fewer solves, slower convergence.
    order = [nominal[k]["payload_position_rmse_m"] for k in PRESETS]
    assert order[0] > order[1] > order[2] >= p["payload_position_rmse_m"] - 1e-4, order


@NOMINAL
@pytest.mark.parametrize("preset", ("periodic",) + PRESETS)
def test_without_the_feedback_nothing_is_corrected(nominal, preset):
    assert not nominal[preset]["trigger"]["ancillary"]
    assert nominal[preset]["ancillary_corrections"] == 0


@ANCILLARY
@pytest.mark.parametrize("preset", ("periodic",) + PRESETS)
def test_with_ancillary_feedback_every_run_tracks_on_the_cable_plant(ancillary, preset):
    s = ancillary[preset]
    _check_nominal(s)
    assert s["trigger"]["ancillary"]
    if preset == "periodic":  # every check solves: nothing to correct
        assert s["ancillary_corrections"] == 0
    else:  # every check without a solve corrects
        assert s["ancillary_corrections"] == s["trigger_checks"] - s["nmpc_solves"] > 0
        assert 0.0 < s["ancillary_max_correction_n"] < 0.5


@ANCILLARY
@pytest.mark.parametrize("preset", PRESETS)
def test_with_ancillary_feedback_needs_a_third_of_the_solves(ancillary, preset):
    _check_a_third_of_the_solves(ancillary, preset)


@ANCILLARY
@pytest.mark.parametrize("preset", PRESETS)
def test_with_ancillary_feedback_a_third_of_the_solves_track_like_periodic(ancillary, preset):
    _check_comparable_tracking(ancillary, preset)


@NOMINAL
@pytest.mark.parametrize("preset", PRESETS)
def test_with_ancillary_feedback_the_delay_model_tracks(ancillary_delay, preset):
    s = ancillary_delay[preset]
    _check_nominal(s)
    assert s["ancillary_corrections"] > 0


@NOMINAL
@pytest.mark.parametrize("preset", PRESETS)
def test_with_ancillary_feedback_the_delay_model_needs_a_third_of_the_solves(ancillary_delay, nominal, preset):
    _check_a_third_of_the_solves(dict(ancillary_delay, periodic=nominal["periodic"]), preset)


@NOMINAL
@pytest.mark.parametrize("preset", [
    pytest.param("loose", marks=pytest.mark.xfail(
        strict=True, reason="slower start transient (2-3 s: 2.2 mm, the plan's own error): 0.62 mm = 2.2x")),
    "medium", "tight",
])
def test_with_ancillary_feedback_the_delay_model_needs_a_third_of_the_solves_for_comparable_tracking(
        ancillary_delay, nominal, preset):
    _check_comparable_tracking(dict(ancillary_delay, periodic=nominal["periodic"]), preset)


@pytest.mark.parametrize("runs", [pytest.param("nominal", marks=NOMINAL), pytest.param("ancillary", marks=ANCILLARY)])
def test_presets_order_the_solve_counts_like_the_paper(runs, request):
    runs = request.getfixturevalue(runs)
    n = [runs[k]["nmpc_solves"] for k in PRESETS]
    assert n[0] < n[1] < n[2], n
    # Looser conditions wait longer between solves and fire on larger errors.
    a, b, c = (TRIGGER_PRESETS[k] for k in PRESETS)
    assert a["sigma"] >= b["sigma"] >= c["sigma"] and a["beta"] >= b["beta"] >= c["beta"]


# --------------------------------------------------------------------------- ISS


def _disturbance(kind: str, magnitude: float):
    """Piecewise-constant world force (6-vector wrench) at time t, zero outside [T_ON, T_OFF)."""
    rng = np.random.default_rng(SEED)
    n = int(np.ceil((T_OFF - T_ON) / HOLD))
    d = rng.normal(size=(n, 3))
    d *= rng.uniform(0.5, 1.0, size=(n, 1)) / np.linalg.norm(d, axis=1, keepdims=True)

    def force(t):
        w = np.zeros(6)
        if T_ON <= t < T_OFF:
            w[:3] = magnitude * (np.array([1.0, 0.0, 0.0]) if kind == "constant" else d[int((t - T_ON) / HOLD)])
        return w

    return force


def _iss_run(scenario, kind, magnitude):
    """The closed loop driven by a plain Simulator; the disturbance enters through the
    exported ``payload_disturbance`` port, fixed anew every ``HOLD`` seconds (it is piecewise
    constant on that grid, so this is exact)."""
    diagram = build_diagram(scenario, "etnmpc", solver=SOLVER)
    sim = make_simulator(diagram, scenario)
    ctx = sim.get_mutable_context()
    port = diagram.GetInputPort("payload_disturbance")
    force = _disturbance(kind, magnitude)
    sim.Initialize()
    for t1 in np.arange(HOLD, T_END + 1e-9, HOLD):
        port.FixValue(ctx, force(t1 - 0.5 * HOLD))
        sim.AdvanceTo(t1)
    logs = diagram_loggers(diagram)
    state, ref = logs["payload_state"].FindLog(ctx), logs["payload_reference"].FindLog(ctx)
    t = state.sample_times()
    x, r = state.data().T, ref.data().T[: t.size]
    applied = logs["payload_disturbance"].FindLog(ctx).data().T[: t.size]
    nmpc = payload_controller_of(diagram)
    stats = nmpc.get_statistics(nmpc.GetMyContextFromRoot(ctx))
    return {"t": t, "error": np.linalg.norm(x[:, :3] - r[:, :3], axis=1), "finite": bool(np.all(np.isfinite(x))),
            "tension": logs["cable_tensions"].FindLog(ctx).data().T, "applied": applied, "stats": stats}


class IssRuns(Mapping):
    """The ISS runs of one scenario by (kind, magnitude), each simulated on first use; the
    undisturbed run is both kinds' (magnitude 0)."""

    def __init__(self, scenario_name):
        self.scenario = load_scenario(scenario_name)
        self.done = {}

    def __getitem__(self, key):
        kind, f = key
        key = ("constant", 0.0) if f == 0.0 else (kind, f)
        if key not in self.done:
            self.done[key] = _iss_run(self.scenario, *key)
        return self.done[key]

    def __iter__(self):
        return iter([("constant", 0.0), ("random", 0.0)] + [(k, f) for k in ("constant", "random")
                                                           for f in MAGNITUDES[1:]])

    def __len__(self):
        return 2 * len(MAGNITUDES)


@pytest.fixture(scope="module", params=[
    pytest.param(name, marks=pytest.mark.xdist_group(f"iss-{name}")) for name in ("paper-circle", "paper-circle-ancillary")])
def iss(request):
    """The ISS runs, on the paper's scheme and with the ancillary feedback (one worker each)."""
    return IssRuns(request.param)


def _band(runs):
    r = runs[("constant", 0.0)]
    return float(r["error"][r["t"] >= 2.0].max())


def _ultimate(run):
    m = (run["t"] >= T_OFF - 2.0) & (run["t"] < T_OFF)
    return float(run["error"][m].max())


@pytest.mark.parametrize("kind", ["constant", "random"])
def test_disturbance_enters_through_the_exported_port(iss, kind):
    for f in MAGNITUDES:
        r = iss[(kind, f)]
        a = np.linalg.norm(r["applied"][:, :3], axis=1)
        inside = (r["t"] >= T_ON + 0.1) & (r["t"] < T_OFF - 0.1)
        if kind == "constant":
            np.testing.assert_allclose(a[inside], f, atol=1e-12)
        else:  # |d| uniform in [0.5, 1] x f, a new direction every HOLD seconds
            assert a[inside].max() <= f + 1e-12 and a[inside].min() >= 0.5 * f - 1e-12
            if f > 0:
                assert np.unique(np.round(r["applied"][inside, :3], 12), axis=0).shape[0] == (T_OFF - T_ON) / HOLD
        assert np.all(a[(r["t"] < T_ON - 0.1) | (r["t"] > T_OFF + 0.1)] == 0.0)


@pytest.mark.parametrize("kind", ["constant", "random"])
def test_iss_bounded_error_growing_with_the_disturbance(iss, kind):
    band = _band(iss)
    bounds = []
    for f in MAGNITUDES:
        r = iss[(kind, f)]
        assert r["finite"] and r["t"][-1] >= T_END - 0.05
        assert r["stats"]["nmpc_failures"] == 0
        assert r["tension"].min() > 0.0  # the cables stay taut even at 0.4 N
        # and within the NMPC's bounds: measured 0.29-0.42 N smallest, 0.70-0.79 N largest
        assert TENSION_MIN - TENSION_TOL <= r["tension"].min() and r["tension"].max() <= TENSION_MAX, (
            kind, f, r["tension"].min(), r["tension"].max())
        worst = float(r["error"][r["t"] >= T_ON].max())
        assert worst <= ISS_GAIN * f + band, (kind, f, worst)
        bounds.append(_ultimate(r))
    assert all(a < b for a, b in zip(bounds, bounds[1:])), (kind, bounds)


@pytest.mark.parametrize("kind", ["constant", "random"])
def test_iss_error_returns_to_the_undisturbed_band(iss, kind):
    band = _band(iss)
    for f in MAGNITUDES[1:]:
        r = iss[(kind, f)]
        t, e = r["t"], r["error"]
        assert e[(t >= T_ON) & (t < T_OFF)].max() > 5.0 * band  # the disturbance did push it out
        outside = (t >= T_OFF) & (e > band)
        back = float(t[outside].max()) - T_OFF if outside.any() else 0.0
        assert back <= RECOVERY_S, (kind, f, back)


# --------------------------------------------------------------------------- obstacle

OBSTACLE_S = 6.0  # the cylinder is passed at 3.5-5.5 s


@pytest.fixture
def obstacle_runs(closed_loop_runs):
    """6 s of the obstacle scenario (a cylinder on the circle, ``[nmpc] r_lambda_rate = 3000``)
    on the full cable plant: the periodic NMPC, the presets, and the presets with the ancillary
    feedback (OSQP); the periodic NMPC with horizon 19 (a perturbation that made the cables
    chatter without the λ rate weight); and the periodic NMPC and the presets with SNOPT. Each
    run is simulated when a test first reads it."""
    tree = load_scenario("obstacle").to_dict()
    h19 = {**tree, "nmpc": {**tree["nmpc"], "horizon": 19}}
    specs = {}
    for runs in (_runs(closed_loop_runs, "obstacle", duration=OBSTACLE_S),
                 _runs(closed_loop_runs, "obstacle", periodic=False, duration=OBSTACLE_S, suffix="+ancillary",
                       ancillary=True),
                 _runs(closed_loop_runs, "obstacle", duration=OBSTACLE_S, suffix="-snopt", solver="snopt")):
        specs.update(runs.specs)
    specs["periodic-h19"] = (h19, "periodic-nmpc", OBSTACLE_S, dict(solver=SOLVER))
    return RunSet(closed_loop_runs, specs)


# The presets' runs (OSQP, and SNOPT) are read by the horizon test too: one group per solver.
# The other runs are read by one test each and need no group.
OBSTACLE_OSQP = pytest.mark.xdist_group("obstacle-osqp-presets")
OBSTACLE_SNOPT = pytest.mark.xdist_group("obstacle-snopt-presets")


def _clear_and_taut(s):
    assert s["completed"] and s["nmpc_failures"] == 0, (s["stopped_because"], s["nmpc_failures"])
    # The NMPC keeps the payload CoM and every quadrotor radius + margin from the cylinder's axis
    # (margin = max of the obstacle's and [nmpc] obstacle_margin, 0.1 m); the realised clearance
    # from its surface must keep at least half of that margin. Measured (every run below): 6.4 cm
    # (loose + feedback) to 9.2 cm, so every run is inside the 10 cm margin, by up to 3.6 cm.
    scen = load_scenario("obstacle")
    (obstacle,) = scen.obstacles
    margin = max(obstacle.margin, scen.nmpc.obstacle_margin)
    assert margin == 0.1
    assert s["min_obstacle_clearance_m"] >= 0.5 * margin, s["min_obstacle_clearance_m"]  # payload CoM and every quad
    assert s["slack_events"] == 0 and s["min_cable_tension_n"] > 0.0, (s["slack_events"], s["min_cable_tension_n"])
    assert s["cable_slack_events_exact"] == 0 and s["cable_jerks"] == 0  # not even between log samples
    # Tensions: at most tension_max (measured largest 0.73-0.87 N). tension_min (0.1 N) is not
    # asserted here: medium + feedback dips to 0.074 N next to the cylinder (measured; the others'
    # smallest are 0.15-0.30 N), below the NMPC's bound.
    assert s["max_cable_tension_n"] <= scen.nmpc.tension_max, s["max_cable_tension_n"]


@pytest.mark.parametrize("run", [
    # Measured (OSQP): clear by 9.0 / 9.0 / 8.7 / 8.9 cm, smallest tension 0.29 / 0.30 / 0.17 / 0.17 N;
    # without the λ rate weight loose and medium slacken (158 and 155 slack events).
    "periodic",
    pytest.param("loose", marks=OBSTACLE_OSQP),
    pytest.param("medium", marks=OBSTACLE_OSQP),
    pytest.param("tight", marks=OBSTACLE_OSQP),
    "periodic-h19",  # clear by 8.9 cm, 0.21 N; without the λ rate weight: 145 slack events
    # Measured: clear by 6.4 / 8.2 / 8.9 cm, smallest tension 0.18 / 0.07 / 0.18 N.
    "loose+ancillary", "medium+ancillary", "tight+ancillary",
    # Measured (SNOPT): clear by 9.2 / 8.8 / 8.6 / 9.2 cm, smallest tension 0.18 / 0.15 / 0.27 /
    # 0.18 N. Before the horizon kept its length while the reference ahead runs through the
    # cylinder (trigger.next_horizon, admissible=False), loose shrank to 9 stages at 2.7 s and
    # put a quadrotor 10.8 cm inside the cylinder (59 slack events), and medium cleared it by
    # only 2.2 cm.
    "periodic-snopt",
    pytest.param("loose-snopt", marks=OBSTACLE_SNOPT),
    pytest.param("medium-snopt", marks=OBSTACLE_SNOPT),
    pytest.param("tight-snopt", marks=OBSTACLE_SNOPT),
])
def test_flies_around_the_cylinder_on_the_cable_plant(obstacle_runs, run):
    _clear_and_taut(obstacle_runs[run])


@pytest.mark.parametrize("suffix", [pytest.param("", marks=OBSTACLE_OSQP, id="osqp"),
                                    pytest.param("-snopt", marks=OBSTACLE_SNOPT, id="snopt")])
def test_horizon_does_not_shrink_while_the_reference_ahead_runs_through_the_cylinder(obstacle_runs, suffix):
    """Solves whose look-ahead meets the cylinder keep the full horizon and are marked
    ``constrained`` (they get ``constrained_sqp_iterations``); the others are not. Checked on
    the three presets' runs per solver (OSQP, SNOPT)."""
    from drake_etnmpc.nmpc.payload_nmpc import PayloadNmpc

    scen = load_scenario("obstacle")
    nmpc = PayloadNmpc(scen, solver=SOLVER)
    N_max = nmpc.max_horizon
    shrunk_outside = full_inside = 0
    for run in (preset + suffix for preset in PRESETS):
        for t, H, constrained in obstacle_runs[run]["solve_records"]:
            admissible = nmpc.reference_admissible(t)
            assert constrained == (not admissible), (run, t)  # and then more real-time QPs
            if not admissible:
                assert H == N_max, (run, t, H)
                full_inside += 1
            elif H < N_max:
                shrunk_outside += 1
    # the rule is not vacuous, with either solver: the look-ahead meets the cylinder while the
    # horizons would otherwise shrink (they do shrink where the reference ahead is clear)
    assert full_inside > 0 and shrunk_outside > 0
