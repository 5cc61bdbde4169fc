"""Command-line behaviour: bad input gives one line and exit status 2, never a traceback."""
import json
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


def test_bench_loop_reports_realtime_factors_against_the_geometric_run():
    """``bench --loop``: the closed loop's real-time factor of the periodic NMPC and every preset
    per solver, with the geometric controller measured in the same call as the baseline."""
    duration = 0.5
    rc, out, err = run("bench", "--loop", "--solver", "osqp", "--duration", str(duration), "--repeats", "1")
    assert rc == 0, err
    res = json.loads(out)
    runs = res["runs"]
    assert set(runs) == {"geometric", "osqp/periodic-nmpc", "osqp/etnmpc-loose", "osqp/etnmpc-medium",
                         "osqp/etnmpc-tight"}
    assert res["duration_s"] == duration and res["repeats"] == 1 and res["baseline"] == "geometric"
    base = runs["geometric"]["wall_s"]
    for label, r in runs.items():
        assert r["realtime_factor"] == pytest.approx(duration / r["wall_s"])
        assert r["relative_to_geometric"] == pytest.approx(base / r["wall_s"])
        assert r["wall_samples_s"] == [r["wall_s"]]
        if label == "geometric":
            assert r["nmpc_solves"] == 0
        else:  # h = 0.1 s: the periodic NMPC solves at every check, a preset at least at the first
            assert r["solver"] == "osqp" and r["nmpc_failures"] == 0
            assert (r["nmpc_solves"] == 5) if r["controller"] == "periodic-nmpc" else (1 <= r["nmpc_solves"] <= 5)
    assert runs["osqp/etnmpc-tight"]["trigger"] == "tight"
    # Progress: one line per finished run on stderr.
    assert len([l for l in err.splitlines() if "x real time" in l]) == 5, err


# --------------------------------------------------------------------------- issue #7: more bad input


@pytest.mark.parametrize(
    "args, words",
    [
        (["simulate", "--duration", "0"], ["--duration", "'0'", "positive"]),
        (["simulate", "--duration", "inf"], ["--duration", "inf"]),
        (["simulate", "--duration", "nan"], ["--duration", "nan"]),
        (["simulate", "--controller"], ["--controller", "expected one argument"]),
        (["compare", "--duration", "-3"], ["--duration", "-3"]),
        (["compare", "--solver", "gurobi"], ["--solver", "gurobi"]),
        (["diagram", "--controller", "pid"], ["--controller", "pid"]),
        (["bench", "--solver", "cplex"], ["--solver", "cplex"]),
        (["bench", "--repeats", "-2"], ["--repeats", "-2"]),
        (["bench", "--loop", "--plant"], ["--plant", "--loop"]),
        (["bench", "--loop", "--duration", "0"], ["--duration", "'0'"]),
        (["sweep", "--param", "trigger.alpha"], ["--param", "PATH=VALUES"]),
        (["sweep", "--param", "nosuch.key=1"], ["--param nosuch.key", "not a parameter"]),
        (["sweep", "--param", "trigger.alfa=1"], ["trigger.alfa", "no key 'alfa'"]),
        (["sweep", "--param", "trigger.alpha=abc"], ["trigger.alpha=abc", "[trigger] alpha", "number"]),
        (["sweep", "--param", "seed=5:2"], ["seed=5:2", "range is empty"]),
        (["sweep", "--param", "seed=0:2", "--param", "seed=4"], ["--param seed", "given twice"]),
        (["sweep", "--param", "controller=lqr"], ["controller=lqr", "must be one of"]),
        (["sweep", "--param", "n_quads=2"], ["n_quads=2", "3 to 16"]),
        (["sweep", "--workers", "-1"], ["--workers", "-1"]),
        (["sweep", "--workers", "two"], ["--workers", "two"]),
        (["sweep", "--suite", "nosuch"], ["--suite nosuch", "robustness"]),
        (["sweep", "--duration", "-5"], ["--duration", "-5"]),
        (["sweep", "--controller", "lqr"], ["--controller", "lqr"]),
        (["sweep", "--scheduler", "notanaddress"], ["--scheduler notanaddress", "address"]),
        (["sweep", "--scheduler", "tcp://127.0.0.1:9"], ["--scheduler tcp://127.0.0.1:9", "cannot connect"]),
        (["sweep", "--scheduler", "tcp://127.0.0.1:9", "--workers", "0"], ["--workers 0", "--scheduler"]),
    ],
)
def test_more_bad_flags(args, words, tmp_path):
    rc, out, err = run(*args, "--out", str(tmp_path / "o")) if args[0] in ("simulate", "sweep", "compare") and \
        "--out" not in args else run(*args)
    assert_one_line_error(rc, err, *words)


