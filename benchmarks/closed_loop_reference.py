"""Record the closed-loop numbers of every built-in scenario (the reference of the speed work).

    PYTHONPATH=$PWD python benchmarks/closed_loop_reference.py [--out tests/data/closed_loop_reference.json]
                                                               [--scenario NAME ...] [--jobs 2]

For every built-in scenario, two runs of the scenario's own duration (15 s unless it says
otherwise): the geometric controller and the event-triggered NMPC with the ``medium`` trigger
and OSQP. Each run records the position RMSE (whole run and after the 2 s settle), the
attitude RMSE, the largest cable length error, the tension range and the NMPC's solve and
failure counts. tests/test_closed_loop_reference.py re-runs a few fast entries and checks
them within 1 % (counts exactly), so a speed change that moves the physics shows.
"""
from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

#: The runs of every scenario: label -> (controller, solver, trigger).
RUNS = {"geometric": ("geometric", None, None), "etnmpc-medium-osqp": ("etnmpc", "osqp", "medium")}

#: Summary fields recorded per run.
FIELDS = ("payload_position_rmse_m", "payload_position_rmse_after_settle_m", "payload_attitude_rmse_rad",
          "max_cable_length_error_m", "min_cable_tension_n", "max_cable_tension_n", "nmpc_solves",
          "nmpc_failures", "slack_events")


def run_entry(scenario: str, label: str) -> dict:
    """The recorded numbers of one run (``RUNS[label]`` on ``scenario``)."""
    from drake_etnmpc import simulate

    controller, solver, trigger = RUNS[label]
    result = simulate(scenario, controller, solver=solver, trigger=trigger)
    s = result.summary
    out = {k: s.get(k) for k in FIELDS}
    out["duration_s"] = s["duration_s"]
    out["completed"] = s.get("completed", True)
    return out


def main(argv=None) -> int:
    from drake_etnmpc.config.loading import builtin_scenarios

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "tests" / "data"
                                             / "closed_loop_reference.json"))
    parser.add_argument("--scenario", action="append", help="repeatable; default every built-in scenario")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes")
    args = parser.parse_args(argv)
    names = args.scenario or sorted(builtin_scenarios())
    jobs = [(n, label) for n in names for label in RUNS]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(run_entry, *zip(*jobs)))
    table: dict = {}
    for (n, label), r in zip(jobs, results):
        table.setdefault(n, {})[label] = r
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"runs": {k: list(v) for k, v in RUNS.items()}, "scenarios": table}, indent=1) + "\n")
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
