"""The suite's layout, its ``slow`` marker and the closed-loop runs that several tests read.

``tests/unit``: pure functions and single systems. ``tests/integration``: closed loops, CLI
subprocesses, the notebook, sweeps; the hook below marks every test there ``slow``, so
``pytest -m "not slow"`` is the quick subset.

``closed_loop_runs`` simulates a run the first time a test asks for it and keeps it for the
session (tests/runs.py, with the xdist groups of the tests that share runs).
"""
from __future__ import annotations

import os
import resource
import time
from pathlib import Path

import pytest

from drake_etnmpc.config.loading import load_scenario, scenario_from_dict
from tests.runs import ClosedLoopRuns

INTEGRATION = Path(__file__).resolve().parent / "integration"

# The NMPC's cable-lag model in place of the input delay (``[nmpc]`` keys; paper-circle otherwise).
CABLE_LAG_NMPC = {"input_delay": 0.0, "cable_lag_wn": 9.8, "cable_lag_zeta": 0.785, "cable_lag_tau": 0.067,
                  "terminal_scale": 30.0}


def pytest_addoption(parser):
    parser.addoption("--cpu-durations", type=int, default=None, metavar="N",
                     help="list the N tests that used the most CPU time (this process and its "
                          "subprocesses, setup + call + teardown) and each worker's total")


def pytest_configure(config):
    # The xdist controller (workers carry ``workerinput``; ``-n 0`` starts none): numba's kernel
    # cache is filled once while the workers start (tests/kernel_cache.py), not by each worker.
    if getattr(config.option, "numprocesses", None) and not hasattr(config, "workerinput"):
        import tempfile

        from tests import kernel_cache

        ready = Path(tempfile.mkdtemp(prefix="drake-etnmpc-kernels-"))
        os.environ[kernel_cache.READY_ENV] = str(ready)  # the workers inherit it
        config.stash[_WARM_UP] = kernel_cache.start_warm_up(ready)


def pytest_unconfigure(config):
    if _WARM_UP in config.stash:
        import shutil

        from tests import kernel_cache

        for thread in config.stash[_WARM_UP]:
            thread.join(timeout=60)
        shutil.rmtree(os.environ.pop(kernel_cache.READY_ENV), ignore_errors=True)


_WARM_UP = pytest.StashKey[object]()


@pytest.fixture(scope="session", autouse=True)
def _team_kernels_cached():
    """In a worker: the controller's warm-up of the team's kernels has ended before the first test."""
    from tests.kernel_cache import wait_until_warm

    wait_until_warm("team")


@pytest.fixture(autouse=True)
def _estimator_kernels_cached(request):
    """... and of the estimator's before a test named for the robust variant's estimator."""
    from tests.kernel_cache import ESTIMATOR_WORDS, wait_until_warm

    if any(word in request.node.nodeid for word in ESTIMATOR_WORDS):
        wait_until_warm("estimator")


def _cpu_seconds():
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    start = _cpu_seconds()
    item.stash[_CPU_START] = start
    yield


_CPU_START = pytest.StashKey[float]()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    if call.when == "teardown" and _CPU_START in item.stash:
        outcome.get_result().user_properties.append(("cpu_s", _cpu_seconds() - item.stash[_CPU_START]))


def pytest_runtest_logreport(report):
    if report.when == "teardown":
        cpu = dict(report.user_properties).get("cpu_s")
        if cpu is not None:
            worker = getattr(getattr(report, "node", None), "gateway", None)
            _CPU_TIMES.append((cpu, report.nodeid, getattr(worker, "id", "main")))


_CPU_TIMES = []


def pytest_terminal_summary(terminalreporter, config):
    n = config.getoption("--cpu-durations")
    if n is None or not _CPU_TIMES:
        return
    tr = terminalreporter
    tr.write_sep("=", f"{min(n, len(_CPU_TIMES))} tests using the most CPU time")
    for cpu, nodeid, worker in sorted(_CPU_TIMES, reverse=True)[:n]:
        tr.write_line(f"{cpu:8.2f}s {worker:>5} {nodeid}")
    totals = {}
    for cpu, _, worker in _CPU_TIMES:
        totals[worker] = totals.get(worker, 0.0) + cpu
    tr.write_line("CPU per worker (tests only): " + ", ".join(f"{w} {t:.1f}s" for w, t in sorted(totals.items()))
                  + f"; all {sum(totals.values()):.1f}s")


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
