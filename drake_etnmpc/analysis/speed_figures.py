"""The speed figures of docs/speed.md in one call (``drake-etnmpc bench --figures``).

Every figure is a ratio against an anchor measured in the same call, because this machine's
speed drifts by up to 3x between hours:

* ``osqp_vs_casadi_sqp``: the real-time SQP solve (OSQP, N = 4, horizon 20, median of the
  warm-started solves of :func:`~drake_etnmpc.analysis.bench.nmpc_benchmark`) over CasADi's SQP
  (qrqp) on the same OCP (the anchor script's warm median);
* ``snopt_vs_casadi_ipopt``, ``ipopt_vs_casadi_ipopt``: the full NLP over CasADi + IPOPT;
* ``osqp_growth_4_to_16``: the OSQP solve with 16 quadrotors over 4 (target: linear in N);
* ``closed_loop``: the 15 s real-time factor of the geometric controller and of the ET-NMPC
  (medium trigger, OSQP) over the package at ``baseline_rev``
  (:func:`~drake_etnmpc.analysis.loop_bench.closed_loop_benchmark`, fresh worker processes).

The anchors are ``casadi_payload_ocp.py`` in ``anchors`` (an optional dependency: the ``bench``
extra installs casadi); when casadi or the script is missing, the ratio is None and
``missing`` says why. The anchor's OCP and measurement loop are the script's own (its
``build`` and ``circle_ref``, ten warm-started solves), timed here in CPU time as well. Solve
times are medians of process CPU time, every process pinned to the same core; the ratios use
CPU time, which other users' load moves least (wall medians are reported beside it).
"""
from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from drake_etnmpc.analysis.bench import nmpc_benchmark

__all__ = ["speed_figures", "run_anchor", "figure_ratio", "default_anchor_dir", "TARGETS"]

#: The issue's targets (docs/speed.md): ratio upper bounds, and the closed loop's lower bound.
TARGETS = {"osqp_vs_casadi_sqp": 0.15, "snopt_vs_casadi_ipopt": 0.5, "ipopt_vs_casadi_ipopt": 0.5,
           "osqp_growth_4_to_16": 4.0, "closed_loop_speedup": 2.0}

ANCHOR_SCRIPT = "casadi_payload_ocp.py"


def default_anchor_dir() -> Path | None:
    """``../shared/anchors`` of the working directory's parents, if one exists."""
    for base in [Path.cwd(), *Path.cwd().parents]:
        d = base / "shared" / "anchors"
        if (d / ANCHOR_SCRIPT).is_file():
            return d
    return None


def run_anchor(anchors: Path | None, solver: str, horizon: int = 20, cpu: int | None = None) -> dict:
    """One run of the CasADi anchor (``solver``: ``sqp`` or ``ipopt``) in a fresh process pinned to
    ``cpu``: the anchor's own loop (``casadi_payload_ocp.py``'s ``__main__``: ten solves along the
    circle, each warm-started from the last) timed in wall and process CPU time; or
    ``{"missing": why}``."""
    if anchors is None or not (Path(anchors) / ANCHOR_SCRIPT).is_file():
        return {"missing": f"no {ANCHOR_SCRIPT} in {anchors} (give --anchors DIR)"}
    if importlib.util.find_spec("casadi") is None:
        return {"missing": "casadi is not installed (pip install drake_etnmpc[bench])"}
    preexec = None
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        def preexec():
            os.sched_setaffinity(0, {cpu})
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--anchor", str(Path(anchors).resolve()),
                           solver, str(horizon)], capture_output=True, text=True, preexec_fn=preexec, check=False)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr.strip().splitlines() or [f"exit status {proc.returncode}"])[-1]
        return {"missing": f"the anchor failed: {tail}"}
    return json.loads(lines[-1])


def _anchor_main(anchors: str, solver: str, horizon: int) -> dict:
    """The anchor script's measurement loop, timed in wall and CPU time (run in a subprocess)."""
    import numpy as np

    sys.path.insert(0, anchors)
    ocp = importlib.import_module(Path(ANCHOR_SCRIPT).stem)
    dt = 0.1
    opti, X, U, X0, Xref, Fh = ocp.build(N=horizon, dt=dt, solver=solver)
    x0 = np.zeros(13)
    x0[0:3] = [0.9, 0.1, 0.4]
    x0[3] = 1.0
    wall, cpu, sol = [], [], None
    for j in range(10):
        opti.set_value(X0, x0)
        opti.set_value(Xref, ocp.circle_ref(j * 0.2, horizon, dt))
        if sol is None:
            opti.set_initial(X, np.tile(x0[:, None], (1, horizon + 1)))
            opti.set_initial(U, np.tile(np.array(Fh).ravel()[:, None], (1, horizon)))
        else:
            opti.set_initial(X, sol.value(X))
            opti.set_initial(U, sol.value(U))
        w0, c0 = time.perf_counter(), time.process_time()
        sol = opti.solve()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
        x0 = sol.value(X)[:, 2]
    return {"solver": solver, "N": horizon, "cold_s": wall[0], "warm_median_s": float(np.median(wall[1:])),
            "warm_median_cpu_s": float(np.median(cpu[1:])), "cost": float(sol.value(opti.f))}


def figure_ratio(num, den, why_missing: str | None = None) -> dict:
    """``{"value": num / den}``, or ``{"value": None, "missing": why}`` when a side is missing."""
    if why_missing:
        return {"value": None, "missing": why_missing}
    if num is None or den in (None, 0):
        return {"value": None, "missing": "a measurement is missing"}
    return {"value": float(num) / float(den)}


