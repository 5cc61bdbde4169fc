"""The figures of ``drake-etnmpc compare``, the paper's Figs. 4-7 among them, and their captions.

Every figure function takes the runs' results (the :class:`~drake_etnmpc.analysis.results.
SimulationResult` s, ``summary["run"]`` naming each) and returns the matplotlib ``Figure``, or
``None`` when the runs hold nothing to draw (no NMPC run, no trigger run). The paper's
figures show the three trigger conditions (the runs named ``etnmpc-<preset>``) against the
reference; the others show every run. :data:`COMPARE_FIGURES` maps each file name to its
function and caption, in the order ``compare.md`` lists them.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from drake_etnmpc.analysis.style import (
    LEGEND_OUTSIDE, REFERENCE_STYLE, draw_bounds, log_error_axis, mark_coincident, mark_still, pair_label, quad_color, run_style,
    save_figure)
import matplotlib.pyplot as plt  # noqa: E402 - after style, which selects the Agg backend

__all__ = ["COMPARE_FIGURES", "save_compare_figures", "figure_captions", "paths_figure", "errors_figure",
           "solve_raster_figure", "horizons_figure", "tensions_figure", "trigger_path_3d_figure",
           "trigger_position_figure", "trigger_velocity_figure", "trigger_distances_figure"]

def _label(r) -> str:
    return r.summary["run"]


def _legend_label(r) -> str:
    n = r.summary.get("nmpc_solves", 0)
    return f"{_label(r)} ({n} solves)" if n else _label(r)


def _run_kwargs(r) -> dict:
    """The plot keywords of a run's line: its style, legend label and gid (its name)."""
    return dict(label=_legend_label(r), gid=_label(r), **run_style(_label(r)))


def _trigger_runs(results):
    return [r for r in results if _label(r).startswith("etnmpc-")]


def paths_figure(results):
    """Payload path in the x-y plane (m) of every run, with the reference."""
    fig, ax = plt.subplots(figsize=(6, 6))
    lines = []
    for r in results:
        x = r.trajectory["payload_state"]
        lines += ax.plot(x[:, 0], x[:, 1], **_run_kwargs(r))
        mark_still(ax, x[:, :2], label=f"{_label(r)} (still)", color=run_style(_label(r))["color"])
    ref = results[0].trajectory["payload_reference"]
    ax.plot(ref[:, 0], ref[:, 1], label="reference", **REFERENCE_STYLE)
    mark_coincident(lines, unit="m")
    ax.set_aspect("equal"), ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.legend(fontsize=7)
    ax.grid(alpha=0.3), ax.set_title("payload path")
    return fig


def errors_figure(results):
    """|p − p_ref| over time (mm, log scale) of every run."""
    fig, ax = plt.subplots(figsize=(7.5, 3.8))
    lines, every = [], []
    for r in results:
        tr = r.trajectory
        e = 1e3 * np.linalg.norm(tr["payload_state"][:, :3] - tr["payload_reference"][:, :3], axis=1)
        every.append(e)
        lines += ax.plot(tr["t"], e, **_run_kwargs(r))
    mark_coincident(lines, tol=1e-6, rtol=0.02, unit="mm")  # a log axis: 2 % is a line's width
    log_error_axis(ax, np.concatenate(every) if every else [])
    ax.set_xlabel("t [s]"), ax.set_ylabel("position error [mm]"), ax.legend(fontsize=7)
    ax.set_title("payload position error")
    return fig


def solve_raster_figure(results):
    """One row of ticks per NMPC run at its solve instants (s); ``None`` without NMPC runs."""
    nmpc_runs = [r for r in results if len(r.trajectory.get("solve_t", ()))]
    if not nmpc_runs:
        return None
    fig, ax = plt.subplots(figsize=(7.5, 0.6 + 0.5 * len(nmpc_runs)))
    for j, r in enumerate(nmpc_runs):
        ax.vlines(r.trajectory["solve_t"], j - 0.4, j + 0.4, lw=1, color=run_style(_label(r))["color"])
    ax.set_yticks(range(len(nmpc_runs)), [_legend_label(r) for r in nmpc_runs])
    ax.set_xlabel("t [s]"), ax.set_title("NMPC solve instants")
    return fig


def horizons_figure(results):
    """The NMPC horizon (steps) at each solve of every NMPC run; ``None`` without NMPC runs."""
    nmpc_runs = [r for r in results if len(r.trajectory.get("solve_t", ()))]
    if not nmpc_runs:
        return None
    fig, ax = plt.subplots(figsize=(7.5, 3.4))
    lines = []
    for r in nmpc_runs:
        lines += ax.step(r.trajectory["solve_t"], r.trajectory["horizon"], where="post", **_run_kwargs(r))
    mark_coincident(lines, tol=0.0, unit="steps")
    ax.set_xlabel("t [s]"), ax.set_ylabel("horizon [steps]"), ax.legend(fontsize=7), ax.grid(alpha=0.3)
    ax.set_title("NMPC horizon")
    return fig


