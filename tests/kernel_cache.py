"""Fill numba's on-disk cache of the package's kernels once, before the xdist workers start.

Without it, on a fresh checkout each worker compiles every kernel itself where a test first
needs it (measured: about 150 s of CPU over the suite, the same machine code twice). tests/conftest.py runs
``python -m tests.kernel_cache GROUP`` for both groups at once, one process each (the plant's
kernels with the controllers' and the NMPC model's; the estimator's), so the compilation
takes the longer group's time on two cores while the workers start and collect; each worker
waits for it before its first test and then loads the machine code. Where it is
already cached this only loads it. Which kernels exist: :mod:`drake_etnmpc.core.compiled`.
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
#: Set in the xdist workers' environment by tests/conftest.py: a file that exists once the
#: cache is filled (:func:`wait_until_warm`).
READY_ENV = "DRAKE_ETNMPC_TEST_KERNELS_READY"


def warm(group: str) -> None:
    """Build the systems of ``group`` (each compiles or loads its kernels when built) and call
    the kernels that are compiled at first use instead (the NMPC model's, the EKF's propagation).

    ``team``: the plant, the allocator, the cable controllers, the NMPC model, and the EKF's
    helpers that its Python reference (``compiled=False``, which the tests run) calls from Python;
    ``estimator``: the robust variant's compiled EKF steps (the longest to compile: a process of
    their own)."""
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
        from drake_etnmpc.nmpc.ekf import ESTIMATE_SIZE, ERROR_SIZE, PayloadEkf

        ekf = PayloadEkf(sc.system.payload_mass, sc.system.payload_inertia, sc.system.gravity, np.ones(12),
                         compiled=False)
        x = np.zeros(ESTIMATE_SIZE)
        x[3] = 1.0
        x, P = ekf.predict(x, np.eye(ERROR_SIZE), np.zeros(6), 1e-3)
        ekf.correct(x, P, x[:13], np.ones(12), False)
    elif group == "estimator":
        from drake_etnmpc.diagram import estimator_period
        from drake_etnmpc.nmpc.ekf import ESTIMATE_SIZE, PayloadEkf
        from drake_etnmpc.nmpc.estimator import PayloadEstimator

        PayloadEstimator(sc.system, sc.estimator, sc.noise, period=estimator_period(sc))
        x = np.zeros(ESTIMATE_SIZE)
        x[3] = 1.0  # the estimate between updates (the estimator's outputs): called from Python
        PayloadEkf(sc.system.payload_mass, sc.system.payload_inertia, sc.system.gravity, np.ones(12)).propagate(
            x, np.zeros(6), 1e-3)
    else:
        raise ValueError(f"group {group!r}: one of {', '.join(GROUPS)}")


def start_warm_up(ready: Path) -> threading.Thread:
    """:func:`warm_in_parallel` in a background thread that creates the file ``ready`` when done."""
    def run():
        try:
            warm_in_parallel()
        finally:
            ready.touch()

    thread = threading.Thread(target=run, name="kernel-cache-warm-up", daemon=True)
    thread.start()
    return thread


def warm_in_parallel(timeout_s: float = 600.0) -> list[str]:
    """Run :func:`warm` for every group in its own process, at once; the groups that failed,
    each with the tail of its stderr (a failure only costs the workers the compilation)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    procs = {g: subprocess.Popen([sys.executable, "-m", "tests.kernel_cache", g], cwd=ROOT, env=env,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for g in GROUPS}
    failed = []
    for g, p in procs.items():
        try:
            _, err = p.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            _, err = p.communicate()
        if p.returncode != 0:
            failed.append(f"{g}: {err.strip().splitlines()[-1] if err.strip() else p.returncode}")
    return failed


if __name__ == "__main__":
    warm(sys.argv[1])


def wait_until_warm(timeout_s: float = 900.0) -> None:
    """In an xdist worker: wait until the controller's warm-up has finished (if it started one)."""
    ready = os.environ.get(READY_ENV)
    if not ready:
        return
    deadline = time.monotonic() + timeout_s
    while not Path(ready).exists() and time.monotonic() < deadline:
        time.sleep(0.2)
