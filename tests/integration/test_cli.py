"""Command-line behaviour: bad input gives one line and exit status 2, never a traceback."""
import json
import subprocess
import sys

import pytest

from tests.cli_main import assert_one_line_error, run_main, run_process


# The command line through ``main`` in this process (tests/cli_main.py); ``run_process`` for the
# tests about the process itself.
run = run_main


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
        (["bench", "--quads", "2"], ["--quads 2", "3 to 16"]),
        (["bench", "--plant", "--solver", "osqp"], ["--solver", "bench --plant"]),
        (["bench", "--loop", "--horizon", "10"], ["--horizon", "bench --loop"]),
        (["bench", "--duration", "3"], ["--duration", "NMPC solve benchmark"]),
        (["simulate", "--controller", "geometric", "--trigger", "tight"], ["--trigger tight", "geometric"]),
        (["simulate", "--controller", "periodic-nmpc", "--trigger", "loose"], ["--trigger loose", "periodic-nmpc"]),
        (["simulate", "--controller", "geometric", "--ancillary"], ["--ancillary", "geometric"]),
        (["simulate", "--out", ""], ["--out", "empty"]),
        (["simulate", "--controller", "geometric", "--out", "/proc"], ["--out /proc", "cannot write"]),
        (["sweep", "--workers", "0", "--out", "/proc"], ["--out /proc", "cannot write"]),
        (["diagram", "--out", "/proc"], ["--out /proc", "cannot write"]),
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


@pytest.mark.parametrize("content, words", [
    (b"[payload]\nmass = \xff\n", ["not UTF-8", "bad.toml"]),
    ("[cables]\nattachments = [[0.3, 0, 0.2], [0, 0, 0.2], [-0.3, 0, 0.2]]\n".encode(), ["[cables] attachments", "one line"]),
    (b"[nmpc]\nseparation_min = 5.0\nseparation_max = 6.0\n", ["[nmpc] separation_min = 5.0", "at most 2.610 m"]),
    (b"[nmpc]\ninput_delay = 1.0\n", ["[nmpc] input_delay = 1.0", "horizon_min"]),
    (b'[[obstacles]]\nkind = "sphere"\ncenter = [1.0, 0.0, 0.5]\nradius = 0.3\n', ["[[obstacles]] 1", "keep-out"]),
])
def test_impossible_scenario_files(tmp_path, content, words):
    """Settings no run could meet are refused before any run, naming the key; the --out
    directory is not created for them."""
    bad = tmp_path / "bad.toml"
    bad.write_bytes(content)
    rc, out, err = run("simulate", "--scenario", str(bad), "--out", str(tmp_path / "o"))
    assert_one_line_error(rc, err, *words)
    assert not (tmp_path / "o").exists()


def test_scenario_with_a_byte_order_mark_loads(tmp_path):
    from drake_etnmpc import load_scenario

    f = tmp_path / "bom.toml"
    f.write_bytes(b"\xef\xbb\xbf[payload]\nmass = 0.3\n")
    assert load_scenario(str(f)).system.payload_mass == 0.3


def test_a_directory_is_not_a_scenario(tmp_path):
    rc, out, err = run("simulate", "--scenario", str(tmp_path))
    assert_one_line_error(rc, err, "is a directory")


def test_version():  # as a process: ``python -m drake_etnmpc`` is the command
    rc, out, err = run_process("--version")
    assert rc == 0 and out.startswith("drake-etnmpc ") and out.split()[1][0].isdigit()


def test_bad_input_in_a_new_process_is_one_line_and_exit_status_2(tmp_path):
    """The process's own exit status and stderr (nothing printed at import, no traceback) for a
    bad flag and for a bad scenario file, which ``test_bad_flags`` and ``test_bad_scenario_file``
    check through ``main``."""
    rc, out, err = run_process("simulate", "--controller", "lqr")
    assert_one_line_error(rc, err, "--controller", "lqr")
    bad = tmp_path / "bad.toml"
    bad.write_text("[payload]\nmass = -2.0\n")
    rc, out, err = run_process("simulate", "--scenario", str(bad), "--out", str(tmp_path / "o"))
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
    from drake_etnmpc.control import payload_controller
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