def tensions_figure(results):
    """Tension per cable (N) of every run, one panel each, with the tension bounds."""
    fig, axes = plt.subplots(len(results), 1, figsize=(10, 1.9 * len(results) + 0.4), sharex=True, squeeze=False)
    for ax, r in zip(axes[:, 0], results):
        ten = r.trajectory["cable_tension"]
        lines = []
        for i in range(ten.shape[1]):
            lines += ax.plot(r.trajectory["t"], ten[:, i], lw=0.8, color=quad_color(i), label=f"cable {i}")
        draw_bounds(ax, r.scenario.nmpc.tension_min, r.scenario.nmpc.tension_max, "tension", "N")
        mark_coincident(lines, unit="N")
        ax.set_ylabel("tension [N]"), ax.set_title(_label(r), fontsize=9), ax.grid(alpha=0.3)
        ax.legend(**LEGEND_OUTSIDE)
    axes[-1, 0].set_xlabel("t [s]")
    return fig


def trigger_path_3d_figure(results):
    """The paper's Fig. 4: the payload's path in 3-D (m) under each trigger condition, with the
    reference; ``None`` without trigger runs."""
    runs = _trigger_runs(results)
    if not runs:
        return None
    fig = plt.figure(figsize=(6.4, 5.4))
    ax = fig.add_subplot(projection="3d")
    ax.computed_zorder = False
    lines = []
    for r in runs:
        x = r.trajectory["payload_state"]
        lines += ax.plot(*x[:, :3].T, **_run_kwargs(r))
        mark_still(ax, x[:, :3], label=f"{_label(r)} (still)", color=run_style(_label(r))["color"])
    ref = runs[0].trajectory["payload_reference"]
    ax.plot(*ref[:, :3].T, label="reference", **REFERENCE_STYLE)
    ax.plot(*ref[:1, :3].T, marker="x", ms=9, mew=2, ls="none", color=REFERENCE_STYLE["color"],
            label="reference start", zorder=6)
    mark_coincident(lines, unit="m")
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.set_title("payload position in 3-D by trigger condition"), ax.legend(loc="upper left", fontsize=7)
    return fig


def _components_figure(results, columns, names, unit, title):
    runs = _trigger_runs(results)
    if not runs:
        return None
    fig, axes = plt.subplots(len(columns), 1, figsize=(11, 2.2 * len(columns) + 0.4), sharex=True, squeeze=False)
    for ax, c, name in zip(axes[:, 0], columns, names):
        lines = []
        for r in runs:
            lines += ax.plot(r.trajectory["t"], r.trajectory["payload_state"][:, c], **_run_kwargs(r))
        ref = runs[0].trajectory
        ax.plot(ref["t"], ref["payload_reference"][:, c], label="reference", **REFERENCE_STYLE)
        mark_coincident(lines, unit=unit)
        ax.set_ylabel(f"{name} [{unit}]"), ax.grid(alpha=0.3), ax.legend(**LEGEND_OUTSIDE)
    axes[0, 0].set_title(title)
    axes[-1, 0].set_xlabel("t [s]")
    return fig


def trigger_position_figure(results):
    """The paper's Fig. 5: payload position x, y, z (m) against the reference over time."""
    return _components_figure(results, (0, 1, 2), ("x", "y", "z"), "m", "payload position by trigger condition")


def trigger_velocity_figure(results):
    """The paper's Fig. 6: payload velocity vx, vy, vz (m/s, world frame) against the reference."""
    return _components_figure(results, (7, 8, 9), ("vx", "vy", "vz"), "m/s", "payload velocity by trigger condition")


def trigger_distances_figure(results):
    """The paper's Fig. 7: the distance of every pair of quadrotors (m) under each trigger
    condition, one panel each, with the separation bounds."""
    runs = _trigger_runs(results)
    if not runs:
        return None
    fig, axes = plt.subplots(len(runs), 1, figsize=(10, 2.2 * len(runs) + 0.4), sharex=True, squeeze=False)
    for ax, r in zip(axes[:, 0], runs):
        p = r.trajectory["quad_state"][..., :3]
        iu, ju = np.triu_indices(p.shape[1], 1)
        d = np.linalg.norm(p[:, iu] - p[:, ju], axis=-1)
        lines = []
        for k, (i, j) in enumerate(zip(iu, ju)):
            lines += ax.plot(r.trajectory["t"], d[:, k], lw=0.9, color=quad_color(k), label=pair_label(i, j))
        nm = r.scenario.nmpc
        draw_bounds(ax, nm.separation_min, nm.separation_max, "separation", "m")
        mark_coincident(lines, unit="m")
        ax.set_ylabel("distance [m]"), ax.set_title(_legend_label(r), fontsize=9), ax.grid(alpha=0.3)
        ax.legend(**LEGEND_OUTSIDE)
    axes[-1, 0].set_xlabel("t [s]")
    return fig


