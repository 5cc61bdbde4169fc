"""``drake-etnmpc compare``: the paper's comparison on one scenario.

Runs the periodic NMPC, the event-triggered NMPC under the three trigger
conditions (loose, medium, tight) and the geometric baseline, and writes

* ``compare.json``: the list of the runs' summaries;
* ``compare.md``: one table row per run;
* figures ``compare_paths.png``, ``compare_errors.png``, ``compare_solve_raster.png``,
  ``compare_horizons.png``, ``compare_tensions.png``;
* each run's own output in a sub-folder (``periodic-nmpc/``, ``etnmpc-loose/``, ...).
"""
from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from drake_etnmpc.config.scenario import Scenario  # noqa: E402
from drake_etnmpc.core.plain import jsonable  # noqa: E402

__all__ = ["RUNS", "CompareInterrupted", "run_compare", "run_compare_summaries", "compare_table"]

# (label, controller, trigger preset)
RUNS = (
    ("periodic-nmpc", "periodic-nmpc", None),
    ("etnmpc-loose", "etnmpc", "loose"),
    ("etnmpc-medium", "etnmpc", "medium"),
    ("etnmpc-tight", "etnmpc", "tight"),
    ("geometric", "geometric", None),
)

COLUMNS = (
    ("run", "run", "{}"),
    ("solves", "nmpc_solves", "{}"),
    ("failures", "nmpc_failures", "{}"),
    ("messages", "messages_sent", "{}"),
    ("RMSE [cm]", "payload_position_rmse_m", "{:.2f}", 100),
    ("RMSE after 2 s [cm]", "payload_position_rmse_after_settle_m", "{:.2f}", 100),
    ("max err [cm]", "payload_position_max_error_m", "{:.2f}", 100),
    ("att RMSE [deg]", "payload_attitude_rmse_rad", "{:.2f}", 180 / np.pi),
    ("min T [N]", "min_cable_tension_n", "{:.3f}"),
    ("max T [N]", "max_cable_tension_n", "{:.3f}"),
    ("min dist [m]", "min_inter_robot_distance_m", "{:.3f}"),
    ("solve median [ms]", ("solve_time_ms", "median"), "{:.1f}"),
    ("solve p95 [ms]", ("solve_time_ms", "p95"), "{:.1f}"),
    ("RTF", "realtime_factor", "{:.2f}"),
)


def _get(summary, key):
    if isinstance(key, tuple):
        v = summary
        for k in key:
            v = v.get(k) if isinstance(v, dict) else None
        return v
    return summary.get(key)