def speed_figures(*, anchors: Path | str | None = None, repeats: int = 40, loop_repeats: int = 3,
                  baseline_rev: str | None = "5299ad4", loop: bool = True, progress=None) -> dict:
    """Measure every figure and its anchor in this call; JSON-ready dict (module docstring).

    Args:
        anchors: the folder of ``casadi_payload_ocp.py`` (default :func:`default_anchor_dir`).
        repeats: warm-started solves per solver and team size.
        loop_repeats: closed-loop runs per configuration.
        baseline_rev: the git revision the closed loop is compared against; None: no loop.
        loop: measure the closed loop.
        progress: ``callable(str)`` told what is being measured (``None``: silent).
    """
    say = progress or (lambda _msg: None)
    anchors = Path(anchors) if anchors is not None else default_anchor_dir()
    cpu = max(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    t0 = time.perf_counter()
    say("anchor: CasADi SQP")
    a_sqp = run_anchor(anchors, "sqp", cpu=cpu)
    say("solves: OSQP, SNOPT, IPOPT, N = 4")
    n4 = nmpc_benchmark("paper-circle", ["osqp", "snopt", "ipopt"], 20, 4, repeats)
    say("anchor: CasADi + IPOPT")
    a_ipopt = run_anchor(anchors, "ipopt", cpu=cpu)
    say("solves: OSQP, N = 16")
    n16 = nmpc_benchmark("paper-circle", ["osqp"], 20, 16, repeats)

    def cpu_ms(res, s):
        return res["solvers"][s]["cpu_time_ms"]["median"]

    def anchor_ms(a):
        return None if "missing" in a else 1e3 * a["warm_median_cpu_s"]

    figures = {
        "osqp_vs_casadi_sqp": figure_ratio(cpu_ms(n4, "osqp"), anchor_ms(a_sqp), a_sqp.get("missing")),
        "snopt_vs_casadi_ipopt": figure_ratio(cpu_ms(n4, "snopt"), anchor_ms(a_ipopt), a_ipopt.get("missing")),
        "ipopt_vs_casadi_ipopt": figure_ratio(cpu_ms(n4, "ipopt"), anchor_ms(a_ipopt), a_ipopt.get("missing")),
        "osqp_growth_4_to_16": figure_ratio(cpu_ms(n16, "osqp"), cpu_ms(n4, "osqp")),
    }
    out = {"anchors_dir": None if anchors is None else str(anchors), "cpu": cpu, "targets": TARGETS,
           "figures": figures,
           "solves_ms": {"n4": {s: {"cpu_median": cpu_ms(n4, s), "wall_median": n4["solvers"][s]["solve_time_ms"]["median"],
                                    "failures": n4["solvers"][s]["failures"]} for s in n4["solvers"]},
                         "n16": {"osqp": {"cpu_median": cpu_ms(n16, "osqp"),
                                          "wall_median": n16["solvers"]["osqp"]["solve_time_ms"]["median"],
                                          "failures": n16["solvers"]["osqp"]["failures"]}}},
           "anchors": {"casadi_sqp": a_sqp, "casadi_ipopt": a_ipopt}}
    if loop and baseline_rev is not None:
        from drake_etnmpc.analysis.loop_bench import closed_loop_benchmark

        et = {"solver": "osqp", "trigger": "medium"}
        configs = {"base/geometric": {"rev": baseline_rev, "controller": "geometric", "options": {}},
                   "geometric": {"controller": "geometric", "options": {}},
                   "base/etnmpc-medium-osqp": {"rev": baseline_rev, "controller": "etnmpc", "options": et},
                   "etnmpc-medium-osqp": {"controller": "etnmpc", "options": et}}
        say(f"closed loop against {baseline_rev}")
        res = closed_loop_benchmark("paper-circle", "geometric", 15.0, repeats=loop_repeats, configs=configs,
                                    baseline="base/geometric", progress=progress)
        c = res["configs"]
        loop_out = {"baseline_rev": baseline_rev, "completed": res["completed"], "runs": {}}
        for label in ("geometric", "etnmpc-medium-osqp"):
            now, base = c.get(label), c.get(f"base/{label}")
            if now is None or base is None:
                continue
            loop_out["runs"][label] = {
                "realtime_factor": now["realtime_factor"], "baseline_realtime_factor": base["realtime_factor"],
                "realtime_factor_cpu": now["realtime_factor_cpu"],
                "baseline_realtime_factor_cpu": base["realtime_factor_cpu"],
                "speedup_wall": base["wall_s"] / now["wall_s"], "speedup_cpu": base["cpu_s"] / now["cpu_s"],
                "nmpc_solves": now["nmpc_solves"], "baseline_nmpc_solves": base["nmpc_solves"],
                "rmse_after_settle_m": now["payload_position_rmse_after_settle_m"],
                "baseline_rmse_after_settle_m": base["payload_position_rmse_after_settle_m"]}
        out["closed_loop"] = loop_out
    out["elapsed_s"] = time.perf_counter() - t0
    return out


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--anchor":
        # Run as a script: drop this file's folder from sys.path (its modules would shadow top-level names).
        here = str(Path(__file__).resolve().parent)
        sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != here]
        print(json.dumps(_anchor_main(sys.argv[2], sys.argv[3], int(sys.argv[4]))))
        sys.exit(0)
    sys.exit("usage: drake-etnmpc bench --figures (this module's --anchor mode is internal)")
