"""Rates and fast paths of the closed loop (issue #3): the cable-command hold, the
one-time reference, the cached constant disturbance, and the closed-loop benchmark."""
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from drake_etnmpc import build_diagram, load_scenario
from drake_etnmpc.control.allocation import CABLE_COMMAND_SIZE, CableCommandHold
from drake_etnmpc.diagram import DisturbanceSource
from drake_etnmpc.control.reference import make_reference
from drake_etnmpc.config.params import DisturbanceParams, ReferenceParams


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


def test_diagram_wires_the_hold():
    sc = load_scenario("paper-circle")
    d = build_diagram(sc, "geometric")
    assert d.HasSubsystemNamed("cable_command_hold")
    assert d.GetSubsystemByName("cable_command_hold").period == 1.0 / 64.0
    d2 = build_diagram(sc, "geometric", allocation_rate_hz=None)
    assert not d2.HasSubsystemNamed("cable_command_hold")
    # NMPC plans are held at nmpc.dt already: no hold unless asked for.
    assert not build_diagram(sc, "etnmpc").HasSubsystemNamed("cable_command_hold")
    assert build_diagram(sc, "etnmpc", allocation_rate_hz=128.0).GetSubsystemByName("cable_command_hold").period == 1.0 / 128.0


@pytest.mark.parametrize("kind", ["circle", "rectangle", "hover"])
def test_one_time_reference_equals_batched(kind):
    ref = make_reference(ReferenceParams(kind=kind, period=15.0))
    fields = ("position", "velocity", "acceleration", "jerk", "quaternion", "omega", "alpha")
    for t in np.linspace(0.0, 20.0, 41):
        one, many = ref.evaluate(t), ref.evaluate_many([t])
        for f in fields:
            np.testing.assert_allclose(getattr(one, f), getattr(many, f)[0], atol=1e-14, rtol=0)
        np.testing.assert_allclose(ref.state(t), many.state()[0], atol=1e-14, rtol=0)


@pytest.mark.parametrize("params, expected", [
    (DisturbanceParams(), [0.0, 0.0, 0.0]),
    (DisturbanceParams(force=(0.5, 0.0, 0.0)), [0.5, 0.5, 0.5]),
    (DisturbanceParams(force=(0.5, 0.0, 0.0), t_start=1.0, t_end=2.0), [0.0, 0.5, 0.0]),
])
def test_disturbance_source_in_time_and_with_external(params, expected):
    ds = DisturbanceSource(params)
    ctx = ds.CreateDefaultContext()
    port = ds.GetOutputPort("payload_disturbance")
    for t, e in zip((0.5, 1.5, 2.5), expected):
        ctx.SetTime(t)
        assert port.Eval(ctx)[0] == pytest.approx(e)
    ds.GetInputPort("external").FixValue(ctx, [0.1, 0.0, 0.0, 0.0, 0.0, 0.2])
    for t, e in zip((0.5, 1.5, 2.5), expected):
        ctx.SetTime(t)
        np.testing.assert_allclose(port.Eval(ctx), [e + 0.1, 0.0, 0.0, 0.0, 0.0, 0.2])


def test_closed_loop_benchmark_reports_medians_and_ratios():
    from drake_etnmpc.analysis.loop_bench import closed_loop_benchmark

    configs = {"baseline": {"options": {"allocation_rate_hz": None}}, "default": {"options": {}}}
    r = closed_loop_benchmark("hover", "geometric", 0.25, repeats=1, configs=configs)
    assert r["baseline"] == "baseline" and set(r["configs"]) == {"baseline", "default"}
    for v in r["configs"].values():
        assert v["wall_s"] > 0 and v["realtime_factor"] == pytest.approx(0.25 / v["wall_s"])
        assert v["steps"] >= 64 and v["max_cable_length_error_m"] < 1e-4
    assert r["configs"]["baseline"]["speedup_wall"] == pytest.approx(1.0)
