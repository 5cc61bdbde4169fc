"""Fill numba's on-disk cache of the package's kernels once, while the xdist workers start.

Without it, on a fresh checkout each worker compiles every kernel itself where a test first
needs it (measured: about 150 s of CPU over the suite, the same machine code twice).
tests/conftest.py starts ``python -m tests.kernel_cache GROUP`` for both groups at once, one
process each (about 30 s of compilation each, unloaded): the team's kernels, and the robust
variant's estimator. Each worker waits for the team's before its first test, and for the
estimator's before a test whose name says robust or estimator (:func:`wait_until_warm`); the
others run meanwhile. Where the cache is already filled this only loads it. Which kernels
exist: :mod:`drake_etnmpc.core.compiled`.
"""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

GROUPS = ("team", "estimator")
ROOT = Path(__file__).resolve().parents[1]
#: Set in the xdist workers' environment by tests/conftest.py: a directory in which each group's
#: file appears once its kernels are cached (:func:`wait_until_warm`).
READY_ENV = "DRAKE_ETNMPC_TEST_KERNELS_READY"
#: Words of a test's node id that make it wait for the estimator's kernels.
ESTIMATOR_WORDS = ("robust", "estimator", "offset_free", "ekf")


def warm(group: str) -> None:
    """Build the systems of ``group`` (each compiles or loads its kernels when built) and call
    the kernels that are compiled at first use instead (the NMPC model's, the EKF's propagation).

    ``team``: the plant, the allocator, the cable controllers, the NMPC model (what nearly every
    test needs); ``estimator``: the robust variant's EKF, its compiled steps and the helpers that
    its Python reference (``compiled=False``, which the tests run) calls from Python, and the
    cable-wrench sensor's kernel."""
    from drake_etnmpc.config.loading import load_scenario

    sc = load_scenario("paper-circle")
    if group == "team":
        from drake_etnmpc.control.allocation import TensionAllocator
        from drake_etnmpc.control.cable_controller import QuadrotorCableController
        from drake_etnmpc.nmpc.payload_nmpc import PayloadNmpc
        from drake_etnmpc.plant.cable_plant import CableSuspendedPayloadPlant

        CableSuspendedPayloadPlant(sc.system)
        TensionAllocator(sc.system, sc.nmpc)
        QuadrotorCableController(sc.system, sc.controller, 0)
        model = PayloadNmpc(sc, solver="osqp").model
        K = 2
        model.rot_step(np.tile([1.0, 0, 0, 0, 0, 0, 0], (K, 1)), np.zeros((K, 3)))
        model.stage(np.zeros((K, 3)), np.tile([1.0, 0, 0, 0], (K, 1)), np.zeros((K, model.nu)))
    elif group == "estimator":
        from drake_etnmpc.diagram import estimator_period
        from drake_etnmpc.nmpc.ekf import ERROR_SIZE, ESTIMATE_SIZE, PayloadEkf
        from drake_etnmpc.nmpc.estimator import PayloadEstimator
        from drake_etnmpc.plant.cable_wrench import CableWrenchSensor

        PayloadEstimator(sc.system, sc.estimator, sc.noise, period=estimator_period(sc))
        CableWrenchSensor(sc.system)  # the external estimator's input
        x = np.zeros(ESTIMATE_SIZE)
        x[3] = 1.0  # the estimate between updates (the estimator's outputs): called from Python
        PayloadEkf(sc.system.payload_mass, sc.system.payload_inertia, sc.system.gravity, np.ones(12)).propagate(
            x, np.zeros(6), 1e-3)
        # The helpers that the Python reference (compiled=False, which the tests run) calls from Python.
        ekf = PayloadEkf(sc.system.payload_mass, sc.system.payload_inertia, sc.system.gravity, np.ones(12),
                         compiled=False)
        x, P = ekf.predict(x, np.eye(ERROR_SIZE), np.zeros(6), 1e-3)
        ekf.correct(x, P, x[:13], np.ones(12), False)
    else:
        raise ValueError(f"group {group!r}: one of {', '.join(GROUPS)}")


def start_warm_up(ready: Path) -> list[threading.Thread]:
    """Run :func:`warm` for every group in its own process, at once, each from a thread that
    creates ``ready / group`` when its process has ended (a failure only costs the workers the
    compilation: they compile what they need)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))

    def run(group):
        # The team's kernels hold every worker; the estimator's only the robust tests: it yields
        # the CPU to the team's compilation and the workers' collection (nice 10).
        nice = (lambda: os.nice(10)) if group == "estimator" else None
        try:
            subprocess.run([sys.executable, "-m", "tests.kernel_cache", group], cwd=ROOT, env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=600, preexec_fn=nice)
        except subprocess.TimeoutExpired:
            pass
        finally:
            (ready / group).touch()

    threads = [threading.Thread(target=run, args=(g,), name=f"kernel-cache-{g}", daemon=True) for g in GROUPS]
    for t in threads:
        t.start()
    return threads


def wait_until_warm(group: str, timeout_s: float = 900.0) -> None:
    """In an xdist worker: wait until the controller's warm-up of ``group`` has ended (if it
    started one)."""
    ready = os.environ.get(READY_ENV)
    if not ready:
        return
    deadline = time.monotonic() + timeout_s
    while not (Path(ready) / group).exists() and time.monotonic() < deadline:
        time.sleep(0.2)


if __name__ == "__main__":
    warm(sys.argv[1])