def _interrupted(args, ready, *, group=False, limit_s=120.0):
    """Run ``drake-etnmpc args`` as from a terminal and send it SIGINT once ``ready(stderr so
    far)`` holds (to its whole process group with ``group``, as Ctrl-C does); returns the exit
    status and stderr. The run fails the test if it ends, or ``ready`` never holds, first."""
    import os
    import signal
    import threading
    import time

    def child():  # SIGINT at its default: a background job inherits it ignored, and Python
        if group:  # then installs no KeyboardInterrupt handler
            os.setsid()
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    p = subprocess.Popen([sys.executable, "-m", "drake_etnmpc", *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, preexec_fn=child)
    err = bytearray()

    def read():
        while chunk := os.read(p.stderr.fileno(), 4096):
            err.extend(chunk)

    th = threading.Thread(target=read, daemon=True)
    th.start()
    deadline = time.monotonic() + limit_s
    while not ready(bytes(err)):
        if p.poll() is not None or time.monotonic() > deadline:
            p.kill()
            pytest.fail(f"never ready to interrupt ({'ended' if p.returncode is not None else 'hung'}): "
                        + err.decode(errors="replace"))
        time.sleep(0.2)
    if group:
        os.killpg(p.pid, signal.SIGINT)
    else:
        p.send_signal(signal.SIGINT)
    rc = p.wait(timeout=limit_s)
    th.join(timeout=10)
    return rc, err.decode(errors="replace")


def _simulated_at_least(seconds, total):
    """``ready`` for :func:`_interrupted`: the progress bar ("<n>/<total> s") shows ``seconds``."""
    import re

    def ready(err):
        found = re.findall(rb"([0-9.]+)/" + re.escape(f"{total:.1f}".encode()) + rb" s", err)
        return bool(found) and float(found[-1]) >= seconds
    return ready


def _seen_for(text, seconds):
    """``ready`` for :func:`_interrupted`: ``text`` has been on stderr for ``seconds`` (the first
    point of a sequential sweep, 600 s long, is then inside its simulation loop)."""
    import time

    first = []

    def ready(err):
        if text in err and not first:
            first.append(time.monotonic())
        return bool(first) and time.monotonic() - first[0] >= seconds
    return ready


def test_ctrl_c_during_simulate_writes_partial_results(tmp_path):
    """SIGINT while `drake-etnmpc simulate` runs: exit 130, summary.json with completed = false."""
    out = tmp_path / "o"
    # Interrupt once at least 1 s is simulated, however slow the machine.
    rc, text = _interrupted(["simulate", "--controller", "geometric", "--duration", "600", "--out", str(out)],
                            _simulated_at_least(1.0, 600))
    assert rc == 130, text
    assert "Traceback" not in text
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] is False and s["stopped_because"] == "interrupted"
    assert 0.5 < s["duration_s"] < 600
    assert (out / "trajectory.npz").is_file()


def test_ctrl_c_during_compare_writes_the_runs_so_far(tmp_path):
    """SIGINT during compare's first run: exit 130, that run written (completed = false) and the
    comparison's files with its one row; the later runs never start."""
    out = tmp_path / "c"
    rc, text = _interrupted(["compare", "--solver", "osqp", "--duration", "600", "--out", str(out)],
                            _simulated_at_least(0.5, 600))
    assert rc == 130, text
    assert "Traceback" not in text and "interrupted" in text
    rows = json.loads((out / "compare.json").read_text())
    assert [r["run"] for r in rows] == ["periodic-nmpc"]
    assert rows[0]["completed"] is False and rows[0]["stopped_because"] == "interrupted"
    assert json.loads((out / "periodic-nmpc" / "summary.json").read_text())["completed"] is False
    assert (out / "compare.md").is_file() and not (out / "etnmpc-loose").exists()


