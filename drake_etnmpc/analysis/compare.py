"""``drake-etnmpc compare``: the paper's comparison on one scenario.

Runs the periodic NMPC, the event-triggered NMPC under the three trigger
conditions (loose, medium, tight) and the geometric baseline, and writes

* ``compare.json``: the list of the runs' summaries;
* ``compare.md``: one table row per run;
* the figures of :mod:`drake_etnmpc.analysis.compare_figures`: the paper's Figs. 4-7
  (``payload_path_3d_triggers.png``, ``payload_position_triggers.png``,
  ``payload_velocity_triggers.png``, ``inter_robot_distances_triggers.png``) and
  ``compare_paths.png``, ``compare_errors.png``, ``compare_solve_raster.png``,
  ``compare_horizons.png``, ``compare_tensions.png``, each with its caption in ``compare.md``;
* each run's own output in a sub-folder (``periodic-nmpc/``, ``etnmpc-loose/``, ...).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np

from drake_etnmpc.analysis.compare_figures import figure_captions, save_compare_figures
from drake_etnmpc.config.scenario import Scenario
from drake_etnmpc.core.plain import jsonable
from drake_etnmpc.core.text import notifier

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
                runs=RUNS, say: Callable[[str], None] | None = None) -> str:
    """Run every comparison run, write the files, return the Markdown table.

    A run that Drake or a bug stops is kept (its row says so under ``completed`` in
    ``compare.json``) and the next run starts. A run stopped with Ctrl-C ends the
    comparison: the runs so far, the interrupted one included, are written first and
    :class:`CompareInterrupted` (a ``KeyboardInterrupt``) is raised. See
    :func:`run_compare_summaries` for the rows as well.
    """
    return run_compare_summaries(scenario, out_dir, duration=duration, progress=progress, runs=runs, say=say)[1]


class CompareInterrupted(KeyboardInterrupt):
    """Ctrl-C during ``compare``; the runs so far were written."""


def run_compare_summaries(scenario: Scenario, out_dir, *, duration: float | None = None, progress: bool = True,
                          runs=RUNS, say: Callable[[str], None] | None = None) -> tuple[list[dict], str]:
    """:func:`run_compare`, returning ``(summaries, table)``.

    ``progress``: a progress bar per run, labelled with the run's name, and ``say(text)`` (default:
    a ``drake-etnmpc compare:`` line on stderr) after each run and while the figures are written.
    """
    from drake_etnmpc.nmpc.payload_nmpc import PayloadNmpc
    from drake_etnmpc.simulation import prepare_scenario, simulate

    if say is None:
        say = notifier("compare") if progress else (lambda text: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    length = f"{duration:g} s" if duration is not None else f"{scenario.simulation.duration:g} s"
    say(f"{len(runs)} runs of {length} on {scenario.name}: " + ", ".join(label for label, _, _ in runs))
    nmpc = PayloadNmpc(scenario)
    results = []
    interrupted = False
    for k, (label, controller, preset) in enumerate(runs, start=1):
        sc = prepare_scenario(scenario, trigger=preset) if preset else scenario
        res = simulate(sc, controller, duration, progress=progress, progress_label=f"{label} ({k}/{len(runs)})",
                       nmpc=nmpc if controller != "geometric" else None)
        res.summary["run"] = label
        results.append(res)
        if res.summary.get("stopped_because") != "interrupted":
            say(f"{label} ({k}/{len(runs)}): {_run_line(res.summary)}; writing its figures ...")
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
    head = f"# {scenario.name}: controller comparison\n\n"
    (out / "compare.md").write_text(head + table)
    if interrupted:
        raise CompareInterrupted()
    say("writing the comparison figures ...")
    paths = save_compare_figures(results, out)
    captions = figure_captions(results)
    figures = "".join(f"\n### {p.name}\n\n![{p.stem}]({p.name})\n\n{captions[p.name]}\n" for p in paths)
    (out / "compare.md").write_text(head + table + "\n## Figures\n" + figures)
    return rows, table


def _run_line(summary: dict) -> str:
    """A finished run in a few words: its solves and position RMSE."""
    rmse = summary.get("payload_position_rmse_m")
    words = [f"{summary.get('nmpc_solves', 0)} solves"] if summary.get("nmpc_solves") else []
    words.append(f"position RMSE {100 * rmse:.2f} cm" if isinstance(rmse, float) else "no samples")
    if summary.get("stopped_because"):
        words.append(f"stopped: {summary['stopped_because']}")
    return ", ".join(words)
