"""Faults and uncertainty (issue #7): the scenario keys and the fault systems alone (wind gust,
thrust limiter, measurement noise, mass change in the plant, plan channel, injected solver
failures). The closed-loop runs are in tests/integration/test_faults.py."""
import dataclasses
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.common.value import AbstractValue

from drake_etnmpc import ScenarioError, load_scenario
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


def test_tension_noise_is_seeded_unbiased_held_and_of_the_stated_spread():
    """[noise] tension_std: the load cells' reading, the true tension plus seeded noise held over
    one sample; spread and mean within 5 standard errors of 4000 samples (std: 1/sqrt(2n), 1.1 %)."""
    from drake_etnmpc.faults import TensionNoise

    p = NoiseParams(tension_std=0.05)
    a, b, c = (TensionNoise(p, 4, seed=s, rate_hz=256.0) for s in (3, 3, 4))
    true = np.array([0.5, 0.6, 0.7, 0.8])

    def read(sysm, t):
        ctx = sysm.CreateDefaultContext()
        ctx.SetTime(t)
        sysm.GetInputPort("cable_tensions").FixValue(ctx, true)
        return sysm.GetOutputPort("measured_cable_tensions").Eval(ctx).copy()

    ts = np.arange(4000) / 256.0
    ya = np.array([read(a, t) for t in ts])
    assert np.array_equal(ya[:50], [read(b, t) for t in ts[:50]]) and not np.allclose(ya[:50], [read(c, t) for t in ts[:50]])
    assert np.array_equal(read(a, 1.0), read(a, 1.0 + 0.9 / 256)) and not np.array_equal(read(a, 1.0), read(a, 1.0 + 1 / 256))
    d = ya - true
    assert np.allclose(d.std(axis=0), 0.05, rtol=5 / np.sqrt(2 * 4000))
    assert np.all(np.abs(d.mean(axis=0)) < 5 * 0.05 / np.sqrt(4000))
    assert not NoiseParams(tension_std=0.05).active  # the payload's measurement stays exact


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


# --------------------------------------------------------------------------- NMPC faults
