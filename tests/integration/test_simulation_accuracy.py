"""The default fixed-step integration against error-controlled RK3 (``[simulation] accuracy``).

``simulate`` integrates with fixed-step RK2 at the quadrotor controllers' period (1/256 s);
``[simulation] accuracy > 0`` switches to error-controlled RK3. The same closed loop under both
must agree to well below the tracking errors the results report (mm), so that the default step
does not shape them; and the scenario key must reach the simulator.
"""
import numpy as np
import pytest

from drake_etnmpc import load_scenario, simulate
from drake_etnmpc.diagram import build_diagram
from drake_etnmpc.config.params import ScenarioError
from drake_etnmpc.config.loading import scenario_from_dict
from drake_etnmpc.simulation import make_simulator


def _with_accuracy(accuracy):
    d = load_scenario("paper-circle").to_dict()
    d["simulation"] = dict(d.get("simulation", {}), accuracy=accuracy)
    return scenario_from_dict(d)


def test_accuracy_selects_the_integrator():
    fixed = make_simulator(build_diagram(load_scenario("paper-circle"), "geometric"), load_scenario("paper-circle"))
    assert fixed.get_integrator().get_fixed_step_mode()
    sc = _with_accuracy(1e-6)
    ec = make_simulator(build_diagram(sc, "geometric"), sc)
    assert not ec.get_integrator().get_fixed_step_mode()
    assert ec.get_integrator().get_target_accuracy() == pytest.approx(1e-6)


def test_negative_accuracy_is_refused():
    with pytest.raises(ScenarioError, match="accuracy"):
        _with_accuracy(-1e-3)


def test_fixed_step_matches_error_controlled_rk3():
    # Geometric controller, 3 s of the start transient (the payload accelerates from rest to
    # 0.42 m/s, the cables swing): the largest payload position difference over the run
    # between the default and RK3 at 1e-7.
    a = simulate(load_scenario("paper-circle"), "geometric", 3.0)
    b = simulate(_with_accuracy(1e-7), "geometric", 3.0)
    ta, tb = a.trajectory["t"], b.trajectory["t"]
    assert np.allclose(ta, tb)
    dx = np.abs(a.trajectory["payload_state"][:, :3] - b.trajectory["payload_state"][:, :3]).max()
    # The controllers sample the state at the same instants in both runs, so what differs is
    # the integration error. RK3 at 1e-5 ... 1e-8 agrees with itself to 1e-8 m, so this is the
    # fixed step's own error: measured 4.15e-5 m (against the 5.8 cm tracking error here and
    # 0.3-1.6 mm for the NMPC after 2 s). The bound is a tenth of a millimetre.
    assert dx < 1e-4, dx
    assert b.summary["max_cable_length_error_m"] < a.summary["max_cable_length_error_m"]