def test_ctrl_c_during_a_sequential_sweep_stops_it(tmp_path):
    """--workers 0 (in process): SIGINT stops the sweep at the running point, which is kept as
    interrupted; exit 130, sweep.json with completed = false and no later run."""
    out = tmp_path / "sw"
    rc, text = _interrupted(["sweep", "--param", "seed=0:3", "--duration", "600", "--workers", "0",
                             "--out", str(out)], _seen_for(b"sweep", 8.0), limit_s=180)
    assert rc == 130, text
    assert "Traceback" not in text
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["completed"] is False and doc["runs"] == 1 and doc["runs_planned"] == 3
    assert doc["rows"][0]["error"] == "interrupted"


def test_sweep_command_writes_the_table(tmp_path):
    out = tmp_path / "sw"
    # as a process: dask's worker processes import the main module again (drake_etnmpc/__main__.py)
    rc, o, err = run_process("sweep", "--param", "trigger.alpha=0.01,0.05", "--param", "seed=0:2", "--controller",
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
    out = tmp_path / "sw"
    rc, text = _interrupted(["sweep", "--param", "seed=0:60", "--duration", "2", "--workers", "2", "--out", str(out)],
                            lambda err: any(f"| {k}/60".encode() in err for k in range(2, 50)), group=True)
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


def test_sweep_without_dask_says_what_to_install(tmp_path, monkeypatch, capsys):
    """After a plain `pip install -e .` (no [sweep] extra) a parallel sweep is one line, exit 2."""
    import importlib.util

    from drake_etnmpc.cli import main

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "distributed" else real(name, *a))
    rc = main(["sweep", "--param", "seed=0:2", "--duration", "0.2", "--out", str(tmp_path / "sw")])
    err = capsys.readouterr().err
    assert_one_line_error(rc, err, "dask.distributed", ".[sweep]", "--workers 0")
    assert not (tmp_path / "sw").exists()


def test_no_replay_is_not_announced(tmp_path):
    out = tmp_path / "o"
    rc, stdout, err = run("simulate", "--controller", "geometric", "--duration", "0.2", "--no-replay", "--quiet",
                          "--out", str(out))
    assert rc == 0, err
    assert "replay.html" not in stdout and not (out / "replay.html").exists()
    assert (out / "summary.json").is_file()


def test_a_run_whose_every_solve_failed_exits_1_with_its_results(tmp_path):
    """Every NMPC solve fails (injected, [solver_faults] with probability 1): the results are
    written, and the exit status and one stderr line say so."""
    scen = tmp_path / "fail.toml"
    scen.write_text("[solver_faults]\nfailure_probability = 1.0\n")
    out = tmp_path / "o"
    rc, stdout, err = run("simulate", "--scenario", str(scen), "--solver", "osqp", "--duration", "0.35",
                          "--no-replay", "--quiet", "--out", str(out))
    assert rc == 1, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and "every NMPC solve failed" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["nmpc_solves"] >= 1 and s["nmpc_failures"] == s["nmpc_solves"]


# --------------------------------------------------------------------------- success paths


def test_diagram_command_writes_the_graph(tmp_path):
    """`diagram --controller geometric --out DIR`: geometric.dot (and geometric.svg where
    Graphviz's `dot` is installed) naming the plant, the allocator and the quadrotor controllers."""
    import shutil

    out = tmp_path / "d"
    rc, stdout, err = run("diagram", "--controller", "geometric", "--out", str(out))
    assert rc == 0, err
    dot = (out / "geometric.dot").read_text()
    assert dot.lstrip().startswith("digraph")
    for name in ("plant", "allocator", "quad_0_controller", "quad_3_controller", "payload_controller"):
        assert name in dot, name
    assert "quad_4_controller" not in dot  # paper-circle has four quadrotors
    written = [out / "geometric.dot"]
    if shutil.which("dot"):
        svg = (out / "geometric.svg").read_text()
        assert "<svg" in svg and "quad_0_controller" in svg and "allocator" in svg
        written.append(out / "geometric.svg")
    else:
        assert not (out / "geometric.svg").exists()
    assert sorted(out.iterdir()) == sorted(written)
    assert stdout.split() == [w for p in written for w in ("wrote", str(p))]


