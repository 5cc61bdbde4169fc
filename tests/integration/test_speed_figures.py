"""``drake-etnmpc bench --figures`` (analysis/speed_figures.py): its flags, and the anchors'
handling when casadi or the anchor script is missing or fails. (The figures themselves are
timings: they live in the bench's JSON and docs/speed.md, never in an assertion.)"""
import textwrap

import pytest

from drake_etnmpc.analysis import speed_figures as sf
from tests.cli_main import assert_one_line_error, run_main


run = run_main  # the command line through ``main`` in this process (tests/cli_main.py)


@pytest.mark.parametrize("args, words", [
    (["bench", "--figures", "--solver", "osqp"], ["--solver", "bench --figures"]),
    (["bench", "--figures", "--quads", "8"], ["--quads", "bench --figures"]),
    (["bench", "--figures", "--loop"], ["--figures", "choose one"]),
    (["bench", "--anchors", "/tmp"], ["--anchors", "only with --figures"]),
    (["bench", "--loop", "--baseline-rev", "HEAD"], ["--baseline-rev", "only with --figures"]),
    (["bench", "--figures", "--anchors", "/no/such/folder"], ["--anchors /no/such/folder", "not a folder"]),
])
def test_figures_flags_refused_with_one_line(args, words):
    rc, out, err = run(*args)
    assert_one_line_error(rc, err, *words)


def test_missing_anchor_script_is_reported(tmp_path):
    out = sf.run_anchor(tmp_path, "sqp")
    assert "missing" in out and sf.ANCHOR_SCRIPT in out["missing"]
    assert "missing" in sf.run_anchor(None, "ipopt")


def test_missing_casadi_is_reported(tmp_path, monkeypatch):
    (tmp_path / sf.ANCHOR_SCRIPT).write_text("import casadi\n")
    real = sf.importlib.util.find_spec
    monkeypatch.setattr(sf.importlib.util, "find_spec", lambda name, *a: None if name == "casadi" else real(name, *a))
    assert "casadi is not installed" in sf.run_anchor(tmp_path, "sqp")["missing"]


def test_anchor_output_is_parsed_and_a_failure_reported(tmp_path):
    pytest.importorskip("casadi")
    # A stand-in anchor with the real one's interface: build() -> (opti, X, U, X0, Xref, Fh) and
    # circle_ref(t0, N, dt); a trivial QP in CasADi's Opti.
    (tmp_path / sf.ANCHOR_SCRIPT).write_text(textwrap.dedent("""
        import casadi as ca
        import numpy as np

        def build(N=20, dt=0.1, solver="ipopt"):
            if solver == "bad":
                raise RuntimeError("anchor broke")
            opti = ca.Opti()
            X = opti.variable(13, N + 1); U = opti.variable(2, N)
            X0 = opti.parameter(13); Xref = opti.parameter(13, N + 1)
            opti.minimize(ca.sumsqr(X - Xref) + ca.sumsqr(U))
            opti.subject_to(X[:, 0] == X0)
            opti.solver("ipopt", {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes"})
            return opti, X, U, X0, Xref, ca.DM([1.0, 2.0])

        def circle_ref(t0, N, dt):
            return np.zeros((13, N + 1))
    """))
    out = sf.run_anchor(tmp_path, "ipopt", horizon=5)
    assert out["solver"] == "ipopt" and out["N"] == 5
    assert out["warm_median_s"] > 0 and out["warm_median_cpu_s"] > 0 and abs(out["cost"] - 0.0) < 1e-6
    bad = sf.run_anchor(tmp_path, "bad")
    assert bad["missing"].startswith("the anchor failed") and "anchor broke" in bad["missing"]


def test_ratio_says_why_it_is_missing():
    assert sf.figure_ratio(3.0, 12.0) == {"value": 0.25}
    assert sf.figure_ratio(3.0, None, "casadi is not installed")["missing"] == "casadi is not installed"
    assert sf.figure_ratio(None, 2.0)["value"] is None
