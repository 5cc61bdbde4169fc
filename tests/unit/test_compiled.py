"""The one numba policy (drake_etnmpc/core/compiled.py): the only module that imports numba, and
every kernel compiled by it (nopython, cached on disk), the helpers inlined."""
import ast
from pathlib import Path

import pytest

from drake_etnmpc.control import allocation, cable_controller
from drake_etnmpc.plant import kernel

PACKAGE = Path(__file__).resolve().parents[2] / "drake_etnmpc"


def test_only_core_compiled_imports_numba():
    importers = []
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if any(n == "numba" or n.startswith("numba.") for n in names):
                importers.append(path.relative_to(PACKAGE).as_posix())
    assert importers == ["core/compiled.py"]


@pytest.mark.parametrize("fn, inline", [
    (kernel.taut_dynamics, False),
    (kernel.length_errors, False),
    (kernel.state_mode_margin, False),
    (kernel.normalise_quaternions, False),
    (kernel._unit_rotation, True),
    (allocation._allocation_core_compiled, False),
    (cable_controller._law_core_compiled, False),
    (cable_controller._command_compiled, False),
], ids=["taut_dynamics", "length_errors", "state_mode_margin", "normalise_quaternions", "unit_rotation", "allocation", "cable_law", "cable_command"])
def test_kernels_are_compiled_by_the_policy(fn, inline):
    assert fn.targetoptions["nopython"] is True
    assert fn.stats.cache_path is not None  # cache=True: machine code kept on disk
    assert (fn.targetoptions.get("inline") == "always") == inline
