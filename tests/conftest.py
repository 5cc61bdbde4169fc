"""The suite's layout, its ``slow`` marker and the closed-loop runs that several tests read.

``tests/unit``: pure functions and single systems. ``tests/integration``: closed loops, CLI
subprocesses, the notebook, sweeps; the hook below marks every test there ``slow``, so
``pytest -m "not slow"`` is the quick subset.

``closed_loop_runs`` simulates a run the first time a test asks for it and keeps it for the
session (tests/runs.py, with the xdist groups of the tests that share runs).
"""
from __future__ import annotations

from pathlib import Path

import pytest

from drake_etnmpc.config.loading import load_scenario, scenario_from_dict
from tests.runs import ClosedLoopRuns

INTEGRATION = Path(__file__).resolve().parent / "integration"

# The NMPC's cable-lag model in place of the input delay (``[nmpc]`` keys; paper-circle otherwise).
CABLE_LAG_NMPC = {"input_delay": 0.0, "cable_lag_wn": 9.8, "cable_lag_zeta": 0.785, "cable_lag_tau": 0.067,
                  "terminal_scale": 30.0}


@pytest.hookimpl(tryfirst=True)  # before -m selects on the marker
def pytest_collection_modifyitems(config, items):
    for item in items:
        if INTEGRATION in Path(item.path).resolve().parents:
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def closed_loop_runs():
    return ClosedLoopRuns()


@pytest.fixture
def cable_lag_nmpc():
    """The ``[nmpc]`` keys of the cable-lag model (a copy for each test to extend)."""
    return dict(CABLE_LAG_NMPC)


@pytest.fixture(scope="session")
def lag_circle():
    """paper-circle with the NMPC's cable-lag model instead of the input delay."""
    return scenario_from_dict({"nmpc": dict(CABLE_LAG_NMPC)})


@pytest.fixture(scope="session")
def circle():
    """The paper-circle scenario (a frozen dataclass: shared safely)."""
    return load_scenario("paper-circle")


@pytest.fixture(scope="session")
def obstacle():
    """The obstacle scenario: paper-circle with a cylinder on the circle."""
    return load_scenario("obstacle")
