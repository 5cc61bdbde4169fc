"""The whole diagram as built: named subsystems, exported ports, its default context is the run's
start, the cable-command hold where asked for, the disturbance source, graphs up to date.
Driving it is in tests/integration/test_diagram.py."""
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from drake_etnmpc import build_diagram, load_scenario
from drake_etnmpc.analysis.diagram_export import diagram_dot
from drake_etnmpc.config.loading import scenario_from_dict
from drake_etnmpc.config.params import DisturbanceParams
from drake_etnmpc.diagram import DisturbanceSource, initial_state

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("controller", ["etnmpc", "periodic-nmpc", "geometric"])
def test_named_systems_and_exported_ports(controller):
    sc = load_scenario("paper-circle")
    d = build_diagram(sc, controller)
    names = {s.get_name() for s in d.GetSystems()}
    expected = {"plant", "reference", "allocator"} | {f"quad_{i}_controller" for i in range(4)}
    expected.add("payload_controller" if controller == "geometric" else "nmpc")
    assert expected <= names
    assert d.num_input_ports() == 1 and d.get_input_port(0).get_name() == "payload_disturbance"
    assert d.get_input_port(0).size() == 6
    outs = {d.get_output_port(i).get_name(): d.get_output_port(i).size() for i in range(d.num_output_ports())}
    assert outs == {"payload_state": 13, "payload_reference": 13, "cable_tensions": 4}


@pytest.mark.parametrize("scenario", [
    load_scenario("paper-circle"),
    load_scenario("triangle-3"),
    scenario_from_dict({"reference": {"yaw": 0.7}, "mismatch": {"attachment_offsets": [[0.02, -0.01, 0.0]] * 4}}),
], ids=["paper-circle", "triangle-3", "yaw-mismatch"])
@pytest.mark.parametrize("controller", ["etnmpc", "geometric"])
def test_default_context_is_the_runs_start(scenario, controller):
    """``diagram.CreateDefaultContext()`` holds the scenario's initial state in the plant (not
    the plant's own default, hover at the origin): payload at rest at the reference's start,
    quadrotors above the plant's true attachment points."""
    d = build_diagram(scenario, controller)
    ctx = d.CreateDefaultContext()
    plant = d.GetSubsystemByName("plant")
    x = plant.GetMyContextFromRoot(ctx).get_continuous_state_vector().CopyToVector()
    np.testing.assert_array_equal(x, initial_state(scenario))
    np.testing.assert_array_equal(d.GetOutputPort("payload_state").Eval(ctx)[:3],
                                  d.GetOutputPort("payload_reference").Eval(ctx)[:3])


@pytest.mark.parametrize("controller", ["etnmpc", "periodic-nmpc", "geometric"])
def test_dot_names_every_subsystem(controller):
    sc = load_scenario("paper-circle")
    dot = diagram_dot(sc, controller)
    d = build_diagram(sc, controller)
    for s in d.GetSystems():
        assert s.get_name() in dot


@pytest.mark.parametrize("controller", ["etnmpc", "periodic-nmpc", "geometric"])
def test_exported_diagrams_are_up_to_date(controller):
    """diagrams/<controller>.dot must equal a fresh export (run `drake-etnmpc diagram --controller C`)."""
    path = ROOT / "diagrams" / f"{controller}.dot"
    assert path.is_file(), f"{path} missing: run drake-etnmpc diagram --controller {controller} --out diagrams"
    fresh = diagram_dot(load_scenario("paper-circle"), controller)
    assert path.read_text() == fresh, f"{path} is out of date: run drake-etnmpc diagram --controller {controller}"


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


def _sources(diagram, system_name):
    """``{input port name: "source system.output port"}`` of the subsystem ``system_name``."""
    return {s_in.get_input_port(i).get_name(): f"{s_out.get_name()}.{s_out.get_output_port(o).get_name()}"
            for (s_in, i), (s_out, o) in diagram.connection_map().items() if s_in.get_name() == system_name}


@pytest.mark.parametrize("scenario", ["sensor-noise", "mocap-noise"])
@pytest.mark.parametrize("controller", ["etnmpc", "periodic-nmpc"])
def test_robust_nmpc_and_trigger_read_the_estimate_not_the_measurement(scenario, controller):
    """With ``[nmpc] robust`` the NMPC (its solves and its trigger read ``payload_state``) is fed
    the estimator's estimate, and the estimator the measurement and the NMPC's expected wrench;
    without it the NMPC reads the measurement and there is no estimator."""
    sc = load_scenario(scenario)
    robust = build_diagram(sc.replace(nmpc=dataclasses.replace(sc.nmpc, robust=True)), controller, solver="osqp")
    assert _sources(robust, "nmpc") == {"payload_state": "estimator.payload_estimate",
                                        "estimate_std": "estimator.estimate_std",
                                        "disturbance_estimate": "estimator.disturbance_estimate"}
    assert _sources(robust, "estimator") == {"measurement": "payload_measurement.measured_payload_state",
                                             "wrench": "nmpc.expected_wrench"}
    # The external estimator: the same measurement, the cables' wrench and jerks as the plant delivers them.
    assert _sources(robust, "external_estimator") == {
        "measurement": "payload_measurement.measured_payload_state", "wrench": "cable_wrench_sensor.cable_wrench",
        "impulse": "plant.cable_impulse"}
    assert _sources(robust, "cable_wrench_sensor") == {
        "cable_tensions": "plant.cable_tensions", "payload_state": "plant.payload_state",
        **{f"quad_{i}_state": f"plant.quad_{i}_state" for i in range(sc.n_quads)}}
    assert "tension_measurement" not in {s.get_name() for s in robust.GetSystems()}
    loaded = sc.replace(noise=dataclasses.replace(sc.noise, tension_std=0.05), nmpc=dataclasses.replace(sc.nmpc, robust=True))
    noisy = build_diagram(loaded, controller, solver="osqp")  # [noise] tension_std: the load cells' noise
    assert _sources(noisy, "cable_wrench_sensor")["cable_tensions"] == "tension_measurement.measured_cable_tensions"
    assert _sources(noisy, "tension_measurement") == {"cable_tensions": "plant.cable_tensions"}
    plain = build_diagram(sc, controller, solver="osqp")
    assert _sources(plain, "nmpc") == {"payload_state": "payload_measurement.measured_payload_state"}
    assert {"estimator", "external_estimator", "cable_wrench_sensor"}.isdisjoint(
        s.get_name() for s in plain.GetSystems())
