"""drake_etnmpc: event-triggered NMPC for cable-suspended payload transport, as a Drake diagram.

Public interface (DESIGN.md section 5)::

    from drake_etnmpc import load_scenario, build_diagram, simulate
    scenario = load_scenario("paper-circle")
    result = simulate(scenario, controller="etnmpc", duration=15.0)
    result.summary; result.save("out/")

The same run driven as a Drake diagram::

    from drake_etnmpc import make_simulator
    diagram = build_diagram(scenario, controller="etnmpc")
    simulator = make_simulator(diagram, scenario)
    simulator.AdvanceTo(15.0)
"""
from drake_etnmpc.config.params import ScenarioError
from drake_etnmpc.config.scenario import Scenario
from drake_etnmpc.config.loading import load_scenario

__all__ = ["Scenario", "ScenarioError", "load_scenario", "build_diagram", "make_simulator", "simulate"]
__version__ = "0.1.0"


def __getattr__(name):
    # Drake-heavy modules load on first use so `import drake_etnmpc` stays cheap.
    if name == "build_diagram":
        from drake_etnmpc.diagram import build_diagram

        return build_diagram
    if name == "simulate":
        from drake_etnmpc.simulation import simulate

        return simulate
    if name == "make_simulator":
        from drake_etnmpc.simulation import make_simulator

        return make_simulator
    raise AttributeError(f"module 'drake_etnmpc' has no attribute {name!r}")
