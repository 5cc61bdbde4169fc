"""Scenarios: the parameter dataclasses (``params``), the schema derived from their fields
(``schema``), TOML in (``loading``) and out (``scenario``), the built-in scenarios.

The names users need are re-exported here; inside the package, modules import from the
defining module.
"""
from drake_etnmpc.config.params import (
    CommParams, ControllerParams, DisturbanceParams, MassChangeParams, MismatchParams, NmpcParams, NoiseParams,
    Obstacle, ReferenceParams, ScenarioError, SimulationParams, SolverFaultParams, SystemParams, ThrustLossParams,
    TriggerParams, WindParams,
)
from drake_etnmpc.config.scenario import Scenario
from drake_etnmpc.config.loading import builtin_scenarios, load_scenario, scenario_from_dict

__all__ = [
    "Scenario", "ScenarioError", "load_scenario", "scenario_from_dict", "builtin_scenarios",
    "SystemParams", "ReferenceParams", "NmpcParams", "TriggerParams", "ControllerParams", "Obstacle",
    "SimulationParams", "DisturbanceParams", "WindParams", "MassChangeParams", "ThrustLossParams", "NoiseParams",
    "CommParams", "SolverFaultParams", "MismatchParams",
]
