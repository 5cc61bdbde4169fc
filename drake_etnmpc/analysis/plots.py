"""Figures of a run (matplotlib, Agg backend, PNG files).

``save_run_figures(result, out_dir)`` writes

* ``path_3d.png``: payload path and reference in 3-D, quadrotor paths faint;
* ``position_error.png``: payload position error over time, solve instants marked;
* ``cable_tensions.png``: tensions with the NMPC's [t_min, t_max] band;
* ``thrusts.png``: applied thrust per quadrotor with the saturation limits;
* ``inter_robot_distance.png``: pairwise distances with the separation band;
* ``horizon.png`` (NMPC runs): horizon length per solve.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["save_run_figures", "FIGURE_NAMES"]

FIGURE_NAMES = ("path_3d.png", "position_error.png", "cable_tensions.png", "thrusts.png",
                "inter_robot_distance.png", "horizon.png")


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def save_run_figures(result, out_dir) -> list[Path]:
    """Write the run's figures into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    tr = result.trajectory
    sc = result.scenario
    title = f"{result.summary['scenario']} — {result.summary['controller']}"
    t = tr["t"]
    x, ref, quads = tr["payload_state"], tr["payload_reference"], tr["quad_state"]
    paths = []

    fig = plt.figure(figsize=(6.4, 5.2))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*ref[:, :3].T, "k--", lw=1, label="reference")
    ax.plot(*x[:, :3].T, "C0", lw=1.8, label="payload")
    for i in range(quads.shape[1]):
        ax.plot(*quads[:, i, :3].T, lw=0.6, alpha=0.5, label="quadrotors" if i == 0 else None)
    for o in sc.obstacles:
        th = np.linspace(0, 2 * np.pi, 40)
        cx, cy = o.center[0] + o.radius * np.cos(th), o.center[1] + o.radius * np.sin(th)
        for z in (0.0, 2.0):
            ax.plot(cx, cy, np.full_like(th, z), "r", lw=0.8)
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    paths.append(out / "path_3d.png")
    _save(fig, paths[-1])

    fig, ax = plt.subplots(figsize=(7, 3.6))
    err = np.linalg.norm(x[:, :3] - ref[:, :3], axis=1)
    ax.plot(t, err * 100, "C0", label="|p − p_ref|")
    st = tr.get("solve_t")
    if st is not None and len(st):
        ax.plot(st, np.interp(st, t, err * 100), "r|", ms=12, label=f"NMPC solves ({len(st)})")
    ax.set_xlabel("t [s]"), ax.set_ylabel("position error [cm]")
    ax.set_title(title), ax.grid(alpha=0.3), ax.legend()
    paths.append(out / "position_error.png")
    _save(fig, paths[-1])

    for name, values, bounds, ylabel, label, style in (
        ("cable_tensions.png", tr["cable_tension"], (sc.nmpc.tension_min, sc.nmpc.tension_max),
         "cable tension [N]", "t_min / t_max", dict(color="k", ls=":")),
        ("thrusts.png", tr["quad_command"][..., 0], (sc.system.thrust_min, sc.system.thrust_max),
         "thrust [N]", "saturation", dict(color="r", ls="--")),
    ):
        fig, ax = plt.subplots(figsize=(7, 3.6))
        ax.plot(t, values, lw=1)
        ax.axhline(bounds[0], lw=1, label=label, **style)
        ax.axhline(bounds[1], lw=1, **style)
        ax.set_xlabel("t [s]"), ax.set_ylabel(ylabel), ax.set_title(title)
        ax.grid(alpha=0.3), ax.legend()
        paths.append(out / name)
        _save(fig, paths[-1])

    fig, ax = plt.subplots(figsize=(7, 3.6))
    p = quads[..., :3]
    iu, ju = np.triu_indices(p.shape[1], 1)
    ax.plot(t, np.linalg.norm(p[:, iu] - p[:, ju], axis=-1), lw=0.8)
    ax.axhspan(sc.nmpc.separation_min, sc.nmpc.separation_max, color="g", alpha=0.08, label="separation band")
    ax.set_xlabel("t [s]"), ax.set_ylabel("inter-robot distance [m]"), ax.set_title(title)
    ax.grid(alpha=0.3), ax.legend()
    paths.append(out / "inter_robot_distance.png")
    _save(fig, paths[-1])

    if st is not None and len(st):
        fig, ax = plt.subplots(figsize=(7, 3.0))
        ax.step(st, tr["horizon"], where="post", color="C2")
        ax.plot(st, tr["horizon"], "C2o", ms=3)
        ax.set_xlabel("t [s]"), ax.set_ylabel("horizon [steps]"), ax.set_title(title)
        ax.grid(alpha=0.3)
        paths.append(out / "horizon.png")
        _save(fig, paths[-1])
    return paths