@pytest.mark.parametrize(
    "text, words",
    [
        ("[wind]\nspeed = 3.0\n", ["[wind]", "speed"]),
        ("[comm]\nloss_probability = 1.5\n", ["[comm] loss_probability", "1.5"]),
        ("[thrust_loss]\nquad = 9\nfraction = 0.5\n", ["[thrust_loss] quad", "9"]),
        ("[payload\nmass = 1", ["not valid TOML"]),
        ("seed = -1\n", ["seed", "-1"]),
    ],
)
def test_bad_fault_keys_on_the_command_line(tmp_path, text, words):
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    rc, out, err = run("simulate", "--scenario", str(bad), "--controller", "geometric", "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, "bad.toml", *words)


def test_scenario_that_is_a_directory_and_out_below_a_file(tmp_path):
    rc, out, err = run("simulate", "--scenario", str(tmp_path), "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, str(tmp_path))
    f = tmp_path / "file.txt"
    f.write_text("x")
    rc, out, err = run("simulate", "--controller", "geometric", "--out", str(f / "sub"))
    assert_one_line_error(rc, err, "--out", "cannot create directory")
    rc, out, err = run("sweep", "--param", "seed=0:1", "--out", str(f))
    assert_one_line_error(rc, err, "--out", "not a directory")


def test_solver_not_available_in_this_build(monkeypatch, capsys, tmp_path):
    from pydrake.solvers import SnoptSolver

    from drake_etnmpc.cli import main

    monkeypatch.setattr(SnoptSolver, "available", lambda self: False)
    rc = main(["simulate", "--solver", "snopt", "--duration", "0.1", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert_one_line_error(rc, err, "--solver snopt", "not available in this Drake build")
    rc = main(["sweep", "--controller", "etnmpc", "--solver", "snopt", "--param", "seed=0:1",
               "--out", str(tmp_path / "s"), "--quiet"])
    assert_one_line_error(rc, capsys.readouterr().err, "--solver snopt", "not available")


def test_unexpected_error_is_one_line_exit_1_and_partial_results_are_written(monkeypatch, capsys, tmp_path):
    """A bug inside the loop (here: the payload controller raises at t > 0.3 s) ends the run,
    writes what was computed and reports one 'internal error' line, exit status 1."""
    from drake_etnmpc import payload_controller
    from drake_etnmpc.cli import main

    original = payload_controller.GeometricPayloadController.CalcWrench

    def broken(self, context, output):
        if context.get_time() > 0.3:
            raise ZeroDivisionError("injected bug\nsecond line")
        return original(self, context, output)

    monkeypatch.setattr(payload_controller.GeometricPayloadController, "CalcWrench", broken)
    out = tmp_path / "o"
    rc = main(["simulate", "--controller", "geometric", "--duration", "2", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1, err
    lines = [l for l in err.strip().splitlines() if l.strip()]
    assert len(lines) == 1 and "internal error" in lines[0] and "ZeroDivisionError" in lines[0], err
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] is False and s["internal_error"] is True
    assert 0.2 < s["duration_s"] < 0.5 and (out / "trajectory.npz").is_file()


def test_unexpected_error_outside_the_loop_is_one_line(monkeypatch, capsys, tmp_path):
    from drake_etnmpc import simulation
    from drake_etnmpc.cli import main

    def boom(*a, **k):
        raise KeyError("no such thing")

    monkeypatch.setattr(simulation, "simulate", boom)
    rc = main(["simulate", "--controller", "geometric", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 1 and err.count("\n") == 1 and "internal error: KeyError" in err and "Traceback" not in err


def test_ctrl_c_during_simulate_writes_partial_results(tmp_path):
    """SIGINT while `drake-etnmpc simulate` runs: exit 130, summary.json with completed = false."""
    import os
    import signal
    import threading
    import time

    out = tmp_path / "o"
    # As from a terminal: SIGINT at its default (a background job of a script inherits it ignored,
    # and Python then installs no KeyboardInterrupt handler).
    p = subprocess.Popen([sys.executable, "-m", "drake_etnmpc", "simulate", "--controller", "geometric",
                          "--duration", "600", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    err = bytearray()

    def read():
        while True:
            chunk = os.read(p.stderr.fileno(), 4096)
            if not chunk:
                return
            err.extend(chunk)

    th = threading.Thread(target=read, daemon=True)
    th.start()
    t0 = time.time()
    import re

    def simulated():  # the progress bar shows "<n>/600.0 s"
        found = re.findall(rb"([0-9.]+)/600\.0 s", bytes(err))
        return float(found[-1]) if found else 0.0

    while simulated() < 1.0:  # interrupt once at least 1 s is simulated, however slow the machine
        assert p.poll() is None, err.decode()
        assert time.time() - t0 < 120, err.decode()
        time.sleep(0.2)
    p.send_signal(signal.SIGINT)
    rc = p.wait(timeout=120)
    th.join(timeout=10)
    text = err.decode(errors="replace")
    assert rc == 130, text
    assert "Traceback" not in text
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] is False and s["stopped_because"] == "interrupted"
    assert 0.5 < s["duration_s"] < 600
    assert (out / "trajectory.npz").is_file()


def test_sweep_command_writes_the_table(tmp_path):
    out = tmp_path / "sw"
    rc, o, err = run("sweep", "--param", "trigger.alpha=0.01,0.05", "--param", "seed=0:2", "--controller",
                     "geometric", "--duration", "0.5", "--workers", "2", "--out", str(out), "--quiet")
    assert rc == 0, err
    assert "Traceback" not in err
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["runs"] == 4 and doc["crashes"] == 0 and doc["nans"] == 0
    assert [(r["param:trigger.alpha"], r["param:seed"]) for r in doc["rows"]] == [
        (0.01, 0), (0.01, 1), (0.05, 0), (0.05, 1)]
    assert "4/4 runs, 0 crashed, 0 with NaN" in o


def test_ctrl_c_during_a_dask_sweep_writes_the_finished_runs(tmp_path):
    """SIGINT to the whole process group (as Ctrl-C in a terminal): the workers ignore it, the
    sweep stops, writes the rows it has (completed = false) and exits 130 without a traceback."""
    import os
    import signal
    import threading
    import time

    out = tmp_path / "sw"
    p = subprocess.Popen([sys.executable, "-m", "drake_etnmpc", "sweep", "--param", "seed=0:60", "--duration", "2",
                          "--workers", "2", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         preexec_fn=lambda: (os.setsid(), signal.signal(signal.SIGINT, signal.SIG_DFL)))
    err = bytearray()

    def read():
        while chunk := os.read(p.stderr.fileno(), 4096):
            err.extend(chunk)

    th = threading.Thread(target=read, daemon=True)
    th.start()
    t0 = time.time()
    while not any(f"| {k}/60".encode() in err for k in range(2, 50)):  # a few runs are done
        assert p.poll() is None, err.decode()
        assert time.time() - t0 < 120, err.decode()
        time.sleep(0.2)
    os.killpg(p.pid, signal.SIGINT)
    rc = p.wait(timeout=120)
    th.join(timeout=10)
    text = err.decode(errors="replace")
    assert rc == 130, text
    assert "Traceback" not in text, text
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["completed"] is False and 2 <= doc["runs"] < 60 and doc["runs_planned"] == 60
    assert doc["crashes"] == 0


def test_ancillary_flag_turns_the_feedback_on(tmp_path):
    out = tmp_path / "o"
    rc, stdout, err = run("simulate", "--ancillary", "--solver", "osqp", "--duration", "1.5", "--no-replay",
                          "--quiet", "--out", str(out))
    assert rc == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert s["trigger"]["ancillary"] is True and s["ancillary_corrections"] > 0
    assert s["ancillary_corrections"] == s["trigger_checks"] - s["nmpc_solves"]


def test_ancillary_flag_is_refused_with_a_radio_link(tmp_path):
    rc, out, err = run("simulate", "--scenario", "comm-loss", "--ancillary", "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, "--ancillary", "[comm]")
