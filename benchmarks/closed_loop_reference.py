"""Record the closed-loop numbers of every built-in scenario (the reference of the speed work).

    PYTHONPATH=$PWD python benchmarks/closed_loop_reference.py [--out tests/data/closed_loop_reference.json]
                                                               [--scenario NAME ...] [--jobs 2]
    PYTHONPATH=$PWD python benchmarks/closed_loop_reference.py --check [--scenario NAME ...] [--run LABEL]
    PYTHONPATH=$PWD python benchmarks/closed_loop_reference.py --merge --scenario paper-circle --run periodic-nmpc-osqp

For every built-in scenario, two runs of the scenario's own duration (15 s unless it says
otherwise): the geometric controller and the event-triggered NMPC with the ``medium`` trigger
and OSQP. Each run records the position RMSE (whole run and after the 2 s settle), the
attitude RMSE, the largest cable length error, the tension range and the NMPC's solve and
failure counts. tests/integration/test_closed_loop_reference.py re-runs a few fast entries and checks
them within 1 % (counts exactly), so a speed change that moves the physics shows; ``--check``
runs the given entries (default all) again and compares them with the file the same way,
printing the largest relative difference of each (exit status 1 when one is off; the
fields of ``INFO`` are printed, not compared). ``--merge`` runs the given entries and writes them
into the file, keeping the others. Every write appends to the file's ``recorded`` list the
entries it wrote with the command, the git revision and the date (UTC).

:data:`EXTRA_RUNS` are recorded for some scenarios only: the periodic NMPC on paper-circle, the
baseline whose numbers tests/integration/test_closed_loop_model_error.py checks on the suite's
own run of it (issue #17).
"""
from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

#: The runs of every scenario: label -> (controller, solver, trigger).
RUNS = {"geometric": ("geometric", None, None), "etnmpc-medium-osqp": ("etnmpc", "osqp", "medium")}
#: Runs recorded for the listed scenarios only: label -> ((controller, solver, trigger), scenarios).
EXTRA_RUNS = {"periodic-nmpc-osqp": (("periodic-nmpc", "osqp", None), ("paper-circle",))}


def run_spec(label: str) -> tuple:
    """``(controller, solver, trigger)`` of a label of :data:`RUNS` or :data:`EXTRA_RUNS`."""
    return RUNS[label] if label in RUNS else EXTRA_RUNS[label][0]

#: Summary fields recorded per run.
FIELDS = ("payload_position_rmse_m", "payload_position_rmse_after_settle_m", "payload_attitude_rmse_rad",
          "max_cable_length_error_m", "min_cable_tension_n", "max_cable_tension_n", "nmpc_solves",
          "nmpc_failures", "slack_events")


def run_entry(scenario: str, label: str) -> dict:
    """The recorded numbers of one run (``RUNS[label]`` on ``scenario``)."""
    from drake_etnmpc import simulate

    controller, solver, trigger = run_spec(label)
    return entry(simulate(scenario, controller, solver=solver, trigger=trigger).summary)


def entry(s: dict) -> dict:
    """The recorded numbers of a run's summary ``s``."""
    out = {k: s.get(k) for k in FIELDS}
    out["duration_s"] = s["duration_s"]
    out["completed"] = s.get("completed", True)
    return out


#: Relative tolerance of the recorded floats; absolute floors for numbers recorded as ~0.
RTOL = 0.01
ATOL = {"max_cable_length_error_m": 1e-7, "payload_position_rmse_after_settle_m": 1e-6,
        "payload_position_rmse_m": 1e-6, "payload_attitude_rmse_rad": 1e-6}
#: Fields compared exactly.
EXACT = ("nmpc_solves", "nmpc_failures", "completed")
#: Fields recorded and printed but not compared: the 64 Hz log's count of taut-to-slack
#: transitions, which the chattering cables of thrust-loss make sensitive to rounding (the
#: compiled NMPC kernels' 1e-12 differences moved it from 120 to 123 there, every other number
#: within 2.3e-4; with the numpy model the run is bitwise the reference).
INFO = ("slack_events",)
#: A recorded run whose position RMSE after the settle exceeds this (m) diverged in the
#: reference itself (comm-delay with the ET-NMPC: 86 m, 76 of 113 solves failed): a chaotic
#: trajectory that rounding differences move by more than 1 %, so it is compared for
#: information only (``--check`` prints it, and says so).
DIVERGED_M = 1.0


