"""Command-line behaviour: bad input gives one line and exit status 2, never a traceback."""
import subprocess
import sys

import pytest


def run(*args, cwd=None):
    p = subprocess.run([sys.executable, "-m", "drake_etnmpc", *args], capture_output=True, text=True, cwd=cwd,
                       timeout=300)
    return p.returncode, p.stdout, p.stderr


def assert_one_line_error(rc, err, *words):
    assert rc == 2, err
    assert "Traceback" not in err
    lines = [l for l in err.strip().splitlines() if l.strip()]
    assert len(lines) == 1, err
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_scenarios_lists_builtins():
    rc, out, err = run("scenarios")
    assert rc == 0, err
    for name in ("paper-circle", "paper-rectangle", "triangle-3", "hexagon-6"):
        assert name in out


@pytest.mark.parametrize(
    "args, words",
    [
        (["simulate", "--controller", "lqr"], ["--controller", "lqr"]),
        (["simulate", "--solver", "cplex"], ["--solver", "cplex"]),
        (["simulate", "--trigger", "sometimes"], ["--trigger", "sometimes"]),
        (["simulate", "--duration", "-1"], ["--duration", "-1"]),
        (["simulate", "--duration", "abc"], ["--duration", "abc"]),
        (["simulate", "--scenario", "no-such-thing"], ["no-such-thing"]),
        (["simulate", "--bogus"], ["--bogus"]),
        (["frobnicate"], ["frobnicate"]),
        (["bench", "--horizon", "0"], ["--horizon"]),
    ],
)
def test_bad_flags(args, words):
    rc, out, err = run(*args)
    assert_one_line_error(rc, err, *words)


def test_bad_scenario_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[payload]\nmass = -2.0\n")
    rc, out, err = run("simulate", "--scenario", str(bad), "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, "[payload] mass", "-2.0", "bad.toml")


def test_out_is_a_file(tmp_path):
    f = tmp_path / "file.txt"
    f.write_text("x")
    rc, out, err = run("simulate", "--out", str(f))
    assert_one_line_error(rc, err, "--out", "not a directory")


def test_bench_prints_json():
    import json

    rc, out, err = run("bench", "--solver", "osqp", "--horizon", "10", "--repeats", "3", "--quiet")
    assert rc == 0, err
    res = json.loads(out)
    st = res["solvers"]["osqp"]["solve_time_ms"]
    assert res["horizon"] == 10 and res["repeats"] == 3
    assert 0 < st["median"] <= st["p95"] <= st["max"]