def compare_table(rows: list[dict]) -> str:
    """A Markdown table of the runs' summaries (``run`` names the row)."""
    head = "| " + " | ".join(c[0] for c in COLUMNS) + " |"
    sep = "|" + "|".join("---" for _ in COLUMNS) + "|"
    lines = [head, sep]
    for s in rows:
        cells = []
        for col in COLUMNS:
            v = _get(s, col[1])
            if col[1] == "run" and s.get("completed") is False:  # a partial run says so
                cells.append(f"{v} (stopped at {s.get('duration_s', 0.0):.2f} s: {s.get('stopped_because')})")
                continue
            if v is None:
                cells.append("–")
                continue
            scale = col[3] if len(col) > 3 else None
            cells.append(col[2].format(v * scale if scale else v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run_compare(scenario: Scenario, out_dir, *, duration: float | None = None, progress: bool = True,
                runs=RUNS) -> str:
    """Run every comparison run, write the files, return the Markdown table.

    A run that Drake or a bug stops is kept (its row says so under ``completed`` in
    ``compare.json``) and the next run starts. A run stopped with Ctrl-C ends the
    comparison: the runs so far, the interrupted one included, are written first and
    :class:`CompareInterrupted` (a ``KeyboardInterrupt``) is raised. See
    :func:`run_compare_summaries` for the rows as well.
    """
    return run_compare_summaries(scenario, out_dir, duration=duration, progress=progress, runs=runs)[1]


class CompareInterrupted(KeyboardInterrupt):
    """Ctrl-C during ``compare``; the runs so far were written."""


def run_compare_summaries(scenario: Scenario, out_dir, *, duration: float | None = None, progress: bool = True,
                          runs=RUNS) -> tuple[list[dict], str]:
    """:func:`run_compare`, returning ``(summaries, table)``."""
    from drake_etnmpc.nmpc.payload_nmpc import PayloadNmpc
    from drake_etnmpc.simulation import prepare_scenario, simulate

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    nmpc = PayloadNmpc(scenario)
    results = []
    interrupted = False
    for label, controller, preset in runs:
        sc = prepare_scenario(scenario, trigger=preset) if preset else scenario
        if progress:
            import sys

            print(f"compare: {label}", file=sys.stderr)
        res = simulate(sc, controller, duration, progress=progress, nmpc=nmpc if controller != "geometric" else None)
        res.summary["run"] = label
        results.append(res)
        try:
            res.save(out / label)
        except KeyboardInterrupt:  # Ctrl-C while saving: keep this run's summary and the table
            res.save(out / label, figures=False)
            interrupted = True
        interrupted = interrupted or res.summary.get("stopped_because") == "interrupted"
        if interrupted:
            break
    rows = [r.summary for r in results]
    (out / "compare.json").write_text(json.dumps(jsonable(rows), indent=2) + "\n")
    table = compare_table(rows)
    (out / "compare.md").write_text(f"# {scenario.name}: controller comparison\n\n" + table)
    if interrupted:
        raise CompareInterrupted()
    save_compare_figures(results, out)
    return rows, table


def save_compare_figures(results, out: Path) -> list[Path]:
    paths = []
    fig, ax = plt.subplots(figsize=(6, 6))
    ref = results[0].trajectory["payload_reference"]
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1, label="reference")
    for r in results:
        x = r.trajectory["payload_state"]
        ax.plot(x[:, 0], x[:, 1], lw=1.2, label=r.summary["run"])
    ax.set_aspect("equal"), ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.legend(fontsize=8)
    ax.grid(alpha=0.3), ax.set_title("payload path")
    paths.append(out / "compare_paths.png")
    fig.tight_layout(), fig.savefig(paths[-1], dpi=110), plt.close(fig)

    fig, ax = plt.subplots(figsize=(7.5, 3.8))
    for r in results:
        tr = r.trajectory
        e = np.linalg.norm(tr["payload_state"][:, :3] - tr["payload_reference"][:, :3], axis=1)
        ax.plot(tr["t"], 100 * e, lw=1, label=r.summary["run"])
    ax.set_xlabel("t [s]"), ax.set_ylabel("position error [cm]"), ax.legend(fontsize=8), ax.grid(alpha=0.3)
    paths.append(out / "compare_errors.png")
    fig.tight_layout(), fig.savefig(paths[-1], dpi=110), plt.close(fig)

    nmpc_runs = [r for r in results if len(r.trajectory.get("solve_t", ()))]
    fig, ax = plt.subplots(figsize=(7.5, 0.6 + 0.5 * max(1, len(nmpc_runs))))
    for j, r in enumerate(nmpc_runs):
        st = r.trajectory["solve_t"]
        ax.vlines(st, j - 0.4, j + 0.4, lw=1, color=f"C{j}")
    ax.set_yticks(range(len(nmpc_runs)), [f"{r.summary['run']} ({len(r.trajectory['solve_t'])})" for r in nmpc_runs])
    ax.set_xlabel("t [s]"), ax.set_title("NMPC solve instants")
    paths.append(out / "compare_solve_raster.png")
    fig.tight_layout(), fig.savefig(paths[-1], dpi=110), plt.close(fig)

    fig, ax = plt.subplots(figsize=(7.5, 3.4))
    for j, r in enumerate(nmpc_runs):
        ax.step(r.trajectory["solve_t"], r.trajectory["horizon"], where="post", label=r.summary["run"], color=f"C{j}")
    ax.set_xlabel("t [s]"), ax.set_ylabel("horizon [steps]"), ax.legend(fontsize=8), ax.grid(alpha=0.3)
    paths.append(out / "compare_horizons.png")
    fig.tight_layout(), fig.savefig(paths[-1], dpi=110), plt.close(fig)

    fig, axes = plt.subplots(len(results), 1, figsize=(7.5, 1.8 * len(results)), sharex=True, squeeze=False)
    for ax, r in zip(axes[:, 0], results):
        ax.plot(r.trajectory["t"], r.trajectory["cable_tension"], lw=0.8)
        ax.axhline(r.scenario.nmpc.tension_min, color="k", ls=":", lw=0.8)
        ax.axhline(r.scenario.nmpc.tension_max, color="k", ls=":", lw=0.8)
        ax.set_ylabel("T [N]"), ax.set_title(r.summary["run"], fontsize=9)
    axes[-1, 0].set_xlabel("t [s]")
    paths.append(out / "compare_tensions.png")
    fig.tight_layout(), fig.savefig(paths[-1], dpi=110), plt.close(fig)
    return paths
