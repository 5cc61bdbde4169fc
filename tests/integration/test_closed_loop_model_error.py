"""paper-circle's periodic NMPC and medium ET-NMPC (OSQP, 15 s) against the recorded reference
(issue #17), on the suite's own runs of them (test_closed_loop_nmpc.py simulates them once per
session; no run of its own here).

The reference is tests/data/closed_loop_reference.json (written by
benchmarks/closed_loop_reference.py; the periodic entry with ``--merge``, its command, revision
and date in the file's ``recorded`` list). Bound: the script's ``compare``, every recorded number
within 1 % (RMSEs, attitude, tensions, length error), the solve and failure counts exactly. Why
1 %: the runs are deterministic, and what moved them between builds is rounding (the compiled
NMPC kernels moved the ET run by at most 2.3e-4 relative, docs/speed.md), while a 1 % error in
the NMPC's model moves them by far more (gravity: the periodic RMSE after 2 s from 0.28 to
12.4 mm, issue #17; the sweep's table in docs/testing.md lists what each parameter does). The
5 cm tracking bound of test_closed_loop_nmpc.py stays the physical requirement; this is the
regression check against a reference that the issue asked for.
"""
import importlib.util
import json
from pathlib import Path

import pytest

from tests.runs import PAPER_CIRCLE_15S

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = ROOT / "tests" / "data" / "closed_loop_reference.json"
#: label in the reference -> the suite's run (controller, options), 15 s like the reference.
RUNS = {"periodic-nmpc-osqp": ("periodic-nmpc", {"solver": "osqp"}),
        "etnmpc-medium-osqp": ("etnmpc", {"solver": "osqp", "trigger": "medium"})}

pytestmark = PAPER_CIRCLE_15S


def _script():
    spec = importlib.util.spec_from_file_location("closed_loop_reference", ROOT / "benchmarks" / "closed_loop_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("label", sorted(RUNS))
def test_paper_circle_nmpc_matches_the_reference(closed_loop_runs, label):
    mod = _script()
    want = json.loads(REFERENCE.read_text())["scenarios"]["paper-circle"][label]
    controller, options = RUNS[label]
    assert mod.run_spec(label)[0] == controller and want["duration_s"] == 15.0
    s = closed_loop_runs.summary("paper-circle", controller, 15.0, **options)
    got = {k: s.get(k) for k in mod.FIELDS} | {"duration_s": s["duration_s"], "completed": s.get("completed", True)}
    bad, worst = mod.compare(got, want)
    assert bad == [], f"off the reference (largest relative difference {worst:.2e}): {bad}"