def compare(got: dict, want: dict) -> tuple[list, float]:
    """The fields of ``got`` off the recorded ``want`` and the largest relative difference."""
    bad, worst = [], 0.0
    for key, w in want.items():
        g = got[key]
        if key in INFO:
            continue
        if key in EXACT or not isinstance(w, float):
            if g != w:
                bad.append((key, g, w))
            continue
        diff = abs(g - w)
        worst = max(worst, diff / abs(w) if w else 0.0 if diff == 0 else float("inf"))
        if diff > max(RTOL * abs(w), ATOL.get(key, 0.0)):
            bad.append((key, g, w))
    return bad, worst


def provenance(argv, jobs) -> dict:
    """The entries written, the command that wrote them, the git revision and the date."""
    import datetime
    import subprocess

    root = Path(__file__).resolve().parents[1]
    rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True).stdout.strip()
    # "+changes": the package or this script differ from the revision (what computed the numbers).
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "drake_etnmpc",
                            "benchmarks/closed_loop_reference.py"], cwd=root, capture_output=True,
                           text=True).stdout.strip()
    return {"entries": [f"{n}/{label}" for n, label in jobs],
            "command": "python benchmarks/closed_loop_reference.py " + " ".join(argv),
            "revision": rev + ("+changes" if dirty else ""),
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")}


def main(argv=None) -> int:
    from drake_etnmpc.config.loading import builtin_scenarios

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "tests" / "data"
                                             / "closed_loop_reference.json"))
    parser.add_argument("--scenario", action="append", help="repeatable; default every built-in scenario")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes")
    parser.add_argument("--check", action="store_true", help="compare with the file instead of writing it")
    parser.add_argument("--merge", action="store_true", help="write the entries run into the file, keeping the others")
    parser.add_argument("--run", action="append", choices=tuple(RUNS) + tuple(EXTRA_RUNS),
                        help="repeatable; default every run of each scenario")
    args = parser.parse_args(argv)
    argv = sys.argv[1:] if argv is None else list(argv)
    names = args.scenario or sorted(builtin_scenarios())
    default = [*RUNS, *(label for label, (_, only) in EXTRA_RUNS.items())]
    jobs = [(n, label) for n in names for label in (args.run or default)
            if label in RUNS or n in EXTRA_RUNS[label][1]]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(run_entry, *zip(*jobs)))
    if args.check:
        ref = json.loads(Path(args.out).read_text())["scenarios"]
        failed = 0
        for (n, label), r in zip(jobs, results):
            bad, worst = compare(r, ref[n][label])
            diverged = ref[n][label]["payload_position_rmse_after_settle_m"] > DIVERGED_M
            shown = label + (" (diverged in the reference: not compared)" if diverged else "")
            failed += bool(bad) and not diverged
            info = " ".join(f"{k} {r[k]} (was {ref[n][label][k]})" for k in INFO if r[k] != ref[n][label][k])
            print(f"{n:24s} {shown:20s} {'OK ' if not bad else 'OFF'} largest relative difference {worst:.2e}"
                  + ("" if not bad else f"  {bad}") + (f"  [{info}]" if info else ""))
        return 1 if failed else 0
    out = Path(args.out)
    old = json.loads(out.read_text()) if args.merge else {}
    table: dict = old.get("scenarios", {})
    for (n, label), r in zip(jobs, results):
        table.setdefault(n, {})[label] = r
    runs = {k: list(v) for k, v in RUNS.items()}
    extra = {k: {"run": list(spec), "scenarios": list(only)} for k, (spec, only) in EXTRA_RUNS.items()}
    recorded = old.get("recorded", []) + [provenance(argv, jobs)]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"runs": runs, "extra_runs": extra, "scenarios": table, "recorded": recorded},
                              indent=1) + "\n")
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
