"""compare: every file written with every field filled; solves ordered loose < medium < tight < periodic."""
import json

import numpy as np
import pytest
from PIL import Image

from drake_etnmpc import load_scenario
from drake_etnmpc.analysis.compare import COLUMNS, RUNS, run_compare
from drake_etnmpc.simulation import prepare_scenario

DURATION = 4.0


@pytest.fixture(scope="module")
def compare_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    table = run_compare(prepare_scenario("paper-circle", solver="osqp"), out, duration=DURATION, progress=False)
    return out, table


# Both tests read one run_compare: one worker.
COMPARE = pytest.mark.xdist_group("compare-4s")


@COMPARE
def test_files_and_fields(compare_out):
    out, table = compare_out
    rows = json.loads((out / "compare.json").read_text())
    assert [r["run"] for r in rows] == [r[0] for r in RUNS]
    md = (out / "compare.md").read_text()
    for label, _, _ in RUNS:
        assert label in md and label in table
        assert (out / label / "summary.json").is_file() and (out / label / "trajectory.npz").is_file()
    # every table cell is filled for the NMPC runs (the geometric run has no solves / solve times)
    for line in md.splitlines():
        if line.startswith("| etnmpc") or line.startswith("| periodic"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            assert len(cells) == len(COLUMNS) and "–" not in cells, line
    for name in ("compare_paths.png", "compare_errors.png", "compare_solve_raster.png", "compare_horizons.png",
                 "compare_tensions.png"):
        img = Image.open(out / name)
        assert img.size[0] > 400 and img.size[1] > 100
        assert np.asarray(img.convert("L")).std() > 5


@COMPARE
def test_solve_count_ordering(compare_out):
    out, _ = compare_out
    rows = {r["run"]: r for r in json.loads((out / "compare.json").read_text())}
    n = [rows[k]["nmpc_solves"] for k in ("etnmpc-loose", "etnmpc-medium", "etnmpc-tight", "periodic-nmpc")]
    assert n[0] < n[1] < n[2] < n[3], n  # measured 8 < 12 < 24 < 40
    # periodic: exactly one solve per dt = 0.1 s over the run (as test_closed_loop_nmpc asserts)
    assert n[3] == round(DURATION / load_scenario("paper-circle").nmpc.dt), n
    assert rows["geometric"]["nmpc_solves"] == 0