#: File name -> (figure function, caption), in the order of ``compare.md``. The captions of the
#: paper's figures quote the paper's (in double quotes) and then say what is drawn here.
COMPARE_FIGURES = {
    "payload_path_3d_triggers.png": (trigger_path_3d_figure, (
        'The paper\'s Fig. 4, "Event-triggered nonlinear model predictive control for position trajectory of '
        'payload in 3D with different triggering conditions": the payload\'s path in 3-D under the loose (red), '
        'medium (blue) and tight (green) trigger conditions, the reference dashed (x at its start).')),
    "payload_position_triggers.png": (trigger_position_figure, (
        'The paper\'s Fig. 5, "Event-triggered nonlinear model predictive control for position trajectory of '
        'payload with different triggering conditions": the payload\'s x, y and z [m] over time under the three '
        'trigger conditions, the reference dashed.')),
    "payload_velocity_triggers.png": (trigger_velocity_figure, (
        'The paper\'s Fig. 6, "Event-triggered nonlinear model predictive control for velocity trajectory of '
        'payload with different triggering conditions": the payload\'s velocity vx, vy, vz [m/s] (world frame) '
        'over time under the three trigger conditions, the reference dashed.')),
    "inter_robot_distances_triggers.png": (trigger_distances_figure, (
        'The paper\'s Fig. 7, "Inter-robot distance in the circular trajectory tracking in simulation, staying '
        'at the boundary of 1 m": the distance of each pair of quadrotors (0-1, 0-2, ...) [m] under each trigger '
        'condition, with the NMPC\'s separation bounds ([nmpc] separation_min {separation_min:g} m, '
        'separation_max {separation_max:g} m; the paper draws a 1 m line). At the start adjacent quadrotors '
        'are {adjacent:.2f} m apart and diagonal ones {diagonal:.2f} m (the paper\'s 0.6 and 0.86 m).')),
    "compare_paths.png": (paths_figure, (
        "The payload's path in the x-y plane [m] of every run, the reference dashed. A run that lies on "
        "another's line is dashed with hollow markers and its legend says which run it follows.")),
    "compare_errors.png": (errors_figure, (
        "The payload's position error |p - p_ref| [mm] over time, log scale, of every run: the start transient "
        "(cm) and the tracking after it (tenths of a mm) on one axis. The periodic NMPC is the wide pale band.")),
    "compare_solve_raster.png": (solve_raster_figure, (
        "The instants [s] of the NMPC solves of each NMPC run (the count in brackets).")),
    "compare_horizons.png": (horizons_figure, (
        "The NMPC horizon [steps] at each solve: fixed for the periodic NMPC, shrinking with the event trigger "
        "(paper eqs. 29-31).")),
    "compare_tensions.png": (tensions_figure, (
        "The tension of each cable [N] of every run, with the NMPC's tension bounds ([nmpc] tension_min "
        "{tension_min:g} N, tension_max {tension_max:g} N).")),
}


def figure_captions(results) -> dict[str, str]:
    """The caption of each figure the runs have, filled with the scenario's numbers."""
    sc = results[0].scenario
    p0 = results[0].trajectory["quad_state"][0, :, :3] if len(results[0].trajectory["t"]) else None
    values = dict(separation_min=sc.nmpc.separation_min, separation_max=sc.nmpc.separation_max,
                  tension_min=sc.nmpc.tension_min, tension_max=sc.nmpc.tension_max, adjacent=np.nan, diagonal=np.nan)
    if p0 is not None and len(p0) >= 2:
        iu, ju = np.triu_indices(len(p0), 1)
        d = np.linalg.norm(p0[iu] - p0[ju], axis=1)
        values.update(adjacent=float(d.min()), diagonal=float(d.max()))
    return {name: caption.format(**values) for name, (_, caption) in COMPARE_FIGURES.items()}


def save_compare_figures(results, out) -> list[Path]:
    """Write every figure the runs have into ``out`` (created when missing); returns their paths."""
    Path(out).mkdir(parents=True, exist_ok=True)
    paths = []
    for name, (make, _) in COMPARE_FIGURES.items():
        fig = make(results)
        if fig is not None:
            paths.append(save_figure(fig, Path(out) / name))
    return paths
