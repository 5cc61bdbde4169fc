"""``drake-etnmpc compare --suite realistic``: the paper's scheme and the robust variant under faults.

Every scenario of :data:`SCENARIOS` (the built-in fault scenarios a real team meets) runs with each
controller of :data:`RUNS`: the periodic NMPC with and without ``--robust``, the event-triggered
NMPC under the three trigger conditions, and loose and medium with ``--robust`` (docs/robust.md).
Writes, in the output directory,

* ``realistic.json``: every run's summary (``scenario`` and ``run`` name it), rewritten after each
  run, so that an interrupted suite keeps what finished;
* ``realistic.md``: one row per run (solves, RMSE after 2 s, max error, failures) and, for the
  robust event-triggered rows, whether they meet the issue's target (at most 50 solves per 15 s,
  scaled with the duration, and an RMSE after 2 s at most 1.1x the better periodic run's); then,
  for the robust runs under a push that stays on (constant-push), the external force estimate
  3 s after its start and its largest error from then on, against 10 % of the push;
* ``realistic.png``: solves against RMSE after 2 s, one panel per scenario.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Callable

from drake_etnmpc.core.plain import jsonable
from drake_etnmpc.core.text import notifier

__all__ = ["SCENARIOS", "RUNS", "SuiteInterrupted", "run_realistic_suite", "suite_table", "suite_figure",
           "meets_target", "TARGET_SOLVES_PER_S", "TARGET_RMSE_RATIO", "TARGET_FORCE_ERROR_RATIO"]

#: The suite's scenarios (built-in names).
SCENARIOS = ("sensor-noise", "mocap-noise", "wind-gust", "mass-change", "constant-push", "comm-loss")
#: (label, controller, trigger preset, robust)
RUNS = (
    ("periodic", "periodic-nmpc", None, False),
    ("periodic --robust", "periodic-nmpc", None, True),
    ("ET loose", "etnmpc", "loose", False),
    ("ET medium", "etnmpc", "medium", False),
    ("ET tight", "etnmpc", "tight", False),
    ("ET loose --robust", "etnmpc", "loose", True),
    ("ET medium --robust", "etnmpc", "medium", True),
)
#: The issue's targets for the robust event-triggered runs: 50 solves per 15 s, 1.1x periodic.
TARGET_SOLVES_PER_S = 50.0 / 15.0
TARGET_RMSE_RATIO = 1.1
#: ... and for the force estimate of a constant push: within 10 % of it from 3 s after its start.
TARGET_FORCE_ERROR_RATIO = 0.1


class SuiteInterrupted(KeyboardInterrupt):
    """Ctrl-C during the suite; the runs so far were written."""


def _rmse(s: dict) -> float:
    v = s.get("payload_position_rmse_after_settle_m")
    return float(v) if isinstance(v, (int, float)) else math.nan


def meets_target(row: dict, rows: list[dict]) -> bool | None:
    """Whether a robust event-triggered ``row`` meets the targets against the periodic runs of its
    scenario in ``rows`` (None for the other runs, or without both periodic runs)."""
    if not (row["run"].startswith("ET") and row["run"].endswith("--robust")):
        return None
    periodic = [_rmse(r) for r in rows if r["scenario"] == row["scenario"] and r["run"].startswith("periodic")]
    if len(periodic) < 2 or not all(math.isfinite(v) for v in periodic):
        return None
    limit = TARGET_SOLVES_PER_S * float(row.get("duration_s", 15.0))
    return bool(row.get("nmpc_solves", 0) <= limit + 1e-9 and _rmse(row) <= TARGET_RMSE_RATIO * min(periodic))


def suite_table(rows: list[dict]) -> str:
    """The Markdown table of the suite's rows."""
    lines = ["| scenario | run | solves | RMSE after 2 s [mm] | max err [mm] | failures | target |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        ok = meets_target(r, rows)
        mark = "" if ok is None else ("met" if ok else "**not met**")
        stopped = f" (stopped at {r.get('duration_s', 0.0):.2f} s)" if r.get("completed") is False else ""
        mx = r.get("payload_position_max_error_m")
        lines.append(f"| {r['scenario']} | {r['run']}{stopped} | {r.get('nmpc_solves', 0)} | {1e3 * _rmse(r):.2f} | "
                     f"{1e3 * mx if isinstance(mx, (int, float)) else math.nan:.1f} | {r.get('nmpc_failures', 0)} | "
                     f"{mark} |")
    pushed = [r for r in rows if isinstance((r.get("robust") or {}).get("external_force_error_max_from_3s_n"), float)]
    if pushed:
        lines += ["", "The force estimate of a constant push (the external estimator, docs/robust.md):", "",
                  "| scenario | run | push [N] | estimate 3 s after its start [N] | largest error from then [N] "
                  "| target |", "|---|---|---|---|---|---|"]
        for r in pushed:
            rb = r["robust"]
            push = rb["disturbance_true"][:3]
            ok = rb["external_force_error_max_from_3s_n"] <= TARGET_FORCE_ERROR_RATIO * math.hypot(*push)
            lines.append(f"| {r['scenario']} | {r['run']} | {_vec(push)} | {_vec(rb['external_force_at_3s'])} | "
                         f"{rb['external_force_error_max_from_3s_n']:.3f} | {'met' if ok else '**not met**'} |")
    return "\n".join(lines) + "\n"


def _vec(v) -> str:
    return "(" + ", ".join(f"{x:.3f}" for x in v) + ")"


def suite_figure(rows: list[dict], path) -> Path:
    """Solves against RMSE after 2 s (mm), one panel per scenario, with the targets' region."""
    from drake_etnmpc.analysis.style import save_figure
    import matplotlib.pyplot as plt  # after style, which selects the Agg backend

    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    cols = min(3, max(1, len(scenarios)))
    fig, axes = plt.subplots(math.ceil(len(scenarios) / cols), cols, figsize=(4.2 * cols, 3.4 * math.ceil(
        len(scenarios) / cols)), squeeze=False)
    colour = {label: i for i, (label, *_) in enumerate(RUNS)}  # one colour per run across panels
    for ax, name in zip(axes.ravel(), scenarios):
        mine = [r for r in rows if r["scenario"] == name]
        for k, r in enumerate(mine):
            robust = r["run"].endswith("--robust")
            ax.scatter(r.get("nmpc_solves", 0), 1e3 * _rmse(r), marker="o" if robust else "s",
                       color=f"C{colour.get(r['run'], k)}", label=r["run"], zorder=3)
        periodic = [_rmse(r) for r in mine if r["run"].startswith("periodic")]
        if periodic and all(math.isfinite(v) for v in periodic):
            ax.axhline(1e3 * TARGET_RMSE_RATIO * min(periodic), color="0.5", ls=":", lw=1,
                       label=f"{TARGET_RMSE_RATIO:g}x best periodic")
        ax.axvline(TARGET_SOLVES_PER_S * float(mine[0].get("duration_s", 15.0)), color="0.5", ls="--", lw=1,
                   label="target solves")
        if any(_rmse(r) > 0 for r in mine):  # (a run shorter than 2 s has no RMSE after 2 s)
            ax.set_yscale("log")
        ax.set_title(name), ax.grid(alpha=0.3)
        ax.set_xlabel("solves"), ax.set_ylabel("RMSE after 2 s [mm]")
    for ax in axes.ravel()[len(scenarios):]:
        ax.set_visible(False)
    axes.ravel()[0].legend(fontsize=6)
    return save_figure(fig, path)


def run_realistic_suite(out_dir, *, duration: float | None = None, solver: str | None = "osqp",
                        scenarios=SCENARIOS, runs=RUNS, progress: bool = True,
                        say: Callable[[str], None] | None = None) -> tuple[list[dict], str]:
    """Run the suite; write ``realistic.json``, ``.md`` and ``.png``; return ``(rows, table)``.

    ``solver``: the NMPC solver of every run (default OSQP, the real-time one; None: each
    scenario's). Ctrl-C writes the runs that finished and raises :class:`SuiteInterrupted`.
    """
    from drake_etnmpc.simulation import prepare_scenario, simulate

    if say is None:
        say = notifier("compare") if progress else (lambda text: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    total = len(scenarios) * len(runs)
    say(f"suite realistic: {len(scenarios)} scenarios x {len(runs)} runs = {total} runs")
    rows: list[dict] = []

    def write(final: bool) -> str:
        (out / "realistic.json").write_text(json.dumps(jsonable(rows), indent=2) + "\n")
        table = suite_table(rows)
        (out / "realistic.md").write_text("# The realistic suite\n\n" + table +
                                          ("\n![solves against RMSE](realistic.png)\n" if final else ""))
        return table

    k = 0
    try:
        for name in scenarios:
            for label, controller, preset, robust in runs:
                k += 1
                sc = prepare_scenario(name, solver=solver, trigger=preset, robust=robust)
                res = simulate(sc, controller, duration, progress=progress, progress_label=f"{name} {label} ({k}/{total})")
                s = dict(res.summary, scenario=name, run=label)
                if s.get("stopped_because") == "interrupted":
                    raise KeyboardInterrupt
                rows.append(s)
                say(f"{name} {label} ({k}/{total}): {s.get('nmpc_solves', 0)} solves, RMSE after 2 s "
                    f"{1e3 * _rmse(s):.2f} mm")
                write(False)
    except KeyboardInterrupt:
        write(False)
        raise SuiteInterrupted() from None
    table = write(True)
    if rows:
        suite_figure(rows, out / "realistic.png")
    return rows, table
