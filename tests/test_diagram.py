"""The whole diagram: named subsystems, exported ports, a plain Simulator drives it, graphs up to date."""
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_etnmpc import build_diagram, load_scenario
from drake_etnmpc.analysis.diagram_export import diagram_dot
from drake_etnmpc.simulation import make_simulator

ROOT = Path(__file__).resolve().parents[1]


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
