"""``drake-etnmpc ARGS`` run through ``drake_etnmpc.cli.main`` in the test's own process.

The command line's behaviour (exit status, one-line errors, what is printed) is ``main``'s:
``python -m drake_etnmpc`` only calls it. Running it here spares each case a new interpreter
importing pydrake and loading the compiled kernels; the tests about the process itself (the
``python -m`` entry, dask's worker processes, signals) still start one (tests/integration/test_cli.py).
"""
from __future__ import annotations

import contextlib
import io
import subprocess
import sys


def run_main(*args) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of ``drake-etnmpc ARGS``."""
    from drake_etnmpc.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(list(args))
        except SystemExit as e:  # argparse's own exits (--version, --help)
            rc = e.code if isinstance(e.code, int) else 1
    return rc, out.getvalue(), err.getvalue()


def run_process(*args) -> tuple[int, str, str]:
    """``python -m drake_etnmpc ARGS`` as a new process: (exit status, stdout, stderr)."""
    p = subprocess.run([sys.executable, "-m", "drake_etnmpc", *args], capture_output=True, text=True, timeout=300)
    return p.returncode, p.stdout, p.stderr


def assert_one_line_error(rc: int, err: str, *words: str) -> None:
    """Exit status 2, no traceback, one non-blank stderr line holding every word."""
    assert rc == 2, err
    assert "Traceback" not in err
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert len(lines) == 1, err
    for w in words:
        assert w in lines[0], (w, lines[0])
