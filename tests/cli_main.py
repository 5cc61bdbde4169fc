"""``drake-etnmpc ARGS`` run through ``drake_etnmpc.cli.main`` in the test's own process.

The command line's behaviour (exit status, one-line errors, what is printed) is ``main``'s:
``python -m drake_etnmpc`` only calls it. Running it here spares each case a new interpreter
importing pydrake and loading the compiled kernels; the tests about the process itself (the
``python -m`` entry, dask's worker processes, signals) still start one (tests/integration/test_cli.py).
"""
from __future__ import annotations

import contextlib
import io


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
