"""Closed-loop speed benchmark: the full diagram under Drake's Simulator, several configurations.

``closed_loop_benchmark()`` runs the closed loop of one scenario (default: the 15 s
geometric run on ``paper-circle``, the geometric controller's speed target) for several
configurations, interleaved repeat by repeat so that the other users' load on the
shared machine hits every configuration alike, and returns for each the median
wall and CPU time of the simulation loop, the real-time factors, the speed-up
against a baseline measured in the same call, and the run's physics metrics
(tracking error, cable length error, tensions), so a speed-up that costs tracking
shows.

A configuration is a set of :func:`~drake_etnmpc.diagram.build_diagram` keyword
options (``{}``: the defaults, what :func:`~drake_etnmpc.simulate` runs), optionally
on the package as it was at a git revision of this repository (``rev``; its tree is
exported with ``git archive`` to a temporary directory), which measures the
before/after of code changes in one call. Every run is a fresh Python process
(the same worker for every configuration), so no run inherits another's caches.

The timed loop is the one of :func:`~drake_etnmpc.simulation.simulate`:
``Simulator.Initialize()`` then ``AdvanceTo(duration)``; diagram
construction and result collection are not timed. ``realtime_factor`` is
``duration / wall`` as in ``summary.json``; ``realtime_factor_cpu`` uses the
process CPU time of the loop (less sensitive to other processes on the machine).

:func:`realtime_benchmark` (``drake-etnmpc bench --loop``) is the event-triggered NMPC's speed report:
the 15 s real-time factor of the periodic NMPC and of every trigger preset per solver,
each run pinned to one CPU, against the geometric controller measured in the same call.

Command line: ``python benchmarks/bench_closed_loop.py`` (JSON on stdout).
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from drake_etnmpc.config.params import SOLVERS, TRIGGER_PRESETS

__all__ = ["DEFAULT_CONFIGS", "closed_loop_benchmark", "realtime_benchmark", "run_once"]

#: Configurations compared by default; ``baseline`` is the reference of the ratios.
#: ``allocation_rate_hz=None`` is the wiring before the cable-command hold: the allocator
#: and the payload controller evaluated at every 256 Hz quadrotor-controller update.
DEFAULT_CONFIGS = {
    "baseline": {"options": {"allocation_rate_hz": None}},
    "default": {"options": {}},
    "hold_128hz": {"options": {"allocation_rate_hz": 128.0}},
}

#: Physics metrics copied from the summary of each run.
_METRICS = (
    "payload_position_rmse_m",
    "payload_position_rmse_after_settle_m",
    "payload_position_max_error_after_settle_m",
    "payload_attitude_rmse_rad",
    "max_cable_length_error_m",
    "min_cable_tension_n",
    "max_cable_tension_n",
    "slack_events",
    "thrust_saturation_fraction",
    "min_inter_robot_distance_m",
)


def run_once(scenario: str = "paper-circle", controller: str = "geometric", duration: float = 15.0,
             options: dict | None = None) -> dict:
    """One timed closed-loop run in this process (the worker of :func:`closed_loop_benchmark`).

    Imports ``drake_etnmpc`` absolutely, so it measures whichever package is first on
    ``sys.path`` (the benchmark points ``PYTHONPATH`` at the tree to measure).

    Args:
        scenario: built-in name or TOML path.
        controller: ``geometric``, ``etnmpc`` or ``periodic-nmpc``.
        duration: simulated time (s).
        options: extra keyword options of ``build_diagram``, and two of the run's own:
            ``trigger`` (a preset name for the scenario's ``[trigger]``) and
            ``single_core`` (pin this process to one CPU first, Linux).

    Returns:
        ``wall_s``, ``cpu_s`` (the timed loop), ``steps`` and ``derivative_evaluations``
        of the integrator, ``steady_rmse_m`` (position RMSE from 5 s on, when the run is
        longer) and the summary metrics of ``_METRICS``.
    """
    import time

    import numpy as np

    from drake_etnmpc.diagram import build_diagram, payload_controller_of
    from drake_etnmpc.simulation import collect_trajectory, make_simulator, prepare_scenario
    try:
        from drake_etnmpc.simulation import log_final_sample
    except ImportError:  # a baseline revision from before it
        def log_final_sample(diagram, context):
            diagram.ForcedPublish(context)
    try:
        from drake_etnmpc.analysis.results import compute_summary
    except ImportError:  # a baseline revision from before the sub-package layout
        from drake_etnmpc.results import compute_summary

    options = dict(options or {})
    trigger = options.pop("trigger", None)
    if options.pop("single_core", False) and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})
    sc = prepare_scenario(scenario, trigger=trigger)
    diagram = build_diagram(sc, controller, **options)
    simulator = make_simulator(diagram, sc)
    context = simulator.get_mutable_context()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    cpu = time.process_time() - cpu0
    wall = time.perf_counter() - wall0
    log_final_sample(diagram, context)
    traj = collect_trajectory(diagram, context, sc)
    summary = compute_summary(sc, traj, controller=controller, solver=None, wall_time_s=wall, extra={})
    integ = simulator.get_integrator()
    out = {"wall_s": wall, "cpu_s": cpu, "steps": int(integ.get_num_steps_taken()),
           "derivative_evaluations": int(integ.get_num_derivative_evaluations()),
           "nmpc_solves": 0, "nmpc_failures": 0}
    if controller != "geometric":
        ctrl = payload_controller_of(diagram)
        stats = ctrl.get_statistics(ctrl.GetMyContextFromRoot(context))
        out["nmpc_solves"], out["nmpc_failures"] = int(stats["nmpc_solves"]), int(stats["nmpc_failures"])
    err = np.linalg.norm(traj["payload_state"][:, :3] - traj["payload_reference"][:, :3], axis=1)
    late = traj["t"] >= 5.0
    out["steady_rmse_m"] = float(np.sqrt(np.mean(err[late] ** 2))) if late.any() else None
    for k in _METRICS:
        v = summary.get(k)
        out[k] = float(v) if isinstance(v, (int, float, np.floating, np.integer)) else v
    return out


def _export_rev(repo: Path, rev: str, dest: Path) -> Path:
    """The tree of ``rev`` exported under ``dest`` (``git archive``); returns its root."""
    archive = subprocess.run(["git", "-C", str(repo), "archive", rev], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def _worker(pythonpath: Path, scenario: str, controller: str, duration: float, options: dict) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(pythonpath) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    job = json.dumps({"scenario": scenario, "controller": controller, "duration": duration, "options": options})
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker", job], env=env,
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        lines = [line for line in proc.stderr.strip().splitlines() if line.strip()]
        cause = lines[-1] if lines else f"exit status {proc.returncode}"
        raise RuntimeError(f"benchmark worker failed ({controller}, {options}): {cause}\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def closed_loop_benchmark(scenario: str = "paper-circle", controller: str = "geometric", duration: float = 15.0,
                          *, repeats: int = 3, configs: dict | None = None, baseline: str = "baseline",
                          baseline_rev: str | None = None, progress=None) -> dict:
    """Median speed and physics of the closed loop for several configurations, measured together.

    Args:
        scenario: built-in scenario name or TOML path.
        controller: ``geometric`` (default), ``etnmpc`` or ``periodic-nmpc``.
        duration: simulated seconds per run.
        repeats: timed runs per configuration (medians reported); the configurations
            alternate within each repeat.
        configs: ``{label: {"options": {...}, "rev": "<git rev>" (optional), "controller":
            ... (optional, default ``controller``)}}``; default :data:`DEFAULT_CONFIGS`.
        baseline: label of the configuration the ratios are taken against.
        baseline_rev: when given, a configuration ``"rev:<baseline_rev>"`` (the package
            at that git revision with its defaults) is added and becomes the baseline.
        progress: ``callable(str)`` told about every finished run (``None``: silent).

    Returns:
        A JSON-able dict: the settings, and per configuration ``wall_s`` / ``cpu_s``
        (medians and all samples), ``realtime_factor`` (duration / median wall),
        ``realtime_factor_cpu``, ``speedup_wall`` / ``speedup_cpu`` (baseline median over
        this median), integrator step counts and the physics metrics of the first run.
        Ctrl-C stops the runs: ``completed`` is then false and only the configurations
        with a finished run are reported, from the runs they have.
    """
    configs = dict(DEFAULT_CONFIGS if configs is None else configs)
    if baseline_rev is not None:
        baseline = f"rev:{baseline_rev}"
        configs = {baseline: {"options": {}, "rev": baseline_rev}, **configs}
    if baseline not in configs:
        raise ValueError(f"baseline {baseline!r} is not one of the configurations {sorted(configs)}")
    here = Path(__file__).resolve().parents[1]  # the tree this module belongs to
    samples: dict[str, list[dict]] = {k: [] for k in configs}
    with tempfile.TemporaryDirectory(prefix="loop_bench_") as tmp:
        paths = {}
        for label, cfg in configs.items():
            rev = cfg.get("rev")
            if rev is None:
                paths[label] = here
            else:
                dest = Path(tmp) / rev.replace("/", "_")
                if not dest.exists():
                    dest.mkdir()
                    _export_rev(here, rev, dest)
                paths[label] = dest
        total, done = repeats * len(configs), 0
        completed = True
        try:
            for _ in range(repeats):
                for label, cfg in configs.items():
                    samples[label].append(_worker(paths[label], scenario, cfg.get("controller", controller),
                                                  duration, cfg.get("options", {})))
                    done += 1
                    if progress is not None:
                        progress(f"[{done}/{total}] {label}: {duration / samples[label][-1]['wall_s']:.2f}x real time")
        except KeyboardInterrupt:  # Ctrl-C: report the runs that finished
            completed = False

    def med(label, key):
        return statistics.median(s[key] for s in samples[label])

    out = {"scenario": scenario, "controller": controller, "duration_s": duration, "repeats": repeats,
           "baseline": baseline, "completed": completed, "runs_done": done, "configs": {}}
    for label, cfg in configs.items():
        if not samples[label]:
            continue
        first = samples[label][0]
        wall, cpu = med(label, "wall_s"), med(label, "cpu_s")
        entry = {
            "controller": cfg.get("controller", controller),
            "options": cfg.get("options", {}),
            "rev": cfg.get("rev"),
            "wall_s": wall,
            "cpu_s": cpu,
            "wall_samples_s": [s["wall_s"] for s in samples[label]],
            "cpu_samples_s": [s["cpu_s"] for s in samples[label]],
            "realtime_factor": duration / wall,
            "realtime_factor_cpu": duration / cpu,
            "speedup_wall": med(baseline, "wall_s") / wall if samples[baseline] else None,
            "speedup_cpu": med(baseline, "cpu_s") / cpu if samples[baseline] else None,
        }
        for k, v in first.items():
            if k not in ("wall_s", "cpu_s"):
                entry[k] = v
        out["configs"][label] = entry
    return out


def realtime_benchmark(scenario: str = "paper-circle", solvers=SOLVERS,
                       duration: float = 15.0, *, repeats: int = 3, presets=tuple(TRIGGER_PRESETS),
                       single_core: bool = True, progress=None) -> dict:
    """The closed loop's real-time factor per solver: periodic NMPC and every trigger preset.

    The event-triggered NMPC's speed report, measured by :func:`closed_loop_benchmark`: every run is a fresh
    worker process, pinned to one CPU when ``single_core``; per repeat the runs alternate
    (the geometric controller, then per solver the periodic NMPC and the presets), so that
    load from other processes hits them alike. Reported per run: the
    medians of wall and CPU time, ``realtime_factor`` (duration / median wall),
    ``realtime_factor_cpu``, ``relative_to_geometric`` (this run's real-time factor over
    the geometric controller's, measured in the same call: the share of the lower layers),
    solves, failures and the RMSE after 2 s of the first repeat.

    Args:
        scenario: built-in name or TOML path.
        solvers: NMPC solvers to time.
        duration: simulated seconds per run.
        repeats: timed runs per configuration (medians reported).
        presets: trigger presets of the event-triggered runs.
        single_core: pin every worker to one CPU (Linux).
        progress: ``callable(str)`` told about every finished run (``None``: silent).
    """
    configs = {"geometric": {"controller": "geometric", "options": {"single_core": single_core}}}
    for solver in solvers:
        configs[f"{solver}/periodic-nmpc"] = {"controller": "periodic-nmpc",
                                              "options": {"solver": solver, "single_core": single_core}}
        for preset in presets:
            configs[f"{solver}/etnmpc-{preset}"] = {
                "controller": "etnmpc", "options": {"solver": solver, "trigger": preset, "single_core": single_core}}
    res = closed_loop_benchmark(scenario, "geometric", duration, repeats=repeats, configs=configs,
                                baseline="geometric", progress=progress)
    out = {"scenario": scenario, "duration_s": duration, "repeats": repeats, "single_core": single_core,
           "baseline": "geometric", "completed": res["completed"], "runs": {}}
    for label, e in res["configs"].items():
        out["runs"][label] = {
            "controller": e["controller"],
            "solver": e["options"].get("solver"),
            "trigger": e["options"].get("trigger"),
            **{k: e[k] for k in ("wall_s", "cpu_s", "wall_samples_s", "realtime_factor", "realtime_factor_cpu")},
            "relative_to_geometric": e["speedup_wall"],
            **{k: e[k] for k in ("nmpc_solves", "nmpc_failures", "payload_position_rmse_after_settle_m")},
        }
    return out


def _main_worker(job: str) -> int:
    # Run as a script: drop this file's own directory (the package folder) from sys.path
    # so its modules cannot shadow top-level names; drake_etnmpc comes from PYTHONPATH.
    here = str(Path(__file__).resolve().parent)
    sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != here]
    args = json.loads(job)
    print(json.dumps(run_once(args["scenario"], args["controller"], args["duration"], args["options"])))
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        sys.exit(_main_worker(sys.argv[2]))
    sys.exit("usage: python benchmarks/bench_closed_loop.py (this module's --worker mode is internal)")
