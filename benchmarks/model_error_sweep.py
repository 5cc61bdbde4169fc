"""Which tests fail when one physical parameter of one controller's model is 1 % off (issue #17).

    PYTHONPATH=$PWD python benchmarks/model_error_sweep.py [--factor 1.01] [--jobs 2]
        [--closed-loop missed|all|none] [--only PARAMETER:COMPONENT ...] [--out docs/model-error-sweep.md]

For every (parameter, component) pair of :data:`PAIRS` (the parameters each component reads
from the team's ``SystemParams``), the tests of :data:`UNIT_TESTS` are run with the pytest
plugin tests/model_error.py: the component's controllers are built from the team with that
parameter scaled by ``--factor`` while the plant keeps the true value. Then the closed-loop
reference checks (tests/integration/test_closed_loop_reference.py and
test_closed_loop_model_error.py: 1 % of the recorded numbers, counts exactly) for the pairs no unit test caught (``--closed-loop missed``, the default), for
every pair (``all``) or none. A first run with no perturbation (factor 1) must fail nothing.
The table (parameter, component, failing tests) goes to stdout and to ``--out`` (markdown).
Exit status 1 when a pair fails no test.
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.model_error import ENV, PARAMETERS  # noqa: E402

PAYLOAD = ("payload_mass", "payload_inertia_x", "payload_inertia_y", "payload_inertia_z")
#: Component -> the parameters its constructor reads (control/, nmpc/ at the branch point).
READS = {
    "nmpc": PAYLOAD + ("gravity", "attachments", "cable_lengths"),
    "allocator": PAYLOAD + ("attachments",),
    "cable": ("payload_mass", "gravity", "attachments", "cable_lengths", "quad_mass", "quad_inertia_x",
              "quad_inertia_y", "quad_inertia_z"),
    "geometric": PAYLOAD + ("gravity",),  # its attachments set only the size of its (zero) λ output
}
PAIRS = [(p, c) for c, ps in READS.items() for p in ps]
assert all(p in PARAMETERS for p, _ in PAIRS)

#: The unit tests of the controllers and their models (each test file of tests/unit that builds one).
UNIT_TESTS = ["tests/unit/test_allocation.py", "tests/unit/test_cable_controller.py",
              "tests/unit/test_cable_controller_motion.py", "tests/unit/test_payload_controller.py",
              "tests/unit/test_controller_models.py", "tests/unit/test_et_nmpc.py", "tests/unit/test_ancillary.py",
              "tests/unit/test_diagram.py"]
#: Failing tests named per row of the table (the count of the others follows).
SHOWN = 4
CLOSED_LOOP_TESTS = ["tests/integration/test_closed_loop_reference.py::test_closed_loop_matches_reference",
                     "tests/integration/test_closed_loop_model_error.py"]


def run_tests(tests: list[str], value: str | None) -> tuple[list[str], float]:
    """The failing test ids of ``pytest tests`` with ``ETNMPC_MODEL_ERROR=value``, and the wall time."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    env.pop(ENV, None)
    if value:
        env[ENV] = value
    cmd = [sys.executable, "-m", "pytest", "-q", "-rfE", "-n", "0", "-p", "no:cacheprovider", "-p", "tests.model_error",
           *tests]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True).stdout
    failed = sorted(set(re.findall(r"^(?:FAILED|ERROR) (\S+)", out, flags=re.M)))
    if not failed and not re.search(r"\d+ passed", out):
        failed = [f"<no test ran: {out.strip().splitlines()[-1] if out.strip() else 'no output'}>"]
    return failed, time.perf_counter() - t0


def short(test_id: str) -> str:
    path, _, name = test_id.partition("::")
    return f"{Path(path).stem}::{name}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--factor", type=float, default=1.01)
    parser.add_argument("--jobs", type=int, default=2, help="pytest processes at a time")
    parser.add_argument("--closed-loop", choices=("missed", "all", "none"), default="missed")
    parser.add_argument("--only", action="append", help="PARAMETER:COMPONENT, repeatable; default every pair")
    parser.add_argument("--out", help="write the table here (markdown)")
    args = parser.parse_args(argv)
    pairs = [tuple(s.split(":")) for s in args.only] if args.only else PAIRS
    base, dt = run_tests(UNIT_TESTS, None)
    print(f"no perturbation: {len(base)} failing ({dt:.0f} s) {base}", file=sys.stderr)
    if base:
        return 1

    def one(pair):
        p, c = pair
        value = f"{p}:{args.factor}:{c}"
        unit, t_unit = run_tests(UNIT_TESTS, value)
        loop, t_loop = [], 0.0
        if args.closed_loop == "all" or (args.closed_loop == "missed" and not unit):
            loop, t_loop = run_tests(CLOSED_LOOP_TESTS, value)
        print(f"{p:18s} {c:10s} unit {len(unit):2d} ({t_unit:.0f} s) closed loop {len(loop):2d} ({t_loop:.0f} s)",
              file=sys.stderr, flush=True)
        return p, c, unit, loop

    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        rows = list(pool.map(one, pairs))
    lines = [f"| parameter (× {args.factor}) | controller model perturbed | failing tests |", "|---|---|---|"]
    missed = 0
    for p, c, unit, loop in rows:
        names = [short(t) for t in unit + loop]
        missed += not names
        shown = "<br>".join(names[:SHOWN]) + (f"<br>(+{len(names) - SHOWN} more)" if len(names) > SHOWN else "")
        lines.append(f"| {p} | {c} | {shown if names else '**none**'} |")
    table = "\n".join(lines) + "\n"
    print(table)
    if args.out:
        Path(args.out).write_text(table)
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
