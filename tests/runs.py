"""Closed-loop runs that several tests read, simulated once per session (tests/conftest.py's
``closed_loop_runs`` fixture), and the xdist groups of the tests that share them.

Under pytest-xdist every worker has its own session: tests that read the same runs carry the
same ``xdist_group`` mark (pyproject.toml sets ``--dist loadgroup``), so they run on one worker
and each run is simulated once in the whole suite.
"""
from __future__ import annotations

import copy
import json
from collections.abc import Mapping

import numpy as np
import pytest

from drake_etnmpc.analysis.results import SimulationResult
from drake_etnmpc.config.loading import load_scenario, scenario_from_dict
from drake_etnmpc.simulation import simulate

# paper-circle's 15 s OSQP (and SNOPT) NMPC runs: test_closed_loop_nmpc, test_solver_agreement,
# test_closed_loop_reference (its medium OSQP entry).
PAPER_CIRCLE_15S = pytest.mark.xdist_group("paper-circle-15s")


class ClosedLoopRuns:
    """``simulate(scenario, controller, duration, **options)`` once per session and arguments.

    ``scenario`` is a built-in scenario's name or a scenario tree (the dict ``scenario_from_dict``
    takes). Each call returns a fresh ``SimulationResult`` around the stored run: its summary and
    solve records are copies, its trajectory arrays read-only, so no test changes what another reads.
    """

    def __init__(self):
        self._done = {}

    def __call__(self, scenario, controller, duration, **options):
        key = (json.dumps(scenario, sort_keys=True), controller, float(duration), tuple(sorted(options.items())))
        if key not in self._done:
            scen = load_scenario(scenario) if isinstance(scenario, str) else scenario_from_dict(copy.deepcopy(scenario))
            res = simulate(scen, controller, duration, **options)
            for a in res.trajectory.values():
                if isinstance(a, np.ndarray):
                    a.flags.writeable = False
            self._done[key] = res
        res = self._done[key]
        return SimulationResult(res.scenario, copy.deepcopy(res.summary), res.trajectory, copy.deepcopy(res.solves))

    def summary(self, scenario, controller, duration, **options) -> dict:
        """The run's summary with ``solve_records``: (time, horizon, constrained) of every solve."""
        res = self(scenario, controller, duration, **options)
        return {**res.summary, "solve_records": [(r["t"], r["horizon"], r["constrained"]) for r in res.solves]}


class RunSet(Mapping):
    """Summaries by label (``periodic`` or a preset, + a suffix), each simulated on first use
    through the session's ``closed_loop_runs``."""

    def __init__(self, runs, specs):
        self.runs, self.specs = runs, specs  # specs: label -> (scenario, controller, duration, options)

    def __getitem__(self, label):
        scenario, controller, duration, options = self.specs[label]
        return self.runs.summary(scenario, controller, duration, **options)

    def __iter__(self):
        return iter(self.specs)

    def __len__(self):
        return len(self.specs)
