"""What the command line says: every stderr message as ``drake-etnmpc <command>: ...`` (errors
and notices alike; ``drake-etnmpc: ...`` only before a command is known), a notice while the
figures are written, the diagram command naming a missing Graphviz and how to get the SVG,
compare's runs with distinct progress labels and its figures captioned in compare.md, and
summary.json's duration rounded."""
import json
import re
import subprocess
import sys

import numpy as np
import pytest

from drake_etnmpc.cli import main

BAR = re.compile(r"\d+\.\d/\d+\.\d s \[")  # a progress bar's "<n>/<total> s [" (simulate's bar_format)


def messages(err: str) -> list[str]:
    """The message lines of stderr: progress bars (rewritten in place with \\r) left out."""
    parts = re.split(r"[\r\n]", err)
    return [p.strip() for p in parts if p.strip() and not BAR.search(p)]


@pytest.mark.parametrize("args, prefix, words", [
    (["frobnicate"], "drake-etnmpc: ", ["frobnicate"]),
    (["simulate", "--controller", "lqr"], "drake-etnmpc simulate: ", ["--controller", "lqr"]),
    (["simulate", "--bogus"], "drake-etnmpc simulate: ", ["--bogus"]),
    (["simulate", "--scenario", "no-such-thing"], "drake-etnmpc simulate: ", ["no-such-thing"]),
    (["simulate", "--realtime", "2"], "drake-etnmpc simulate: ", ["--realtime", "--meshcat"]),
    (["simulate", "--meshcat", "--realtime", "-1"], "drake-etnmpc simulate: ", ["--realtime", "-1"]),
    (["compare", "--duration", "0"], "drake-etnmpc compare: ", ["--duration"]),
    (["bench", "--quads", "2"], "drake-etnmpc bench: ", ["--quads 2", "3 to 16"]),
    (["sweep", "--param", "seed=5:2"], "drake-etnmpc sweep: ", ["seed=5:2"]),
    (["diagram", "--controller", "lqr"], "drake-etnmpc diagram: ", ["lqr"]),
])
def test_errors_name_the_command(args, prefix, words, capsys, tmp_path):
    rc = main(args + (["--out", str(tmp_path / "o")] if args[0] in ("sweep",) else []))
    err = capsys.readouterr().err
    assert rc == 2, err
    (line,) = err.strip().splitlines()
    assert line.startswith(prefix) and line.count("drake-etnmpc") == 1, line
    for w in words:
        assert w in line, (w, line)


@pytest.mark.parametrize("exc, rc, line", [
    (KeyError("no such thing"), 1, "drake-etnmpc simulate: internal error: KeyError: 'no such thing'"),
    (KeyboardInterrupt(), 130, "drake-etnmpc simulate: interrupted"),
])
def test_what_escapes_a_command_names_it(exc, rc, line, monkeypatch, capsys, tmp_path):
    from drake_etnmpc import simulation

    def raising(*a, **k):
        raise exc

    monkeypatch.setattr(simulation, "simulate", raising)
    got = main(["simulate", "--controller", "geometric", "--quiet", "--out", str(tmp_path / "o")])
    assert (got, capsys.readouterr().err) == (rc, line + "\n")


