"""NMPC solve-time benchmark (``drake-etnmpc bench``).

:func:`nmpc_benchmark` times a closed-loop-like sequence of warm-started
solves along the scenario's reference: after a first (cold) solve at
``t = 0`` every next solve starts ``dt`` later from the previous plan's next
state plus a small seeded perturbation (so the solver sees a new problem each
time, as in closed loop, not the same problem repeated). The first solve and
the program build are reported separately.

Solve times are wall times of :meth:`PayloadNmpc.solve` (updates of the
program and warm start included). With ``single_core`` the process is
pinned to one CPU while it runs (Linux), and the result says which.
"""
from __future__ import annotations

import os
import time
from typing import Iterable

import numpy as np

from drake_etnmpc.nmpc.payload_nmpc import PayloadNmpc
from drake_etnmpc.core.rotations import quat_from_axis_angle, quat_multiply, quat_normalize
from drake_etnmpc.config.params import SOLVERS, polygon_attachments
from drake_etnmpc.config.scenario import Scenario
from drake_etnmpc.config.loading import load_scenario, scenario_from_dict

__all__ = ["nmpc_benchmark", "team_variant", "perturb_state", "DEFAULT_PERTURBATION"]

#: Standard deviations of the per-step perturbation: position (m), attitude
#: (rad, rotation vector), velocity (m/s), angular velocity (rad/s).
DEFAULT_PERTURBATION = {"position": 2e-3, "attitude": 2e-3, "velocity": 5e-3, "angular_velocity": 1e-2}


def team_variant(scenario: Scenario, n_quads: int) -> tuple[Scenario, dict]:
    """The scenario with ``n_quads`` cables on a regular polygon (same payload).

    The polygon's radius is the scenario's largest attachment radius, enlarged
    if needed so that neighbouring quadrotors (cables vertical) are at least
    1.2 ``separation_min`` apart; ``separation_max`` is raised when the
    polygon's diameter plus 0.2 m exceeds it. Returns the scenario and a dict
    of what was changed.
    """
    sysp = scenario.system
    if n_quads == sysp.n_quads:
        return scenario, {}
    nm = scenario.nmpc
    r_xy = float(np.max(np.linalg.norm(sysp.attachments[:, :2], axis=1)))
    z = float(np.mean(sysp.attachments[:, 2]))
    radius = max(r_xy, 1.2 * nm.separation_min / (2.0 * np.sin(np.pi / n_quads)))
    att = polygon_attachments(n_quads, radius, z, phase=np.pi / n_quads if n_quads == 4 else 0.0)
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in scenario.raw.items()}
    raw["cables"] = {"attachments": att.tolist(), "lengths": [float(sysp.cable_lengths[0])] * n_quads}
    changes = {"attachment_radius_m": round(float(radius), 4)}
    d_max = round(float(2.0 * radius + 0.2), 4)
    if d_max > nm.separation_max:
        raw["nmpc"] = {**raw.get("nmpc", {}), "separation_max": d_max}
        changes["separation_max_m"] = d_max
    raw["name"] = f"{scenario.name}-{n_quads}q"
    return scenario_from_dict(raw), changes


def perturb_state(x: np.ndarray, rng: np.random.Generator, sd: dict) -> np.ndarray:
    """``x`` (13) moved by seeded normal noise of standard deviations ``sd`` (keys as
    :data:`DEFAULT_PERTURBATION`; the attitude as a rotation vector)."""
    y = x.copy()
    y[0:3] += rng.normal(scale=sd["position"], size=3)
    y[3:7] = quat_normalize(quat_multiply(y[3:7], quat_from_axis_angle(rng.normal(scale=sd["attitude"], size=3))))
    y[7:10] += rng.normal(scale=sd["velocity"], size=3)
    y[10:13] += rng.normal(scale=sd["angular_velocity"], size=3)
    return y


