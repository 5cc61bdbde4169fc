"""Driving the whole diagram: through its exported disturbance port, as the README shows
(build_diagram, make_simulator, AdvanceTo) and with a plain Simulator and the context accuracy."""
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_etnmpc import build_diagram, load_scenario, make_simulator, simulate
from drake_etnmpc.diagram import initial_state


def test_plain_simulator_with_disturbance_port():
    """A caller drives the diagram through its exported port with a plain Simulator."""
    sc = load_scenario("hover")
    d = build_diagram(sc, "geometric")
    sim = make_simulator(d, sc)
    ctx = sim.get_mutable_context()
    d.GetInputPort("payload_disturbance").FixValue(ctx, np.array([0.3, 0, 0, 0, 0, 0]))
    sim.AdvanceTo(3.0)
    x = d.GetOutputPort("payload_state").Eval(ctx)
    ref = d.GetOutputPort("payload_reference").Eval(ctx)
    # A 0.3 N push along +x displaces the payload along +x, but boundedly.
    dx = x[0] - ref[0]
    assert 0.0 < dx < 0.2, dx
    assert np.all(d.GetOutputPort("cable_tensions").Eval(ctx) > 0)



def _steps_of_fixed_rk2(T, h, other_event_periods=()):
    """Steps fixed-step RK2 at ``h`` takes over ``[0, T]`` when it also stops at the multiples of
    ``other_event_periods`` (the NMPC's 0.1 s): the distinct boundaries in ``(0, T]``."""
    times = {round(k * h, 9) for k in range(1, int(round(T / h)) + 1)}
    for p in other_event_periods:
        times |= {round(k * p, 9) for k in range(1, int(T / p + 1e-9) + 1)}
    return len(times)



@pytest.mark.parametrize("controller", ["geometric", "etnmpc"])
def test_driving_the_diagram_as_the_readme_shows_is_simulate(controller):
    """The README's Python example: ``build_diagram``'s Diagram, ``make_simulator``, ``AdvanceTo(T)``.
    Its ``log_payload_state`` logger holds ``simulate()``'s payload trajectory (the same samples,
    positions to 1e-9 m), and it got there in simulate's steps: fixed-step RK2 at the
    controllers' 1/256 s (and the NMPC's 0.1 s events), no cable event, from the scenario's start."""
    sc = load_scenario("paper-circle")
    T = 1.5
    diagram = build_diagram(sc, controller)
    simulator = make_simulator(diagram, sc)
    simulator.AdvanceTo(T)
    log = diagram.GetSubsystemByName("log_payload_state").FindLog(simulator.get_context())
    res = simulate(sc, controller, T)
    np.testing.assert_array_equal(log.sample_times(), res.trajectory["t"])
    assert np.abs(log.data().T[:, :3] - res.trajectory["payload_state"][:, :3]).max() <= 1e-9
    nmpc_periods = (sc.nmpc.dt,) if controller == "etnmpc" else ()
    h = 1.0 / sc.controller.rate_hz
    assert simulator.get_integrator().get_num_steps_taken() == _steps_of_fixed_rk2(T, h, nmpc_periods)
    plant = diagram.GetSubsystemByName("plant")
    assert plant.slack_count(plant.GetMyContextFromRoot(simulator.get_context())) == 0



def test_a_plain_simulator_runs_it_with_the_context_accuracy():
    """``Simulator(diagram)`` (Drake's default error-controlled RK3) starts at the scenario's start,
    and the README's one line more, the context accuracy, is what the plant's witness functions
    need: without it the first cable event (hover, the payload pushed up by its own weight: its
    cables go slack within milliseconds) stops the run with Drake's message; with it the run goes
    through the slack and taut events. On paper-circle (cables taut) it follows ``simulate()``'s
    fixed-step run to a tenth of a millimetre, the integration agreement of
    ``tests/test_integration_accuracy.py``."""
    sc = load_scenario("hover")
    push = np.array([0.0, 0.0, 2.0 * sc.system.payload_mass * sc.system.gravity, 0.0, 0.0, 0.0])
    for accuracy in (None, 1e-3):
        d = build_diagram(sc, "geometric")
        simulator = Simulator(d)
        ctx = simulator.get_mutable_context()
        if accuracy is not None:
            ctx.SetAccuracy(accuracy)
        d.GetInputPort("payload_disturbance").FixValue(ctx, push)
        if accuracy is None:
            with pytest.raises(RuntimeError, match="accuracy is not set in the context"):
                simulator.AdvanceTo(1.0)
            continue
        simulator.AdvanceTo(1.0)
        plant = d.GetSubsystemByName("plant")
        pctx = plant.GetMyContextFromRoot(ctx)
        assert plant.slack_count(pctx) >= 1 and plant.impulse_count(pctx) >= 1
    sc = load_scenario("paper-circle")
    d = build_diagram(sc, "geometric")
    simulator = Simulator(d)
    simulator.get_mutable_context().SetAccuracy(1e-3)
    simulator.AdvanceTo(1.5)
    log = d.GetSubsystemByName("log_payload_state").FindLog(simulator.get_context())
    np.testing.assert_array_equal(log.data()[:, 0], initial_state(sc)[:13])
    res = simulate(sc, "geometric", 1.5)
    np.testing.assert_array_equal(log.sample_times(), res.trajectory["t"])
    assert np.abs(log.data().T[:, :3] - res.trajectory["payload_state"][:, :3]).max() < 1e-4