def test_a_runs_messages_all_carry_the_prefix_and_the_figures_are_announced(tmp_path):
    out = tmp_path / "o"
    p = subprocess.run([sys.executable, "-m", "drake_etnmpc", "simulate", "--controller", "geometric",
                        "--duration", "0.3", "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    said = messages(p.stderr)
    assert said, p.stderr
    for line in said:
        assert line.startswith("drake-etnmpc simulate: "), (line, said)
    assert "drake-etnmpc simulate: writing figures and replay.html ..." in said
    # the bar is up from the start, while the diagram is built (no silent pause)
    assert "paper-circle geometric: building the diagram" in p.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["duration_s"] == 0.3


def test_duration_is_rounded_to_a_nanosecond():
    """Sample times that are sums of steps: t[-1] is 14.999999999999963-like, duration_s 15.0."""
    from drake_etnmpc import load_scenario
    from drake_etnmpc.analysis.results import compute_summary

    sc = load_scenario("paper-circle")
    t = np.cumsum(np.r_[0.0, np.full(1500, 0.01)])
    assert t[-1] != 15.0  # the float sum is off
    T, n = t.size, sc.n_quads
    x = np.zeros((T, 13))
    x[:, 3] = 1.0
    quads = np.repeat(x[:, None], n, axis=1)
    traj = dict(t=t, payload_state=x, payload_reference=x, quad_state=quads, cable_tension=np.ones((T, n)),
                quad_command=np.zeros((T, n, 4)))
    s = compute_summary(sc, traj, controller="geometric", solver=None, wall_time_s=1.0)
    assert s["duration_s"] == 15.0 and isinstance(s["duration_s"], float)
    assert s["realtime_factor"] == 15.0


def test_diagram_without_graphviz_says_how_to_get_the_svg(monkeypatch, capsys, tmp_path):
    from drake_etnmpc.analysis import diagram_export

    monkeypatch.setattr(diagram_export.shutil, "which", lambda name: None)
    out = tmp_path / "d"
    rc = main(["diagram", "--controller", "geometric", "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert sorted(p.name for p in out.iterdir()) == ["geometric.dot"]
    assert cap.out.split() == ["wrote", str(out / "geometric.dot")]
    lines = [line for line in messages(cap.err) if "Graphviz" in line]
    assert len(lines) == 1, cap.err
    (line,) = lines
    assert line.startswith("drake-etnmpc diagram: ") and "no SVG" in line
    assert "apt-get install graphviz" in line
    assert f"dot -Tsvg {out / 'geometric.dot'} -o {out / 'geometric.svg'}" in line


def test_diagram_with_graphviz_says_nothing_of_it(monkeypatch, capsys, tmp_path):
    from drake_etnmpc.analysis import diagram_export

    def fake_dot(cmd, check):
        (tmp_path / "d" / "geometric.svg").write_text("<svg/>")

    monkeypatch.setattr(diagram_export.shutil, "which", lambda name: "/usr/bin/dot")
    monkeypatch.setattr(diagram_export.subprocess, "run", fake_dot)
    rc = main(["diagram", "--controller", "geometric", "--out", str(tmp_path / "d")])
    cap = capsys.readouterr()
    assert rc == 0 and "Graphviz" not in cap.err, cap.err


def test_compare_runs_have_distinct_progress_labels_and_captioned_figures(monkeypatch, tmp_path):
    """compare with its simulations replaced by synthetic runs (tests/unit/test_figures.py's): each run's
    progress bar has its own label, each finished run and the figures are announced, and
    compare.md holds a caption under every figure it lists. Each run's own figures are asked for
    in its directory but not drawn here (test_figures.py::test_save_run_figures_writes_every_figure
    draws them)."""
    from drake_etnmpc import simulation
    from drake_etnmpc.analysis import compare, plots
    from drake_etnmpc.analysis.compare_figures import COMPARE_FIGURES
    from drake_etnmpc.nmpc import payload_nmpc
    from tests.unit.test_figures import compare_results

    fake = {r.summary["run"]: r for r in compare_results()}
    labels, said = [], []

    def fake_simulate(sc, controller, duration, *, progress, progress_label, nmpc):
        labels.append(progress_label)
        run = progress_label.split(" ")[0]
        return fake[run]

    monkeypatch.setattr(simulation, "simulate", fake_simulate)
    run_figures = []
    monkeypatch.setattr(plots, "save_run_figures", lambda result, out: run_figures.append(out))
    monkeypatch.setattr(payload_nmpc, "PayloadNmpc", lambda scenario: None)
    sc = simulation.prepare_scenario("paper-circle", solver="osqp")
    compare.run_compare(sc, tmp_path, duration=4.0, progress=True, say=said.append)
    assert labels == [f"{label} ({k}/5)" for k, (label, _, _) in enumerate(compare.RUNS, start=1)]
    assert len(set(labels)) == 5
    assert said[0].startswith("5 runs of 4 s on paper-circle")
    assert [s.split(" ")[0] for s in said[1:6]] == [label for label, _, _ in compare.RUNS]
    assert said[-1] == "writing the comparison figures ..."
    assert run_figures == [tmp_path / label for label, _, _ in compare.RUNS]
    md = (tmp_path / "compare.md").read_text()
    assert "## Figures" in md
    for name in COMPARE_FIGURES:
        assert (tmp_path / name).is_file(), name
        assert f"![{name[:-4]}]({name})" in md
    section = md.split("## Figures")[1]
    assert section.count("The paper's Fig.") == 4
