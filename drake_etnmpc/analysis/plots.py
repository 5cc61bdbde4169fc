"""Figures of a run (matplotlib, Agg backend, PNG files).

Each figure has a function that takes a :class:`~drake_etnmpc.analysis.results.SimulationResult`
and returns the matplotlib ``Figure`` (tests read its axes back); ``save_run_figures(result,
out_dir)`` writes them all:

* ``path_3d.png``: payload path and reference in 3-D, quadrotor paths faint; a still payload
  (``hover``) is a marker, and the reference is dashed on top with a marker at its start;
* ``position_error.png``: payload position error over time (log scale, mm), solve instants marked;
* ``cable_tensions.png``: tension per cable with the NMPC's tension bounds;
* ``thrusts.png``: applied thrust per quadrotor with the thrust limits;
* ``inter_robot_distance.png``: distance per pair of quadrotors with the separation bounds;
* ``horizon.png`` (NMPC runs): horizon length per solve;
* ``disturbance.png`` (robust runs): the external force on the payload (the ``[disturbance]`` and
  wind applied), the external estimator's estimate of it and the disturbance the NMPC predicts
  with, per axis.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from drake_etnmpc.analysis.style import (
    LEGEND_OUTSIDE, REFERENCE_STYLE, draw_bounds, log_error_axis, mark_coincident, mark_still, pair_label, quad_color, run_style,
    save_figure)
import matplotlib.pyplot as plt  # noqa: E402 - after style, which selects the Agg backend

__all__ = ["save_run_figures", "FIGURE_NAMES", "RUN_FIGURES", "path_3d_figure", "position_error_figure",
           "tension_figure", "thrust_figure", "distance_figure", "horizon_figure",
           "disturbance_figure"]


def _title(result) -> str:
    return f"{result.summary.get('scenario', result.scenario.name)} — {result.summary.get('controller', '')}"


def path_3d_figure(result):
    """Payload path, reference and quadrotor paths in 3-D (m)."""
    tr, sc = result.trajectory, result.scenario
    x, ref, quads = tr["payload_state"], tr["payload_reference"], tr["quad_state"]
    style = run_style(result.summary.get("controller", ""))
    fig = plt.figure(figsize=(6.4, 5.2))
    ax = fig.add_subplot(projection="3d")
    ax.computed_zorder = False  # draw in the order given: the reference over the payload
    for i in range(quads.shape[1]):
        ax.plot(*quads[:, i, :3].T, lw=0.6, alpha=0.5, color=quad_color(i), label="quadrotors" if i == 0 else None)
        mark_still(ax, quads[:, i, :3], label="quadrotors (still)" if i == 0 else None, color=quad_color(i),
                   marker="^", zorder=4)
    ax.plot(*x[:, :3].T, lw=1.8, color=style["color"], label="payload", zorder=3)
    mark_still(ax, x[:, :3], label="payload (still)", color=style["color"], marker="o", zorder=4)
    if len(ref):
        ax.plot(*ref[:, :3].T, label="reference", **REFERENCE_STYLE)
        ax.plot(*ref[:1, :3].T, marker="x", ms=9, mew=2, ls="none", color=REFERENCE_STYLE["color"],
                label="reference start", zorder=6)
    for o in sc.obstacles:
        th = np.linspace(0, 2 * np.pi, 40)
        cx, cy = o.center[0] + o.radius * np.cos(th), o.center[1] + o.radius * np.sin(th)
        for k, z in enumerate((0.0, 2.0)):
            ax.plot(cx, cy, np.full_like(th, z), "r", lw=0.8, label="obstacle" if k == 0 else None)
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.set_title(_title(result))
    ax.legend(loc="upper left", fontsize=8)
    return fig


def position_error_figure(result):
    """|p − p_ref| of the payload over time, log scale in mm, with the NMPC solve instants."""
    tr = result.trajectory
    t = tr["t"]
    err_mm = 1e3 * np.linalg.norm(tr["payload_state"][:, :3] - tr["payload_reference"][:, :3], axis=1)
    fig, ax = plt.subplots(figsize=(7, 3.6))
    ax.plot(t, err_mm, color=run_style(result.summary.get("controller", ""))["color"], lw=1, label="|p − p_ref|")
    st = tr.get("solve_t")
    if st is not None and len(st):
        ax.plot(st, np.interp(st, t, err_mm), "r|", ms=12, label=f"NMPC solves ({len(st)})")
    log_error_axis(ax, err_mm)
    ax.set_xlabel("t [s]"), ax.set_ylabel("position error [mm]")
    ax.set_title(_title(result)), ax.legend(fontsize=8)
    return fig


def _per_member(result, values, member: str, bounds, what: str, ylabel: str):
    t = result.trajectory["t"]
    fig, ax = plt.subplots(figsize=(8.5, 3.6))
    lines = []
    for i in range(values.shape[1]):
        lines += ax.plot(t, values[:, i], lw=1, color=quad_color(i), label=f"{member} {i}")
    draw_bounds(ax, bounds[0], bounds[1], what, "N")
    mark_coincident(lines, unit="N")
    ax.set_xlabel("t [s]"), ax.set_ylabel(ylabel), ax.set_title(_title(result))
    ax.grid(alpha=0.3), ax.legend(**LEGEND_OUTSIDE)
    return fig


def tension_figure(result):
    """Tension per cable (N) with the NMPC's bounds ``[nmpc] tension_min/max``."""
    nm = result.scenario.nmpc
    return _per_member(result, result.trajectory["cable_tension"], "cable", (nm.tension_min, nm.tension_max),
                       "tension", "cable tension [N]")


