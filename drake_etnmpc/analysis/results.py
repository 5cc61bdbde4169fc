"""Results of a run: the trajectory arrays, the summary metrics, and saving them.

``SimulationResult.summary`` is the dict written to ``summary.json`` (DESIGN.md
section 5); ``trajectory`` holds the arrays written to ``trajectory.npz``.
Every metric is computed here from the logged arrays, in one place, so the CLI,
``compare`` and the tests read the same numbers.

Metric definitions (all on the logged samples, period ``log_period``):

* ``duration_s``: the last sample's time less the first's, rounded to 1e-9 s.
* position errors: ``|p − p_ref|`` of the payload CoM; ``*_rmse_m`` over the
  whole run and ``payload_position_rmse_after_settle_m`` from ``settle_time_s``
  (2 s) on; attitude error: the geodesic angle of ``R_refᵀ R``.
* ``min_inter_robot_distance_m``: smallest distance between two quadrotors.
* ``min_obstacle_clearance_m``: smallest distance from the payload CoM or a
  quadrotor to an obstacle's surface (cylinders: horizontal distance), minus
  nothing else — the margin is not subtracted; ``null`` without obstacles.
  ``obstacle_collision``: that clearance is negative (``null`` without obstacles).
* ``slack_events``: count of taut→slack transitions of any cable in the log.
* ``cable_slack_events_exact``, ``cable_jerks``: the plant's own counts of taut→slack and
  slack→taut events (its witness functions), which also see episodes shorter than a log
  sample (set by :func:`~drake_etnmpc.simulation.simulate`).
* ``thrust_saturation_fraction``: share of (sample, quadrotor) pairs whose
  commanded thrust lay outside ``[thrust_min, thrust_max]`` before the plant
  clipped it; the upper limit is the *effective* one, so a ``[thrust_loss]``
  quadrotor counts against ``fraction · thrust_max`` in its window.
* ``max_cable_length_error_m``: the largest ``|d_i| − l_i`` over the samples
  (a stretched cable), and ``|(|d_i| − l_i)|`` wherever the cable carries tension.
  Cable geometry is the plant's true one (``scenario.plant_system()``).
* ``messages_lost`` (0 without ``[comm]``), and with ``[comm]``
  ``messages_delivered`` / ``messages_in_flight`` (see :mod:`drake_etnmpc.faults`).
* ``faults``: ``{"active": [...]}`` and, when a fault is active, its outcome
  (see :func:`fault_metrics`).
* ``finite``: every logged payload and quadrotor state, cable tension and command is
  finite (no NaN/inf).
* ``robust``: ``null`` unless the robust variant ran (``[nmpc] robust``); then
  :func:`robust_metrics` (the estimator's errors against the truth, its final disturbance
  estimate and the external estimator's, the trigger's threshold count).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drake_etnmpc.core.plain import jsonable
from drake_etnmpc.core.rotations import quat_error_vector, quat_to_rot
from drake_etnmpc.config.scenario import Scenario

__all__ = ["SimulationResult", "compute_summary", "fault_metrics", "robust_metrics", "SUMMARY_KEYS"]

SUMMARY_KEYS = (
    "scenario", "controller", "solver", "n_quads", "duration_s", "wall_time_s", "realtime_factor",
    "payload_position_rmse_m", "payload_position_max_error_m", "payload_attitude_rmse_rad",
    "nmpc_solves", "nmpc_failures", "solve_time_ms", "messages_sent", "min_inter_robot_distance_m",
    "min_obstacle_clearance_m", "min_cable_tension_n", "max_cable_tension_n", "slack_events",
    "thrust_saturation_fraction", "max_cable_length_error_m",
)
SETTLE_TIME_S = 2.0
#: ``duration_s`` is rounded to this many decimals (1 ns).
DURATION_DIGITS = 9
SLACK_TOL_N = 1e-9
#: After a gust ends, errors this long (s) still count as the gust's.
GUST_RECOVERY_S = 2.0
#: ``final_error_m`` averages the error over the last this many seconds.
FINAL_WINDOW_S = 1.0


def _stats_ms(times_s) -> dict:
    t = np.asarray(times_s, dtype=float) * 1e3
    if t.size == 0:
        return {"median": None, "p95": None, "max": None}
    return {"median": float(np.median(t)), "p95": float(np.percentile(t, 95)), "max": float(t.max())}


#: Logged arrays that ``finite`` covers: the states, the tensions and every command.
_FINITE_KEYS = ("payload_state", "quad_state", "cable_tension", "quad_command", "quad_command_raw", "wrench")


def _finite_or_none(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def compute_summary(scenario: Scenario, traj: dict, *, controller: str, solver: str | None,
                    wall_time_s: float, extra: dict | None = None) -> dict:
    """The summary.json dict from the trajectory arrays (see the module docstring)."""
    sys = scenario.plant_system()  # the true team (cable geometry)
    t = traj["t"]
    x = traj["payload_state"]
    ref = traj["payload_reference"]
    quads = traj["quad_state"]
    ten = traj["cable_tension"]
    T = t.shape[0]
    # The sample times are sums of steps (14.999999999999963 for 15 s): 1e-9 s is far below any step.
    duration = round(float(t[-1] - t[0]), DURATION_DIGITS) if T > 1 else 0.0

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
        clearance = float(min(o.surface_distance(pts).min() for o in scenario.obstacles))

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
    sat_mask = None
    if raw is not None and raw.size:
        from drake_etnmpc.faults import thrust_limits

        f = raw[..., 0]
        sat_mask = (f > thrust_limits(sys, scenario.thrust_loss, t) + 1e-9) | (f < sys.thrust_min - 1e-9)
        sat = float(np.mean(sat_mask))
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
        "messages_lost": 0,
        "trigger_checks": 0,
        "ancillary_corrections": 0,
        "ancillary_max_correction_n": 0.0,
        "ancillary_limited": 0,
        "min_inter_robot_distance_m": float(dist.min()) if dist.size else None,
        "min_obstacle_clearance_m": clearance,
        "obstacle_collision": (clearance < 0.0) if clearance is not None else None,
        "min_cable_tension_n": float(ten.min()) if T else None,
        "max_cable_tension_n": float(ten.max()) if T else None,
        "slack_events": slack_events,
        "thrust_saturation_fraction": sat,
        "max_cable_length_error_m": len_err,
        "finite": bool(all(np.all(np.isfinite(traj[k])) for k in _FINITE_KEYS if k in traj)),
        "faults": fault_metrics(scenario, traj, err, sat_mask, controller=controller),
    }
    if extra:
        summary.update(extra)
    return summary


def _window_stats(t, err, t0: float, t1: float = math.inf) -> tuple:
    m = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
    if not m.any():
        return None, None
    e = err[m]
    return float(e.max()), float(np.sqrt(np.mean(e**2)))


def fault_metrics(scenario: Scenario, traj: dict, err: np.ndarray, sat_mask: np.ndarray | None, *,
                  controller: str | None = None) -> dict:
    """The ``faults`` entry of the summary.

    ``active``: the active fault sections. With any active: ``onset_s`` (the
    earliest fault start; 0 for noise, comm and mismatch, which act all run),
    ``payload_position_max_error_after_onset_m`` and ``..._rmse_after_onset_m``,
    ``final_error_m`` (mean position error over the last second) and per fault:

    * ``wind``: ``peak_force_n``, ``t_start``, ``t_end``, ``max_error_m`` over the
      gust and ``GUST_RECOVERY_S`` after it, ``peak_force_logged_n``;
    * ``mass_change``: ``time``, ``mass_factor``, ``payload_mass_after_kg``,
      ``max_error_after_m``, ``rmse_after_m``;
    * ``thrust_loss``: ``quad``, ``limit_n``, ``t_start``, ``t_end``,
      ``saturation_fraction`` (the faulty quadrotor inside its window),
      ``max_error_after_m``;
    * ``noise``: the standard deviations and the realised RMS position /
      velocity measurement errors (from the logged measurement);
    * ``comm``: ``loss_probability``, ``delay_s``, ``applies`` (False for the
      geometric baseline, which sends no plans; the counts are top-level);
    * ``solver_faults``: ``failure_probability``, ``t_start``, ``t_end``, ``time_limit_s``;
    * ``mismatch``: ``payload_mass_factor``, ``max_attachment_offset_m``.
    """
    active = scenario.active_faults()
    out: dict = {"active": active}
    if not active:
        return out
    t = traj["t"]
    if not t.size:
        return out
    starts = {"wind": scenario.wind.t_start, "mass_change": scenario.mass_change.time,
              "thrust_loss": scenario.thrust_loss.t_start, "solver_faults": scenario.solver_faults.t_start}
    onset = float(min(starts.get(k, 0.0) for k in active))
    out["onset_s"] = onset
    mx, rms = _window_stats(t, err, onset)
    out["payload_position_max_error_after_onset_m"] = mx
    out["payload_position_rmse_after_onset_m"] = rms
    out["final_error_m"] = float(np.mean(err[t >= t[-1] - FINAL_WINDOW_S]))
    if "wind" in active:
        w = scenario.wind
        mx, _ = _window_stats(t, err, w.t_start, w.t_end + GUST_RECOVERY_S)
        dist = traj.get("payload_disturbance")
        peak = float(np.linalg.norm(dist[:, :3], axis=1).max()) if dist is not None and dist.size else None
        out["wind"] = {"peak_force_n": w.amplitude, "direction": list(w.direction), "shape": w.shape,
                       "t_start": w.t_start, "t_end": w.t_end, "max_error_m": mx, "peak_force_logged_n": peak}
    if "mass_change" in active:
        mc = scenario.mass_change
        mx, rms = _window_stats(t, err, mc.time)
        out["mass_change"] = {"time": mc.time, "mass_factor": mc.mass_factor, "inertia_factor": mc.inertia_factor,
                              "payload_mass_after_kg": scenario.plant_system().payload_mass * mc.mass_factor,
                              "max_error_after_m": mx, "rmse_after_m": rms}
    if "thrust_loss" in active:
        tl = scenario.thrust_loss
        inside = (t >= tl.t_start - 1e-9) & (t < tl.t_end - 1e-9)
        frac = float(np.mean(sat_mask[inside, tl.quad])) if sat_mask is not None and inside.any() else None
        mx, _ = _window_stats(t, err, tl.t_start)
        out["thrust_loss"] = {"quad": tl.quad, "limit_n": tl.fraction * scenario.system.thrust_max,
                              "t_start": tl.t_start, "t_end": tl.t_end, "saturation_fraction": frac,
                              "max_error_after_m": mx}
    if "noise" in active:
        nz = scenario.noise
        d = {"position_std_m": nz.position_std, "attitude_std_rad": nz.attitude_std,
             "velocity_std_mps": nz.velocity_std, "angular_velocity_std_radps": nz.angular_velocity_std}
        meas = traj.get("payload_state_measured")
        if meas is not None and meas.size:
            x = traj["payload_state"]
            d["position_error_rms_m"] = float(np.sqrt(np.mean(np.sum((meas[:, :3] - x[:, :3]) ** 2, axis=1))))
            d["velocity_error_rms_mps"] = float(np.sqrt(np.mean(np.sum((meas[:, 7:10] - x[:, 7:10]) ** 2, axis=1))))
        out["noise"] = d
    if "comm" in active:
        out["comm"] = {"loss_probability": scenario.comm.loss_probability, "delay_s": scenario.comm.delay,
                       "applies": controller != "geometric"}
    if "solver_faults" in active:
        f = scenario.solver_faults
        out["solver_faults"] = {"failure_probability": f.failure_probability, "t_start": f.t_start,
                                "t_end": f.t_end, "time_limit_s": f.time_limit}
    if "mismatch" in active:
        m = scenario.mismatch
        off = np.asarray(m.attachment_offsets, dtype=float).reshape(-1, 3)
        out["mismatch"] = {"payload_mass_factor": m.payload_mass_factor,
                           "max_attachment_offset_m": float(np.linalg.norm(off, axis=1).max()) if off.size else 0.0}
    return out


def robust_metrics(scenario: Scenario, traj: dict, stats: dict) -> dict:
    """The summary's ``robust`` entry of a robust-variant run (docs/robust.md).

    ``feedback``: the feedback between solves was on; ``measurement``;
    ``kappa``; ``threshold_triggers`` and ``trigger_checks``; the estimate's errors against the
    logged truth, RMS over the run of ``|p̂ − p|``, ``|v̂ − v|``, the geodesic attitude and
    ``|Ω̂ − Ω|`` (``estimate_*_error_rms_*``); ``estimate_within_3sigma``: the share of (sample,
    axis) pairs of position and of velocity with ``|error| ≤ 3σ``; ``disturbance_estimate_final``
    (6, ``[F_d world (N), M_d body (N m)]``, the last sample), ``external_wrench_estimate_final``
    (6, the external estimator's, the same frames) and, with ``[disturbance]`` active,
    ``disturbance_true`` (the constant wrench of that section); with a push (a force) that stays
    on (its ``t_end`` infinite, no ``[wind]``) and a run that reaches 3 s after its start,
    ``external_force_at_3s`` (3, N: the external force estimate then) and
    ``external_force_error_max_from_3s_n`` (the largest ``|F̂ − F|`` from then on).
    """
    est, std, dist = traj.get("payload_estimate"), traj.get("estimate_std"), traj.get("disturbance_estimate")
    out = {"feedback": scenario.feedback_between_solves,
           "measurement": scenario.noise.measurement, "kappa": scenario.trigger.kappa,
           "threshold_triggers": sum(1 for r in stats.get("solves", []) if r["cause"] == "threshold"),
           "trigger_checks": int(stats.get("trigger_checks", 0))}
    if est is None or not len(est):
        return out
    x = traj["payload_state"]
    ep, ev, ew = est[:, 0:3] - x[:, 0:3], est[:, 7:10] - x[:, 7:10], est[:, 10:13] - x[:, 10:13]
    att = 2.0 * np.linalg.norm(quat_error_vector(est[:, 3:7], x[:, 3:7], exact=True), axis=1)

    def rms(e):
        return float(np.sqrt(np.mean(np.sum(e * e, axis=-1)))) if e.ndim > 1 else float(np.sqrt(np.mean(e * e)))

    out.update(estimate_position_error_rms_m=rms(ep), estimate_velocity_error_rms_mps=rms(ev),
               estimate_attitude_error_rms_rad=rms(att), estimate_angular_velocity_error_rms_radps=rms(ew),
               estimate_within_3sigma={"position": float(np.mean(np.abs(ep) <= 3.0 * std[:, 0:3])),
                                       "velocity": float(np.mean(np.abs(ev) <= 3.0 * std[:, 6:9]))},
               disturbance_estimate_final=[float(v) for v in dist[-1]])
    ext = traj.get("external_wrench_estimate")
    if ext is not None and len(ext):
        out["external_wrench_estimate_final"] = [float(v) for v in ext[-1]]
    dist_params = scenario.disturbance
    if dist_params.active:
        out["disturbance_true"] = [float(v) for v in (*dist_params.force, *dist_params.moment)]
        t, t3 = traj["t"], dist_params.t_start + 3.0
        if ext is not None and len(ext) and math.isinf(dist_params.t_end) and not scenario.wind.active \
                and np.any(np.asarray(dist_params.force)) and t[-1] >= t3 - 1e-9:
            late = t >= t3 - 1e-9
            out["external_force_at_3s"] = [float(v) for v in ext[np.argmax(late), :3]]
            out["external_force_error_max_from_3s_n"] = float(
                np.linalg.norm(ext[late, :3] - np.asarray(dist_params.force, dtype=float), axis=1).max())
    return out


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
        """Write ``summary.json``, ``trajectory.npz``, ``scenario.toml`` (the scenario as run) and
        (optionally) the figures of :mod:`drake_etnmpc.analysis.plots` to ``out_dir``."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps(jsonable(self.summary), indent=2) + "\n")
        np.savez_compressed(out / "trajectory.npz", **self.trajectory)
        (out / "scenario.toml").write_text(self.scenario.to_toml())
        if figures:
            from drake_etnmpc.analysis.plots import save_run_figures

            save_run_figures(self, out)
        return out
