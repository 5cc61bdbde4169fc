"""Results of a run: the trajectory arrays, the summary metrics, and saving them.

``SimulationResult.summary`` is the dict written to ``summary.json`` (DESIGN.md
section 5); ``trajectory`` holds the arrays written to ``trajectory.npz``.
Every metric is computed here from the logged arrays, in one place, so the CLI,
``compare`` and the tests read the same numbers.

Metric definitions (all on the logged samples, period ``log_period``):

* position errors: ``|p − p_ref|`` of the payload CoM; ``*_rmse_m`` over the
  whole run and ``payload_position_rmse_after_settle_m`` from ``settle_time_s``
  (2 s) on; attitude error: the geodesic angle of ``R_refᵀ R``.
* ``min_inter_robot_distance_m``: smallest distance between two quadrotors.
* ``min_obstacle_clearance_m``: smallest distance from the payload CoM or a
  quadrotor to an obstacle's surface (cylinders: horizontal distance), minus
  nothing else — the margin is not subtracted; ``null`` without obstacles.
* ``slack_events``: count of taut→slack transitions of any cable in the log.
* ``thrust_saturation_fraction``: share of (sample, quadrotor) pairs whose
  commanded thrust lay outside ``[thrust_min, thrust_max]`` before the plant
  clipped it.
* ``max_cable_length_error_m``: the largest ``|d_i| − l_i`` over the samples
  (a stretched cable), and ``|(|d_i| − l_i)|`` wherever the cable carries tension.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .rotations import quat_error_vector, quat_to_rot
from .scenario import Scenario

__all__ = ["SimulationResult", "compute_summary", "SUMMARY_KEYS"]

SUMMARY_KEYS = (
    "scenario", "controller", "solver", "n_quads", "duration_s", "wall_time_s", "realtime_factor",
    "payload_position_rmse_m", "payload_position_max_error_m", "payload_attitude_rmse_rad",
    "nmpc_solves", "nmpc_failures", "solve_time_ms", "messages_sent", "min_inter_robot_distance_m",
    "min_obstacle_clearance_m", "min_cable_tension_n", "max_cable_tension_n", "slack_events",
    "thrust_saturation_fraction", "max_cable_length_error_m",
)
SETTLE_TIME_S = 2.0
SLACK_TOL_N = 1e-9


def _stats_ms(times_s) -> dict:
    t = np.asarray(times_s, dtype=float) * 1e3
    if t.size == 0:
        return {"median": None, "p95": None, "max": None}
    return {"median": float(np.median(t)), "p95": float(np.percentile(t, 95)), "max": float(t.max())}


def _finite_or_none(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def compute_summary(scenario: Scenario, traj: dict, *, controller: str, solver: str | None,
                    wall_time_s: float, extra: dict | None = None) -> dict:
    """The summary.json dict from the trajectory arrays (see the module docstring)."""
    sys = scenario.system
    t = traj["t"]
    x = traj["payload_state"]
    ref = traj["payload_reference"]
    quads = traj["quad_state"]
    ten = traj["cable_tension"]
    T = t.shape[0]
    duration = float(t[-1] - t[0]) if T > 1 else 0.0

    err = np.linalg.norm(x[:, :3] - ref[:, :3], axis=1) if T else np.zeros(0)
    att = 2.0 * np.linalg.norm(quat_error_vector(x[:, 3:7], ref[:, 3:7], exact=True), axis=1) if T else err
    settle = t >= t[0] + SETTLE_TIME_S if T else np.zeros(0, bool)

    def rmse(e):
        return float(np.sqrt(np.mean(e**2))) if e.size else None

    # Inter-robot distances.
    p = quads[..., :3]
    n = p.shape[1]
    iu, ju = np.triu_indices(n, 1)
    dist = np.linalg.norm(p[:, iu] - p[:, ju], axis=-1) if T else np.zeros((0, 1))

    # Obstacles (payload CoM and every quadrotor).
    clearance = None
    if scenario.obstacles and T:
        pts = np.concatenate([x[:, None, :3], p], axis=1)
        c = []
        for o in scenario.obstacles:
            ctr = np.asarray(o.center, float)
            if o.kind == "cylinder":
                d = np.linalg.norm(pts[..., :2] - ctr[:2], axis=-1)
            else:
                d = np.linalg.norm(pts - ctr, axis=-1)
            c.append((d - o.radius).min())
        clearance = float(min(c))

    # Cable lengths.
    if T:
        RL = quat_to_rot(x[:, 3:7])
        a = x[:, None, :3] + np.einsum("tij,nj->tni", RL, sys.attachments)
        stretch = np.linalg.norm(p - a, axis=-1) - sys.cable_lengths
        taut = ten > SLACK_TOL_N
        len_err = float(max(np.max(stretch), np.max(np.abs(stretch[taut]), initial=0.0), 0.0))
        slack = ~taut
        slack_events = int(np.sum(slack[1:] & ~slack[:-1]))
    else:
        len_err, slack_events = None, 0

    raw = traj.get("quad_command_raw")
    if raw is not None and raw.size:
        f = raw[..., 0]
        sat = float(np.mean((f > sys.thrust_max + 1e-9) | (f < sys.thrust_min - 1e-9)))
    else:
        sat = None

    solve_times = traj.get("solve_time_s", np.zeros(0))
    summary = {
        "scenario": scenario.name,
        "controller": controller,
        "solver": solver,
        "n_quads": sys.n_quads,
        "duration_s": duration,
        "wall_time_s": float(wall_time_s),
        "realtime_factor": float(duration / wall_time_s) if wall_time_s > 0 else None,
        "payload_position_rmse_m": rmse(err),
        "payload_position_rmse_after_settle_m": rmse(err[settle]),
        "settle_time_s": SETTLE_TIME_S,
        "payload_position_max_error_m": float(err.max()) if T else None,
        "payload_position_max_error_after_settle_m": float(err[settle].max()) if settle.any() else None,
        "payload_attitude_rmse_rad": rmse(att),
        "nmpc_solves": int(len(solve_times)),
        "nmpc_failures": 0,
        "solve_time_ms": _stats_ms(solve_times),
        "messages_sent": 0,
        "min_inter_robot_distance_m": float(dist.min()) if dist.size else None,
        "min_obstacle_clearance_m": clearance,
        "min_cable_tension_n": float(ten.min()) if T else None,
        "max_cable_tension_n": float(ten.max()) if T else None,
        "slack_events": slack_events,
        "thrust_saturation_fraction": sat,
        "max_cable_length_error_m": len_err,
        "finite": bool(np.all(np.isfinite(x)) and np.all(np.isfinite(quads))),
    }
    if extra:
        summary.update(extra)
    return summary


@dataclass
class SimulationResult:
    """What :func:`drake_etnmpc.simulate` returns.

    Attributes:
        scenario: the scenario that was run.
        summary: the summary.json dict.
        trajectory: the trajectory.npz arrays (``t``, ``payload_state``, ...).
        solves: per-solve records of an NMPC run (dicts), empty otherwise.
    """

    scenario: Scenario
    summary: dict
    trajectory: dict
    solves: list = field(default_factory=list)

    def save(self, out_dir, *, figures: bool = True) -> Path:
        """Write ``summary.json``, ``trajectory.npz`` and (optionally) the figures to ``out_dir``."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps(_jsonable(self.summary), indent=2) + "\n")
        np.savez_compressed(out / "trajectory.npz", **self.trajectory)
        (out / "scenario.toml").write_text(self.scenario.to_toml())
        if figures:
            from .plots import save_run_figures

            save_run_figures(self, out)
        return out


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, (np.floating, float)):
        return _finite_or_none(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v