def thrust_figure(result):
    """Applied thrust per quadrotor (N) with the thrust limits."""
    s = result.scenario.system
    return _per_member(result, result.trajectory["quad_command"][..., 0], "quad", (s.thrust_min, s.thrust_max),
                       "thrust", "thrust [N]")


def distance_figure(result):
    """Distance per pair of quadrotors (m) with the separation bounds ``[nmpc] separation_min/max``."""
    tr, nm = result.trajectory, result.scenario.nmpc
    p = tr["quad_state"][..., :3]
    iu, ju = np.triu_indices(p.shape[1], 1)
    d = np.linalg.norm(p[:, iu] - p[:, ju], axis=-1)
    fig, ax = plt.subplots(figsize=(8.5, 3.6))
    lines = []
    for k, (i, j) in enumerate(zip(iu, ju)):
        lines += ax.plot(tr["t"], d[:, k], lw=0.9, color=quad_color(k), label=pair_label(i, j))
    draw_bounds(ax, nm.separation_min, nm.separation_max, "separation", "m")
    mark_coincident(lines, unit="m")
    ax.set_xlabel("t [s]"), ax.set_ylabel("inter-robot distance [m]"), ax.set_title(_title(result))
    ax.grid(alpha=0.3), ax.legend(**LEGEND_OUTSIDE)
    return fig


def horizon_figure(result):
    """Horizon length per NMPC solve (steps); ``None`` for a run without solves."""
    tr = result.trajectory
    st = tr.get("solve_t")
    if st is None or not len(st):
        return None
    fig, ax = plt.subplots(figsize=(7, 3.0))
    ax.step(st, tr["horizon"], where="post", color="C2", label="horizon")
    ax.plot(st, tr["horizon"], "C2o", ms=3, label=f"solves ({len(st)})")
    ax.set_xlabel("t [s]"), ax.set_ylabel("horizon [steps]"), ax.set_title(_title(result))
    ax.grid(alpha=0.3), ax.legend(fontsize=8)
    return fig


def disturbance_figure(result):
    """Force on the payload per world axis (N): applied (``payload_disturbance``), the external
    estimate (``external_wrench_estimate``) and the NMPC's (``disturbance_estimate``: what its
    model misses, the cable layer's shortfall included); ``None`` for a run without an estimate."""
    tr = result.trajectory
    model, external = tr.get("disturbance_estimate"), tr.get("external_wrench_estimate")
    if model is None or not len(model):
        return None
    t = tr["t"]
    fig, axes = plt.subplots(3, 1, figsize=(7, 5.4), sharex=True)
    applied = tr.get("payload_disturbance")
    for k, (ax, axis) in enumerate(zip(axes, "xyz")):
        if applied is not None:
            ax.plot(t, applied[:, k], color="0.3", lw=2.2, alpha=0.5, label="applied")
        if external is not None:
            ax.plot(t, external[:, k], color="C0", lw=1.2, label="external estimate")
        ax.plot(t, model[:, k], color="C3", lw=1.0, ls="--", label="NMPC's disturbance")
        ax.set_ylabel(f"F_{axis} [N]"), ax.grid(alpha=0.3)
    axes[0].set_title(_title(result))
    axes[0].legend(fontsize=8, ncol=3, loc="best")
    axes[-1].set_xlabel("t [s]")
    return fig


#: File name -> figure function, in the order they are written.
RUN_FIGURES = {
    "path_3d.png": path_3d_figure,
    "position_error.png": position_error_figure,
    "cable_tensions.png": tension_figure,
    "thrusts.png": thrust_figure,
    "inter_robot_distance.png": distance_figure,
    "horizon.png": horizon_figure,
    "disturbance.png": disturbance_figure,
}
FIGURE_NAMES = tuple(RUN_FIGURES)


def save_run_figures(result, out_dir) -> list[Path]:
    """Write the run's figures into ``out_dir`` (created when missing); returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, make in RUN_FIGURES.items():
        fig = make(result)
        if fig is not None:
            paths.append(save_figure(fig, out / name))
    return paths
