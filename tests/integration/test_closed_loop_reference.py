"""The closed loop's numbers against the reference recorded before the speed work.

tests/data/closed_loop_reference.json is written by benchmarks/closed_loop_reference.py (every
built-in scenario, the geometric controller and the ET-NMPC with the medium trigger and OSQP,
the scenario's duration). A speed change must not change what is computed: here a few fast
entries are run again and every recorded number must agree within 1 % (the issue's bound), the
solve and failure counts exactly (``compare`` of the script, which ``--check`` uses for the whole
table).
"""
import importlib.util
import json
from pathlib import Path

import pytest

from drake_etnmpc.config.loading import load_scenario
from tests.runs import PAPER_CIRCLE_15S

REFERENCE = Path(__file__).resolve().parents[1] / "data" / "closed_loop_reference.json"

#: Entries that cover the NMPC, a fault section, the smallest team and cable events (slack and
#: jerk: thrust-loss).
CASES = [("wind-gust", "geometric"), ("wind-gust", "etnmpc-medium-osqp"), ("triangle-3", "geometric"),
         ("paper-circle", "etnmpc-medium-osqp"), ("thrust-loss", "geometric")]


def _load():
    return json.loads(REFERENCE.read_text())


def test_reference_covers_every_builtin_scenario():
    from drake_etnmpc.config.loading import builtin_scenarios

    ref = _load()
    assert sorted(ref["scenarios"]) == sorted(builtin_scenarios())
    for name, runs in ref["scenarios"].items():
        extra = {k for k, v in ref.get("extra_runs", {}).items() if name in v["scenarios"]}
        assert set(runs) == set(ref["runs"]) | extra, name
        for label, r in runs.items():
            assert r["completed"], (name, label)


def _script():
    spec = importlib.util.spec_from_file_location(
        "closed_loop_reference", Path(__file__).resolve().parents[2] / "benchmarks" / "closed_loop_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_only_the_diverged_reference_run_is_exempt():
    """``--check`` compares every entry except runs that diverged in the reference itself."""
    mod = _script()
    diverged = [(n, lab) for n, runs in _load()["scenarios"].items() for lab, r in runs.items()
                if r["payload_position_rmse_after_settle_m"] > mod.DIVERGED_M]
    assert diverged == [("comm-delay", "etnmpc-medium-osqp")]


def test_compare_flags_a_changed_number():
    mod = _script()
    want = _load()["scenarios"]["paper-circle"]["etnmpc-medium-osqp"]
    assert mod.compare(dict(want), want) == ([], 0.0)
    moved = dict(want, payload_position_rmse_after_settle_m=want["payload_position_rmse_after_settle_m"] * 1.02)
    assert [b[0] for b in mod.compare(moved, want)[0]] == ["payload_position_rmse_after_settle_m"]
    assert [b[0] for b in mod.compare(dict(want, nmpc_solves=want["nmpc_solves"] + 1), want)[0]] == ["nmpc_solves"]


def _run_entry(mod, closed_loop_runs, name, label):
    """``mod.run_entry(name, label)``: the same ``simulate`` call (the scenario's duration), through
    the session's runs, so that paper-circle's run is test_closed_loop_nmpc's medium OSQP one."""
    controller, solver, trigger = mod.run_spec(label)
    options = {k: v for k, v in (("solver", solver), ("trigger", trigger)) if v is not None}
    duration = load_scenario(name).simulation.duration
    return mod.entry(closed_loop_runs(name, controller, duration, **options).summary)


@pytest.mark.parametrize("name, label", [
    pytest.param(n, lab, marks=[PAPER_CIRCLE_15S] if (n, lab) == ("paper-circle", "etnmpc-medium-osqp") else [],
                 id=f"{n}-{lab}") for n, lab in CASES])
def test_closed_loop_matches_reference(name, label, closed_loop_runs):
    mod = _script()
    want = _load()["scenarios"][name][label]
    bad, _ = mod.compare(_run_entry(mod, closed_loop_runs, name, label), want)
    assert bad == []