def test_bench_plant_prints_the_teams_json():
    """`bench --plant --quads 3 --duration 0.2 --repeats 1`: one team of 3, every case and
    setting; the fixed-step runs take ceil(0.2 s x rate) steps of RK2, two derivatives each;
    the hover case is an equilibrium (exact hover commands from the hover state) and with 3
    quadrotors no cable jerks."""
    import math

    rc, out, err = run("bench", "--plant", "--quads", "3", "--duration", "0.2", "--repeats", "1")
    assert rc == 0, err
    res = json.loads(out)
    assert res["duration_s"] == 0.2 and res["repeats"] == 1
    assert list(res["teams"]) == ["3"]
    runs = res["teams"]["3"]["runs"]
    assert set(runs) == {"hover", "swing", "swing_zoh256"}
    assert set(runs["hover"]) == {"rk3_1e-4", "rk2_fixed_256"}
    for case in ("swing", "swing_zoh256"):
        assert set(runs[case]) == {"rk3_1e-4", "rk3_1e-3", "rk2_fixed_256", "rk2_fixed_512"}
    for case, settings in runs.items():
        for setting, r in settings.items():
            assert r["impulses"] == 0, (case, setting)
            if setting.startswith("rk2_fixed_"):
                rate = int(setting.rsplit("_", 1)[1])
                assert r["steps"] == math.ceil(0.2 * rate), (case, setting, r["steps"])
                assert r["derivative_evaluations"] == 2 * r["steps"], (case, setting)
    for setting in ("rk3_1e-4", "rk2_fixed_256"):
        assert runs["hover"][setting]["max_cable_length_error_m"] <= 1e-12


def test_simulate_a_scenario_file_with_a_trigger_preset(tmp_path):
    """`simulate --scenario FILE.toml --trigger tight`: the file's payload mass (0.3 kg instead
    of 0.232 kg) reaches the plant, the file's name (its stem, no `name` key) and its
    `[trigger] epsilon` are kept, and --trigger tight replaces the file's preset (loose) with
    tight's alpha, beta, sigma."""
    import numpy as np

    from drake_etnmpc import load_scenario
    from drake_etnmpc.config.params import TRIGGER_PRESETS

    scen = tmp_path / "heavy.toml"
    scen.write_text('[payload]\nmass = 0.3\n\n[trigger]\npreset = "loose"\nepsilon = 0.03\n')
    out = tmp_path / "o"
    rc, stdout, err = run("simulate", "--scenario", str(scen), "--controller", "etnmpc", "--trigger", "tight",
                          "--solver", "osqp", "--duration", "0.5", "--no-replay", "--quiet", "--out", str(out))
    assert rc == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert (s["scenario"], s["controller"], s["solver"], s["n_quads"]) == ("heavy", "etnmpc", "osqp", 4)
    assert s["completed"] is True and s["duration_s"] == pytest.approx(0.5)
    tight = TRIGGER_PRESETS["tight"]
    assert s["trigger"]["mode"] == "event" and s["trigger"]["preset"] == "tight"
    assert (s["trigger"]["alpha"], s["trigger"]["beta"], s["trigger"]["sigma"]) == (
        tight["alpha"], tight["beta"], tight["sigma"])
    assert s["trigger"]["epsilon"] == 0.03
    assert s["nmpc_solves"] >= 1 and s["nmpc_failures"] == 0
    # The scenario as run: the file's mass, the flag's preset.
    ran = load_scenario(str(out / "scenario.toml"))
    assert ran.system.payload_mass == 0.3 and ran.trigger.preset == "tight" and ran.name == "heavy"
    # The sample at t = 0 is the initial state with the controllers' initial (hover) commands:
    # the team hangs at rest with vertical cables, each cable holds a quarter of the payload's
    # weight, 0.3 x 9.81 / 4 N, and each quadrotor's thrust is (0.25 + 0.3/4) x 9.81 N.
    tr = np.load(out / "trajectory.npz")
    assert tr["t"][0] == 0.0
    np.testing.assert_allclose(tr["cable_tension"][0], 0.3 * 9.81 / 4, rtol=1e-9)
    np.testing.assert_allclose(tr["quad_command"][0, :, 0], (0.25 + 0.3 / 4) * 9.81, rtol=1e-9)
    assert "heavy etnmpc:" in stdout and "replay.html" not in stdout
