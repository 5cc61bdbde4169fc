"""Faults and uncertainty (issue #7): scenario keys, the fault systems, and closed-loop runs.

Closed-loop runs use the geometric payload controller (fast, and the NMPC is being
retuned elsewhere); the NMPC-only faults (message loss/delay, solver failures) run
the event-triggered NMPC with SNOPT for 1.5 s.

Documented bounds (geometric controller, paper-circle team, default gains):

* gust: lateral force is made only by the payload's PD loop (the quadrotors'
  feed-forward acts along the cables), stiffness ``k_p m_L`` = 1.39 N/m and ζ = 0.82,
  whose response to any 1−cos pulse of peak A stays below the static deflection
  ``A / (k_p m_L)`` times the step overshoot (1.01). Bound: max error over the gust
  and 2 s after it ≤ 1.1 A/(k_p m_L) + 2 cm (tracking error without gust); and the
  gust must show (≥ 0.5 A/(k_p m_L)) and die out (< 5 cm 3 s after it ends).
* payload mass +Δm at t_c, model not told: the vertical loop's stiffness is
  ``k_p (m_L + N m_q)`` (the payload PD plus the quadrotors' own feed-forward of the
  same commanded acceleration), so the payload settles ``Δm g / (k_p (m_L + N m_q))``
  = 9.2 cm low. Bound: max error after t_c ≤ 1.25 × that + 1 cm; the error over the
  last second within 20 % of it.
"""
import dataclasses
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.common.value import AbstractValue

from drake_etnmpc import ScenarioError, load_scenario, simulate
from drake_etnmpc.faults import (
    FaultInjectingNmpc,
    PayloadStateNoise,
    PlanChannel,
    ThrustLimiter,
    WindGust,
    message_lost,
    thrust_limits,
)
from drake_etnmpc.nmpc.interface import NmpcInterface, SolveRequest
from drake_etnmpc.plant.cable_plant import CableSuspendedPayloadPlant
from drake_etnmpc.plant.geometry import hover_commands, hover_state, team_momentum
from drake_etnmpc.config.params import (
    CommParams,
    FAULT_SECTIONS,
    MassChangeParams,
    NoiseParams,
    SolverFaultParams,
    ThrustLossParams,
    WindParams,
)
from drake_etnmpc.config.loading import scenario_from_dict
from drake_etnmpc.diagram import initial_state

FAULT_BUILTINS = ("wind-gust", "mass-change", "thrust-loss", "sensor-noise", "comm-loss", "comm-delay",
                  "solver-faults")