def _stats(values) -> dict:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return {"median": None, "p95": None, "max": None}
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def _bench_one(scenario: Scenario, solver: str, horizon: int, repeats: int, seed: int, sd: dict,
               options: dict | None) -> dict:
    t0 = time.perf_counter()
    nmpc = PayloadNmpc(scenario, solver=solver, horizon=horizon, solver_options=options)
    nmpc.program(horizon)
    build_s = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    dt = nmpc.dt
    x = perturb_state(nmpc.reference.state(0.0), rng, sd)
    first = nmpc.solve(0.0, x)
    times, cpu, iters, costs, viol = [], [], [], [], []
    failures = 0
    statuses: dict[str, int] = {}
    plan = first
    for k in range(1, repeats + 1):
        x = perturb_state(plan.states[1], rng, sd)
        c0 = time.process_time()
        plan = nmpc.solve(k * dt, x)
        cpu.append((time.process_time() - c0) * 1e3)
        times.append(plan.solve_time_s * 1e3)
        iters.append(plan.iterations)
        costs.append(plan.cost)
        viol.append(plan.max_violation)
        if not plan.success:
            failures += 1
            key = plan.status.split(";")[0][:60]
            statuses[key] = statuses.get(key, 0) + 1
    it = np.asarray(iters, dtype=float)
    return {
        "build_time_ms": build_s * 1e3,
        "first_solve_ms": first.solve_time_s * 1e3,
        "first_solve_success": bool(first.success),
        "solve_time_ms": _stats(times),
        "cpu_time_ms": _stats(cpu),
        "iterations": {"median": float(np.median(it)) if it.size else None,
                       "max": float(it.max()) if it.size else None},
        "failures": failures,
        "failure_status": statuses,
        "cost_median": float(np.nanmedian(costs)) if costs else None,
        "max_violation": float(np.nanmax(viol)) if viol else None,
    }


def nmpc_benchmark(scenario: Scenario | str | None = None, solver: str | Iterable[str] | None = None,
                   horizon: int | None = None, n_quads: int | None = None, repeats: int = 50, *,
                   seed: int = 0, perturbation: dict | None = None, single_core: bool = True,
                   solver_options: dict | None = None) -> dict:
    """Benchmark warm-started NMPC solves along the reference.

    Args:
        scenario: a :class:`Scenario`, a scenario name/path, or None for
            ``paper-circle``.
        solver: ``"snopt"``, ``"ipopt"``, ``"osqp"``, a list of them, or
            None / ``"all"`` for all three.
        horizon: steps (default the scenario's ``nmpc.horizon``).
        n_quads: team size; when it differs from the scenario's, the cables
            are placed on a regular polygon (see :func:`team_variant`).
        repeats: number of timed warm-started solves (after one cold solve).
        seed: seed of the perturbations.
        perturbation: standard deviations, keys as :data:`DEFAULT_PERTURBATION`.
        single_core: pin the process to one CPU while benchmarking (Linux).
        solver_options: optional ``{solver: {option: value}}`` passed to
            :class:`PayloadNmpc`.

    Returns:
        A JSON-ready dict: ``scenario, n_quads, horizon, dt, repeats, seed,
        perturbation, cpu, scenario_changes`` and ``solvers`` mapping each
        solver to ``build_time_ms, first_solve_ms, first_solve_success,
        solve_time_ms {median, p95, max} (wall), cpu_time_ms (process CPU time,
        less sensitive to other load on the machine), iterations {median, max}, failures,
        failure_status, cost_median, max_violation``.
    """
    if scenario is None:
        scenario = load_scenario("paper-circle")
    elif not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    if solver is None or solver == "all":
        solvers = list(SOLVERS)
    elif isinstance(solver, str):
        solvers = [solver]
    else:
        solvers = list(solver)
    for s in solvers:
        if s not in SOLVERS:
            raise ValueError(f"solver {s!r}: must be one of {', '.join(SOLVERS)}")
    changes = {}
    if n_quads is not None and n_quads != scenario.system.n_quads:
        scenario, changes = team_variant(scenario, int(n_quads))
    horizon = int(horizon if horizon is not None else scenario.nmpc.horizon)
    if horizon < 1:
        raise ValueError(f"horizon {horizon}: must be at least 1")
    if repeats < 1:
        raise ValueError(f"repeats {repeats}: must be at least 1")
    sd = {**DEFAULT_PERTURBATION, **(perturbation or {})}

    old_affinity = None
    cpu = None
    if single_core and hasattr(os, "sched_setaffinity"):
        old_affinity = os.sched_getaffinity(0)
        cpu = max(old_affinity)
        os.sched_setaffinity(0, {cpu})
    try:
        results = {s: _bench_one(scenario, s, horizon, repeats, seed, sd, (solver_options or {}).get(s))
                   for s in solvers}
    finally:
        if old_affinity is not None:
            os.sched_setaffinity(0, old_affinity)
    return {
        "scenario": scenario.name,
        "n_quads": scenario.system.n_quads,
        "horizon": horizon,
        "dt": scenario.nmpc.dt,
        "repeats": repeats,
        "seed": seed,
        "perturbation": sd,
        "cpu": cpu,
        "scenario_changes": changes,
        "solvers": results,
    }