def write(tmp_path, text, name="f.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


# --------------------------------------------------------------------------- scenario keys


def test_defaults_are_no_fault():
    s = load_scenario("paper-circle")
    assert s.active_faults() == [] and s.seed == 0
    for key in FAULT_SECTIONS:
        assert not getattr(s, key).active, key
    assert s.plant_system() is s.system


@pytest.mark.parametrize("name", FAULT_BUILTINS)
def test_fault_builtins_load_and_round_trip(tmp_path, name):
    s = load_scenario(name)
    assert s.active_faults(), name
    s2 = load_scenario(write(tmp_path, s.to_toml()))
    assert s2.to_dict() == s.to_dict()
    assert s2.active_faults() == s.active_faults()


def test_fault_keys_parse():
    s = scenario_from_dict({
        "seed": 7,
        "wind": {"amplitude": 0.4, "direction": [3.0, 4.0, 0.0], "t_start": 1.0, "duration": 2.0, "shape": "step"},
        "mass_change": {"time": 5.0, "mass_factor": 1.3},
        "thrust_loss": {"quad": 2, "fraction": 0.6, "t_start": 5.0, "t_end": 8.0},
        "noise": {"position_std": 0.01, "rate_hz": 100.0},
        "comm": {"loss_probability": 0.3, "delay": 0.2},
        "solver_faults": {"failure_probability": 0.5, "time_limit": 0.05},
        "mismatch": {"payload_mass_factor": 0.8, "attachment_offsets": [[0.01, 0, 0]] * 4},
    })
    assert s.seed == 7
    assert np.allclose(s.wind.direction, [0.6, 0.8, 0.0])
    assert s.mass_change.inertia_factor == 1.3  # defaults to the mass factor
    assert (s.thrust_loss.quad, s.thrust_loss.t_end) == (2, 8.0)
    assert s.active_faults() == list(FAULT_SECTIONS)
    p = s.plant_system()
    assert math.isclose(p.payload_mass, 0.8 * 0.232)
    assert np.allclose(p.payload_inertia, 0.8 * s.system.payload_inertia)
    assert np.allclose(p.attachments - s.system.attachments, [[0.01, 0, 0]] * 4)
    assert s.system.payload_mass == 0.232  # the controllers' model is unchanged
    # the initial state puts the quadrotors above the *true* attachment points
    x = initial_state(s).reshape(5, 13)
    assert np.allclose(x[1:, :3] - x[0, :3] - p.attachments, [0, 0, 1.0])


@pytest.mark.parametrize(
    "text, words",
    [
        ("[wind]\nspeed = 3.0\n", ["[wind]", "speed"]),
        ("[wind]\namplitude = -1.0\n", ["[wind] amplitude", "-1.0", ">= 0"]),
        ("[wind]\namplitude = 'strong'\n", ["[wind] amplitude", "strong", "number"]),
        ("[wind]\ndirection = [0.0, 0.0, 0.0]\n", ["[wind] direction", "zero vector"]),
        ("[wind]\ndirection = [1.0, 0.0]\n", ["[wind] direction", "3 entries"]),
        ("[wind]\nduration = 0.0\n", ["[wind] duration", "0.0", "> 0"]),
        ("[wind]\nshape = 'square'\n", ["[wind] shape", "square", "1-cos"]),
        ("[wind]\nt_start = -2.0\n", ["[wind] t_start", "-2.0"]),
        ("[mass_change]\nmass_factor = 0.0\n", ["[mass_change] mass_factor", "> 0"]),
        ("[mass_change]\nmass_factor = 20.0\n", ["[mass_change] mass_factor", "20.0", "lift"]),
        ("[mass_change]\ntime = -1.0\n", ["[mass_change] time", "-1.0"]),
        ("[mass_change]\ninertia_factor = 'big'\n", ["[mass_change] inertia_factor", "big"]),
        ("[thrust_loss]\nquad = 4\nfraction = 0.6\n", ["[thrust_loss] quad", "4", "0 to 3"]),
        ("[thrust_loss]\nquad = 1.5\n", ["[thrust_loss] quad", "1.5", "whole number"]),
        ("[thrust_loss]\nquad = -1\n", ["[thrust_loss] quad", "-1"]),
        ("[thrust_loss]\nfraction = 0.0\n", ["[thrust_loss] fraction", "0.0", "> 0 and <= 1"]),
        ("[thrust_loss]\nfraction = 1.2\n", ["[thrust_loss] fraction", "1.2"]),
        ("[thrust_loss]\nt_start = 5.0\nt_end = 4.0\n", ["[thrust_loss] t_end", "4.0", "t_start"]),
        ("[noise]\nposition_std = -0.1\n", ["[noise] position_std", "-0.1"]),
        ("[noise]\nrate_hz = -5.0\n", ["[noise] rate_hz", "-5.0"]),
        ("[noise]\ncolour = 'pink'\n", ["[noise]", "colour"]),
        ("[comm]\nloss_probability = 1.5\n", ["[comm] loss_probability", "1.5", "between 0 and 1"]),
        ("[comm]\nloss_probability = -0.1\n", ["[comm] loss_probability", "-0.1"]),
        ("[comm]\ndelay = -0.2\n", ["[comm] delay", "-0.2"]),
        ("[comm]\ndelay = 'late'\n", ["[comm] delay", "late"]),
        ("[solver_faults]\nfailure_probability = 2.0\n", ["[solver_faults] failure_probability", "2.0"]),
        ("[solver_faults]\ntime_limit = -1.0\n", ["[solver_faults] time_limit", "-1.0"]),
        ("[solver_faults]\nt_start = 3.0\nt_end = 1.0\n", ["[solver_faults] t_end", "1.0"]),
        ("[mismatch]\npayload_mass_factor = 0.0\n", ["[mismatch] payload_mass_factor", "> 0"]),
        ("[mismatch]\nattachment_offsets = [[0.0, 0.0, 0.0]]\n", ["[mismatch] attachment_offsets", "1 points", "4"]),
        ("[mismatch]\nattachment_offsets = [[0.0, 0.0]]\n", ["[mismatch] attachment_offsets", "3 coordinates"]),
        ("seed = -3\n", ["seed", "-3", ">= 0"]),
        ("seed = 'abc'\n", ["seed", "abc", "number"]),
        ("seed = 1.5\n", ["seed", "1.5", "whole number"]),
        ("wind = 3\n", ["[wind]", "table"]),
    ],
)
def test_fault_validation_names_key_and_value(tmp_path, text, words):
    p = write(tmp_path, text)
    with pytest.raises(ScenarioError) as e:
        load_scenario(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg
    for w in words:
        assert w in msg, (w, msg)


# --------------------------------------------------------------------------- fault systems


def test_gust_profile_and_wind_system():
    w = WindParams(amplitude=0.5, direction=(0.0, 1.0, 0.0), t_start=4.0, duration=2.0)
    assert w.profile(3.99) == 0.0 and w.profile(6.0) == 0.0
    assert math.isclose(w.profile(5.0), 1.0) and math.isclose(w.profile(4.5), 0.5)
    assert np.allclose(w.force(5.0), [0.0, 0.5, 0.0])
    sys_ = WindGust(w)
    ctx = sys_.CreateDefaultContext()
    sys_.GetInputPort("disturbance_in").FixValue(ctx, [1.0, 0, 0, 0, 0, 0.2])
    ctx.SetTime(5.0)
    assert np.allclose(sys_.GetOutputPort("payload_disturbance").Eval(ctx), [1.0, 0.5, 0, 0, 0, 0.2])
    step = dataclasses.replace(w, shape="step")
    assert step.profile(4.0) == 1.0 and step.profile(5.99) == 1.0


def test_thrust_limiter_clips_in_window_only():
    s = load_scenario("paper-circle").system
    loss = ThrustLossParams(quad=1, fraction=0.6, t_start=5.0, t_end=8.0)
    lim = ThrustLimiter(loss, thrust_max=s.thrust_max)
    ctx = lim.CreateDefaultContext()
    lim.GetInputPort("command_in").FixValue(ctx, [4.0, 0.01, -0.02, 0.003])
    for t, f in ((4.9, 4.0), (5.0, 0.6 * 4.24), (7.9, 0.6 * 4.24), (8.0, 4.0)):
        ctx.SetTime(t)
        assert np.allclose(lim.GetOutputPort("command").Eval(ctx), [f, 0.01, -0.02, 0.003]), t
    ctx.SetTime(6.0)
    lim.GetInputPort("command_in").FixValue(ctx, [2.0, 0, 0, 0])  # below the limit: unchanged
    assert lim.GetOutputPort("command").Eval(ctx)[0] == 2.0
    L = thrust_limits(s, loss, [4.0, 6.0, 9.0])
    assert np.allclose(L[:, [0, 2, 3]], 4.24) and np.allclose(L[:, 1], [4.24, 2.544, 4.24])


def test_measurement_noise_is_seeded_and_has_the_stated_spread():
    p = NoiseParams(position_std=0.01, attitude_std=0.02, velocity_std=0.03, angular_velocity_std=0.04)
    x = initial_state(load_scenario("paper-circle"))[:13]
    a, b, c = (PayloadStateNoise(p, seed=s, rate_hz=256.0) for s in (3, 3, 4))
    ts = np.arange(3000) / 256.0
    ya = np.array([a.measure(t, x) for t in ts])
    yb = np.array([b.measure(t, x) for t in ts])
    yc = np.array([c.measure(t, x) for t in ts])
    assert np.array_equal(ya, yb) and not np.allclose(ya, yc)
    # held over one sample period, new at the next
    assert np.array_equal(a.measure(1.0, x), a.measure(1.0 + 0.9 / 256, x))
    assert not np.array_equal(a.measure(1.0, x), a.measure(1.0 + 1.0 / 256, x))
    d = ya - x
    assert np.allclose(d[:, 0:3].std(axis=0), 0.01, rtol=0.1)
    assert np.allclose(d[:, 7:10].std(axis=0), 0.03, rtol=0.1)
    assert np.allclose(d[:, 10:13].std(axis=0), 0.04, rtol=0.1)
    assert np.allclose(np.linalg.norm(ya[:, 3:7], axis=1), 1.0)
    # attitude: the rotation angle between true and measured has RMS sqrt(3) * 0.02 rad
    ang = 2.0 * np.arccos(np.clip(np.abs(ya[:, 3:7] @ x[3:7]), 0, 1))
    assert math.isclose(np.sqrt(np.mean(ang**2)), math.sqrt(3) * 0.02, rel_tol=0.1)


def test_plant_mass_change_scales_payload_at_its_time():
    """Momentum balance of the whole team, Σ m ẍ = Σ f e3 − (N m_q + m_L(t)) g e3, before and after."""
    system = load_scenario("paper-circle").system
    mc = MassChangeParams(time=2.0, mass_factor=1.3, inertia_factor=1.3)
    plant = CableSuspendedPayloadPlant(system, mass_change=mc)
    base = CableSuspendedPayloadPlant(system)
    assert base.mass_change is None
    ctxs = []
    for p in (plant, base):
        ctx = p.CreateDefaultContext()
        ctx.SetContinuousState(hover_state(system, (0.0, 0.0, 1.0)))
        for port, u in zip(p.command_ports, hover_commands(system)):
            port.FixValue(ctx, u)
        ctxs.append(ctx)
    g, n, mq = system.gravity, system.n_quads, system.quad_mass
    f_sum = hover_commands(system)[:, 0].sum()
    for t, mL in ((1.99, system.payload_mass), (2.0, 1.3 * system.payload_mass)):
        ctxs[0].SetTime(t)
        assert plant.payload_mass(ctxs[0]) == pytest.approx(mL)
        xd = plant.EvalTimeDerivatives(ctxs[0]).CopyToVector().reshape(n + 1, 13)
        dp = mL * xd[0, 7:10] + mq * xd[1:, 7:10].sum(axis=0)
        assert np.allclose(dp, [0.0, 0.0, f_sum - (n * mq + mL) * g], atol=1e-9), t
    # before the change the plant is the plain plant
    ctxs[1].SetTime(1.99)
    ctxs[0].SetTime(1.99)
    assert np.array_equal(plant.EvalTimeDerivatives(ctxs[0]).CopyToVector(),
                          base.EvalTimeDerivatives(ctxs[1]).CopyToVector())
    # after it the hover is no longer an equilibrium: the team accelerates down
    ctxs[0].SetTime(3.0)
    xd = plant.EvalTimeDerivatives(ctxs[0]).CopyToVector().reshape(n + 1, 13)
    assert xd[0, 9] < -0.1
    # the cable jerk uses the new mass too: linear momentum is conserved through it
    x = hover_state(system)
    x[7:10] = [0.0, 0.0, -0.5]  # payload moving down, cables taut: the jerk stops the stretch
    x1 = plant.apply_cable_impulse(x, np.ones(n, bool), phase=1)
    sys1 = dataclasses.replace(system, payload_mass=1.3 * system.payload_mass)
    assert np.allclose(team_momentum(sys1, x1), team_momentum(sys1, x))


class _PlanSource(LeafSystem):
    """Emits fixed plans: plan k (t0 = k h, constant input k) from t = k h on."""

    def __init__(self, plans, h):
        super().__init__()
        self._plans, self._h = plans, h
        self.DeclareAbstractOutputPort("plan", lambda: AbstractValue.Make(None), self._calc)

    def _calc(self, context, out):
        k = int(math.floor(context.get_time() / self._h + 1e-9))
        out.set_value(self._plans[min(k, len(self._plans) - 1)])


@dataclasses.dataclass
class _FakePlan:
    t0: float
    value: float

    def input_at(self, t):
        return np.full(6 + 6, self.value + (t - self.t0))  # time-varying, to check input_at(t) is used


def _channel_outputs(comm, times, h=0.1, seed=0):
    team = load_scenario("paper-circle").system
    plans = [_FakePlan(k * h, 10.0 * k) for k in range(40)]
    b = DiagramBuilder()
    src = b.AddSystem(_PlanSource(plans, h))
    ch = b.AddNamedSystem("plan_channel", PlanChannel(comm, seed=seed, period=h, n_lambda=6,
                                                      payload_weight=team.payload_mass * team.gravity))
    b.Connect(src.get_output_port(), ch.GetInputPort("plan"))
    d = b.Build()
    sim = Simulator(d)
    ctx = sim.get_mutable_context()
    out = []
    for t in times:
        sim.AdvanceTo(t)
        out.append(ch.GetOutputPort("wrench").Eval(ch.GetMyContextFromRoot(ctx)).copy())
    return np.array(out), ch


def test_plan_channel_lossless_is_transparent_and_delay_shifts():
    times = np.arange(1, 30) * 0.1 + 0.05
    out, _ = _channel_outputs(CommParams(loss_probability=1e-12), times)
    k = np.floor(times / 0.1 + 1e-9)
    assert np.allclose(out[:, 0], 10.0 * k + (times - 0.1 * k))  # the newest plan at once, at time t
    out, _ = _channel_outputs(CommParams(delay=0.25), times)
    kd = np.floor((times - 0.25) / 0.1 + 1e-9)  # the plan sent 0.25 s ago (and earlier ones are older)
    exp = np.where(kd >= 0, 10.0 * kd + (times - 0.1 * kd), 0.0)
    hover = load_scenario("paper-circle").system.payload_mass * 9.81
    exp[kd < 0] = 0.0
    assert np.allclose(out[kd >= 0, 0], exp[kd >= 0])
    assert np.allclose(out[kd < 0, 2], hover)  # nothing received yet: hover wrench


def test_plan_channel_loss_keeps_the_last_received_plan():
    comm = CommParams(loss_probability=0.5)
    times = np.arange(1, 35) * 0.1 + 0.05
    out, ch = _channel_outputs(comm, times, seed=5)
    lost = [message_lost(comm, 5, k * 0.1, 0.1) for k in range(40)]
    assert 5 < sum(lost[:35]) < 30  # seeded: some, not all
    for t, o in zip(times, out):
        k = int(math.floor(t / 0.1 + 1e-9))
        got = [j for j in range(k + 1) if not lost[j]]
        if got:
            j = got[-1]
            assert math.isclose(o[0], 10.0 * j + (t - 0.1 * j)), (t, j)
    fates = ch.message_fates([k * 0.1 for k in range(20)], 2.0)
    assert fates["messages_lost"] == sum(lost[:20])
    assert fates["messages_lost"] + fates["messages_delivered"] == 20
    out_all, _ = _channel_outputs(CommParams(loss_probability=1.0), times)
    assert np.allclose(out_all[:, 2], load_scenario("paper-circle").system.payload_mass * 9.81)


def test_fault_injecting_nmpc_marks_failures_deterministically():
    @dataclasses.dataclass
    class P:
        t0: float
        success: bool = True
        status: str = "ok"
        solve_time_s: float = 0.01

    class Fake(NmpcInterface):
        dt = 0.1
        n_lambda = 6
        max_horizon = 20
        input_delay = 0.25
        committed_stages = 2
        cable_lag = "lag"

        def reference_admissible(self, t, horizon):
            return t < 1.0

        def solve_request(self, request):
            return P(request.t)

        def solve(self, t, x0, horizon=None, **kw):
            return P(t)

    f = SolverFaultParams(failure_probability=0.5, t_start=1.0)
    a = FaultInjectingNmpc(Fake(), f, seed=1)
    res = [a.solve_request(SolveRequest(t=k * 0.1, x0=None, horizon=20)).success for k in range(60)]
    assert all(res[:10])  # before t_start
    assert 10 < res[10:].count(False) < 40
    b = FaultInjectingNmpc(Fake(), f, seed=1)
    assert [b.solve_request(SolveRequest(t=k * 0.1, x0=None, horizon=20)).success for k in range(60)] == res
    c = FaultInjectingNmpc(Fake(), f, seed=1)
    assert [c.solve(k * 0.1, None).success for k in range(60)] == res  # direct callers see the same
    # The interface the event-triggered system reads is the wrapped NMPC's, not the defaults.
    assert isinstance(a, NmpcInterface)
    assert (a.dt, a.max_horizon, a.n_lambda, a.input_delay, a.committed_stages, a.cable_lag) == (
        0.1, 20, 6, 0.25, 2, "lag")
    assert a.reference_admissible(0.5, 20) and not a.reference_admissible(1.5, 20)
    slow = FaultInjectingNmpc(Fake(), SolverFaultParams(time_limit=0.005), seed=0)
    slow = slow.solve_request(SolveRequest(t=0.0, x0=None, horizon=20))
    assert not slow.success and slow.status.startswith("time limit")


# --------------------------------------------------------------------------- closed loop (geometric)


def _check_common(s):
    for k in ("payload_position_rmse_m", "payload_position_max_error_m", "slack_events",
              "thrust_saturation_fraction", "nmpc_failures", "messages_sent", "messages_lost"):
        assert s[k] is not None, k
    assert s["completed"] and s["finite"], s["stopped_because"]
    assert math.isfinite(s["payload_position_rmse_m"]) and math.isfinite(s["payload_position_max_error_m"])


@pytest.fixture(scope="module")
def baseline():
    return simulate("paper-circle", "geometric", 9.0).summary


def test_wind_gust_stays_within_bound(baseline):
    scen = load_scenario("wind-gust")
    s = simulate(scen, "geometric", 9.0).summary
    _check_common(s)
    f = s["faults"]
    assert f["active"] == ["wind"] and f["wind"]["peak_force_logged_n"] == pytest.approx(0.5, rel=1e-3)
    static = scen.wind.amplitude / (scen.controller.kp * scen.system.payload_mass)
    assert 0.5 * static <= f["wind"]["max_error_m"] <= 1.1 * static + 0.02, (f["wind"]["max_error_m"], static)
    assert f["final_error_m"] < 0.05  # recovered by t = 9 s (gust over at 6 s)
    assert s["payload_position_max_error_m"] >= baseline["payload_position_max_error_m"]


def test_mass_change_stays_within_bound(baseline):
    scen = load_scenario("mass-change")
    s = simulate(scen, "geometric", 9.0).summary
    _check_common(s)
    mc = s["faults"]["mass_change"]
    sys_ = scen.system
    dm = (scen.mass_change.mass_factor - 1.0) * sys_.payload_mass
    sag = dm * sys_.gravity / (scen.controller.kp * (sys_.payload_mass + sys_.n_quads * sys_.quad_mass))
    assert mc["payload_mass_after_kg"] == pytest.approx(1.3 * 0.232)
    assert mc["max_error_after_m"] <= 1.25 * sag + 0.01, (mc, sag)
    assert abs(s["faults"]["final_error_m"] - sag) <= 0.2 * sag, (s["faults"]["final_error_m"], sag)
    # before the change the run is the fault-free one
    assert s["payload_position_max_error_m"] >= baseline["payload_position_max_error_m"] - 1e-12


def test_thrust_loss_runs_and_reports_the_faulty_quadrotor():
    s = simulate("thrust-loss", "geometric", 7.0).summary
    _check_common(s)
    tl = s["faults"]["thrust_loss"]
    assert tl["quad"] == 0 and tl["limit_n"] == pytest.approx(0.6 * 4.24)
    # 60 % of 4.24 N is less than that quadrotor's hover thrust (3.0 N): it saturates
    assert tl["saturation_fraction"] > 0.5
    assert s["thrust_saturation_fraction"] > 0.0


def test_thrust_loss_is_applied_to_the_plant():
    res = simulate("thrust-loss", "geometric", 6.0)
    tr = res.trajectory
    after = tr["t"] >= 5.0 + 1e-9
    assert np.all(tr["quad_command"][after, 0, 0] <= 0.6 * 4.24 + 1e-12)
    assert np.any(tr["quad_command_raw"][after, 0, 0] > 0.6 * 4.24 + 0.05)


def test_sensor_noise_runs_and_is_seeded():
    a = simulate("sensor-noise", "geometric", 3.0)
    _check_common(a.summary)
    nz = a.summary["faults"]["noise"]
    # Statistical bound. Position noise: 3 independent N(0, σ²) axes, σ = 1 cm, one fresh draw per
    # noise period (the controller's 1/256 s); the 1/64 s log sees n distinct draws (193 over 3 s).
    # R² = mean of |n_p|² over them is σ² χ²(3n) / n: mean 3σ², variance 6σ⁴/n. So R has mean
    # ≈ sqrt(3) σ and (delta method) standard error sqrt(6σ⁴/n) / (2 sqrt(3) σ) = σ / sqrt(2n),
    # relative 1/sqrt(6n) = 2.9 % at n = 193. Bound: 5 standard errors (14.7 %); measured
    # 0.017271 against 0.017321 (-0.29 %, 0.1 standard error).
    sc = load_scenario("sensor-noise")
    rate = sc.noise.rate_hz or sc.controller.rate_hz  # 0: the controllers' rate
    n = np.unique(np.floor(a.trajectory["t"] * rate + 1e-6)).size
    assert nz["position_error_rms_m"] == pytest.approx(math.sqrt(3) * 0.01, rel=5.0 / math.sqrt(6 * n)), n
    b = simulate("sensor-noise", "geometric", 3.0)
    c = simulate(load_scenario("sensor-noise").replace(seed=1), "geometric", 3.0)
    assert np.array_equal(a.trajectory["payload_state"], b.trajectory["payload_state"])
    assert not np.array_equal(a.trajectory["payload_state"], c.trajectory["payload_state"])
    # the allocator and cable controllers use the true state; only the payload controller sees noise
    d = a.trajectory["payload_state_measured"] - a.trajectory["payload_state"]
    assert np.abs(d[:, :3]).max() > 0.005


def test_obstacle_scenario_reports_clearance():
    s = simulate("obstacle", "geometric", 5.0).summary
    _check_common(s)
    # the geometric baseline does not avoid obstacles: it goes through the cylinder at t = 3.75 s
    assert s["min_obstacle_clearance_m"] is not None and s["min_obstacle_clearance_m"] < 0
    assert s["obstacle_collision"] is True


def test_comm_with_geometric_is_reported_as_not_applicable():
    s = simulate("comm-loss", "geometric", 0.5).summary
    _check_common(s)
    assert s["faults"]["comm"]["applies"] is False and s["messages_lost"] == 0


# --------------------------------------------------------------------------- NMPC faults


def test_message_loss_completes_and_counts():
    scen = load_scenario("comm-loss")
    res = simulate(scen, "etnmpc", 1.5, solver="snopt")
    s = res.summary
    _check_common(s)
    assert s["messages_sent"] >= 1
    sent = [r["t"] for r in res.solves if r["success"]]
    assert s["messages_sent"] == len(sent)
    expect = sum(message_lost(scen.comm, scen.seed, t, scen.nmpc.dt) for t in sent)
    assert s["messages_lost"] == expect
    assert s["messages_lost"] + s["messages_delivered"] + s["messages_in_flight"] == s["messages_sent"]


def test_solver_failures_keep_the_previous_plan_and_are_counted():
    from drake_etnmpc.diagram import build_diagram
    from drake_etnmpc.simulation import make_simulator

    scen = scenario_from_dict({"name": "sf", "seed": 3,
                               "solver_faults": {"failure_probability": 0.6, "t_start": 0.15}})
    d = build_diagram(scen, "etnmpc", solver="snopt")
    sim = make_simulator(d, scen)
    sim.AdvanceTo(1.2)
    nmpc = d.GetSubsystemByName("nmpc")
    stats = nmpc.get_statistics(sim.get_context())
    rec = stats["solves"]
    fails = [r for r in rec if not r["success"]]
    assert fails and all(r["status"].startswith("injected failure") for r in fails)
    assert stats["nmpc_failures"] == len(fails) and stats["messages_sent"] == len(rec) - len(fails)
    # the plan in use is the last accepted one, and a failure does not reset k_j
    last_ok = [r for r in rec if r["success"]][-1]
    assert nmpc.get_plan(sim.get_context()).t0 == pytest.approx(last_ok["t"])
    for a, b in zip(rec, rec[1:]):
        if not a["success"] and a["steps_since_last"] >= 0:
            assert b["steps_since_last"] == a["steps_since_last"] + (b["step"] - a["step"])


def test_iteration_limit_failures_do_not_stop_the_run():
    scen = scenario_from_dict({"name": "it1", "nmpc": {"max_iterations": 1}})
    s = simulate(scen, "etnmpc", 1.0, solver="snopt").summary
    _check_common(s)
    assert s["nmpc_solves"] >= 5 and s["nmpc_failures"] >= 1
    assert s["messages_sent"] == s["nmpc_solves"] - s["nmpc_failures"]


def test_lossless_channel_in_the_loop_equals_the_direct_connection():
    """[comm] active but with a negligible loss probability (no message lost): same run as without."""
    plain = simulate("paper-circle", "etnmpc", 0.8, solver="snopt")
    scen = scenario_from_dict({"name": "paper-circle", "comm": {"loss_probability": 1e-12}})
    chan = simulate(scen, "etnmpc", 0.8, solver="snopt")
    assert chan.summary["messages_lost"] == 0 and chan.summary["messages_sent"] == plain.summary["messages_sent"]
    for k in ("payload_state", "wrench", "quad_command"):
        assert np.array_equal(chan.trajectory[k], plain.trajectory[k]), k


@pytest.mark.parametrize("name", ["comm-delay", "solver-faults"])
def test_nmpc_fault_builtins_run_to_the_end(name):
    scen = load_scenario(name)
    res = simulate(scen, "etnmpc", 1.5, solver="snopt")
    s = res.summary
    _check_common(s)
    assert s["faults"]["active"] == scen.active_faults()
    if name == "comm-delay":
        sent = [r["t"] for r in res.solves if r["success"]]
        assert s["messages_delivered"] == sum(1 for t in sent if t + 0.2 <= s["duration_s"] + 1e-9)
        assert s["messages_in_flight"] == len(sent) - s["messages_delivered"] and s["messages_lost"] == 0
    else:
        assert s["injected_solver_failures"] == s["nmpc_failures"] - sum(
            1 for r in res.solves if not r["success"] and not r["status"].startswith("injected"))
