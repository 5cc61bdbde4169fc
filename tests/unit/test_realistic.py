"""`compare --suite realistic` (analysis/realistic.py) on synthetic rows: the issue's target rule,
the table, the figure's points and target lines read back from the figure, and the files the
suite writes (with Ctrl-C keeping the finished runs)."""
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from drake_etnmpc.analysis import realistic


def row(scenario, run, solves, rmse_m, duration=15.0, **extra):
    return {"scenario": scenario, "run": run, "nmpc_solves": solves, "payload_position_rmse_after_settle_m": rmse_m,
            "payload_position_max_error_m": 10 * rmse_m, "nmpc_failures": 0, "duration_s": duration,
            "completed": True, **extra}


def scenario_rows(name="wind-gust", duration=15.0, periodic=(0.010, 0.008), robust=((30, 0.0087), (51, 0.0080))):
    """A scenario's seven runs; the robust ET rows' (solves, RMSE) as given."""
    (lo_n, lo_e), (me_n, me_e) = robust
    return [row(name, "periodic", 150, periodic[0], duration), row(name, "periodic --robust", 150, periodic[1], duration),
            row(name, "ET loose", 29, 0.020, duration), row(name, "ET medium", 40, 0.012, duration),
            row(name, "ET tight", 74, 0.010, duration),
            row(name, "ET loose --robust", lo_n, lo_e, duration), row(name, "ET medium --robust", me_n, me_e, duration)]


def test_target_is_a_third_of_the_periodic_solves_and_1_1x_the_better_periodic_rmse():
    # The issue: at most 50 solves in 15 s and an RMSE after 2 s at most 1.1x the better of the two
    # periodic runs (here periodic --robust, 8 mm: the limit is 8.8 mm).
    rows = scenario_rows(robust=((50, 0.0088 * (1 - 1e-9)), (51, 0.0080)))
    by = {r["run"]: r for r in rows}
    assert realistic.meets_target(by["ET loose --robust"], rows) is True  # on both limits
    assert realistic.meets_target(by["ET medium --robust"], rows) is False  # one solve too many
    rows = scenario_rows(robust=((30, 0.0088 * (1 + 1e-6)), (40, 0.0050)))
    by = {r["run"]: r for r in rows}
    assert realistic.meets_target(by["ET loose --robust"], rows) is False  # just over 1.1x the better
    assert realistic.meets_target(by["ET medium --robust"], rows) is True
    # The solve limit scales with the run's length: 50 per 15 s.
    rows = scenario_rows(duration=6.0, robust=((20, 0.0050), (21, 0.0050)))
    by = {r["run"]: r for r in rows}
    assert [realistic.meets_target(by[k], rows) for k in ("ET loose --robust", "ET medium --robust")] == [True, False]
    # Only the robust event-triggered rows have a target; without both periodic runs there is none.
    for r in rows:
        if r["run"] not in ("ET loose --robust", "ET medium --robust"):
            assert realistic.meets_target(r, rows) is None, r["run"]
    lone = [r for r in rows if r["run"] != "periodic --robust"]
    assert realistic.meets_target(lone[-1], lone) is None
    # Another scenario's periodic runs (1 mm) do not count.
    other = scenario_rows("mass-change", periodic=(0.001, 0.001))
    assert realistic.meets_target(by["ET loose --robust"], other + rows) is True


def test_table_has_a_row_per_run_with_millimetres_and_the_target_mark():
    rows = scenario_rows(robust=((30, 0.0087), (51, 0.0080)))
    rows[2] = dict(rows[2], completed=False, duration_s=7.25)
    lines = realistic.suite_table(rows).strip().splitlines()
    assert lines[0].startswith("| scenario | run | solves | RMSE after 2 s [mm]") and len(lines) == 2 + len(rows)
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    assert [c[1] for c in cells] == ["periodic", "periodic --robust", "ET loose (stopped at 7.25 s)", "ET medium",
                                     "ET tight", "ET loose --robust", "ET medium --robust"]
    for c, r in zip(cells, rows):
        assert int(c[2]) == r["nmpc_solves"]
        assert float(c[3]) == pytest.approx(1e3 * r["payload_position_rmse_after_settle_m"], abs=0.005)
        assert float(c[4]) == pytest.approx(1e3 * r["payload_position_max_error_m"], abs=0.05)
    assert [c[6] for c in cells] == ["", "", "", "", "", "met", "**not met**"]


def test_table_of_the_push_estimate_marks_10_percent_of_the_push():
    """The second table: robust runs with the external estimate of a push that stays on; the
    target is the largest error from 3 s on at most 10 % of |push| (0.047 N for 0.47 N)."""
    push = [0.47, 0.0, 0.0, 0.0, 0.0, 0.0]

    def robust(err):
        return {"disturbance_true": push, "external_force_at_3s": [0.454, 0.001, -0.002],
                "external_force_error_max_from_3s_n": err}

    rows = scenario_rows("constant-push")
    rows[1]["robust"] = robust(0.047 * (1 - 1e-9))
    rows[5]["robust"] = robust(0.047 * (1 + 1e-6))
    rows[6]["robust"] = {"disturbance_true": push}  # a run that did not reach 3 s: no row
    text = realistic.suite_table(rows)
    assert len(text.strip().splitlines()) == 2 + len(rows) + 5 + 2  # a blank, the caption, a blank, its header
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in text.strip().splitlines()[-2:]]
    assert [c[1] for c in cells] == ["periodic --robust", "ET loose --robust"]
    assert cells[0][2] == "(0.470, 0.000, 0.000)" and cells[0][3] == "(0.454, 0.001, -0.002)"
    assert [c[5] for c in cells] == ["met", "**not met**"]
    assert "force estimate" not in realistic.suite_table(scenario_rows())  # no push, no second table


@pytest.fixture
def drawn(monkeypatch, tmp_path):
    """suite_figure's figure, kept open: (figure, path written)."""
    from drake_etnmpc.analysis import style

    kept = {}

    def keep(fig, path):
        kept["fig"] = fig
        fig.savefig(path, dpi=40)
        return path

    monkeypatch.setattr(style, "save_figure", keep)
    yield kept
    import matplotlib.pyplot as plt

    plt.close("all")


def test_figure_plots_every_run_at_its_solves_and_rmse_with_the_target_lines(drawn, tmp_path):
    # comm-loss without its ET tight run: the colours still follow the run, not its place in the panel
    rows = scenario_rows("wind-gust") + [r for r in scenario_rows("comm-loss", duration=6.0, periodic=(0.0011, 0.0080),
                                                                  robust=((10, 0.026), (19, 0.020)))
                                         if r["run"] != "ET tight"]
    path = realistic.suite_figure(rows, tmp_path / "realistic.png")
    assert path.is_file()
    fig = drawn["fig"]
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in panels] == ["wind-gust", "comm-loss"]
    for ax, name in zip(panels, ["wind-gust", "comm-loss"]):
        mine = [r for r in rows if r["scenario"] == name]
        points = {c.get_label(): c.get_offsets()[0] for c in ax.collections}
        assert sorted(points) == sorted(r["run"] for r in mine)
        for r in mine:
            np.testing.assert_allclose(points[r["run"]], [r["nmpc_solves"], 1e3 * r["payload_position_rmse_after_settle_m"]])
        # the targets: 1.1x the better periodic run (horizontal), 50 solves per 15 s (vertical)
        lines = {l.get_label(): l for l in ax.get_lines()}
        best = min(r["payload_position_rmse_after_settle_m"] for r in mine if r["run"].startswith("periodic"))
        np.testing.assert_allclose(lines["1.1x best periodic"].get_ydata(), 1e3 * 1.1 * best)
        np.testing.assert_allclose(lines["target solves"].get_xdata(), 50.0 / 15.0 * mine[0]["duration_s"])
        assert ax.get_yscale() == "log"
    # one colour per run across panels
    colours = [{c.get_label(): tuple(c.get_facecolor()[0]) for c in ax.collections} for ax in panels]
    assert all(colours[0][run] == c for run, c in colours[1].items())
    assert len(set(colours[0].values())) == len(realistic.RUNS)


class _FakeRuns:
    """``simulate`` of the suite, answered from synthetic summaries; Ctrl-C at run ``stop_at``."""

    def __init__(self, stop_at=None):
        self.calls, self.stop_at = [], stop_at

    def __call__(self, sc, controller, duration, *, progress, progress_label):
        self.calls.append((sc.name, controller, sc.nmpc.robust, progress_label))
        if self.stop_at is not None and len(self.calls) == self.stop_at:
            return SimpleNamespace(summary={"stopped_because": "interrupted"})
        k = len(self.calls)
        return SimpleNamespace(summary={"nmpc_solves": k, "payload_position_rmse_after_settle_m": 1e-3 * k,
                                        "payload_position_max_error_m": 1e-2 * k, "nmpc_failures": 0,
                                        "duration_s": duration, "completed": True})


def test_suite_runs_every_scenario_and_run_and_writes_its_files(monkeypatch, tmp_path):
    from drake_etnmpc import simulation

    fake = _FakeRuns()
    monkeypatch.setattr(simulation, "simulate", fake)
    scenarios = ("sensor-noise", "mocap-noise")
    rows, table = realistic.run_realistic_suite(tmp_path, duration=2.5, scenarios=scenarios, progress=False)
    want = [(name, controller, robust) for name in scenarios for _, controller, _, robust in realistic.RUNS]
    assert [c[:3] for c in fake.calls] == want
    assert [c[3] for c in fake.calls][:2] == ["sensor-noise periodic (1/14)", "sensor-noise periodic --robust (2/14)"]
    assert [(r["scenario"], r["run"]) for r in rows] == [(n, label) for n in scenarios for label, *_ in realistic.RUNS]
    assert json.loads((tmp_path / "realistic.json").read_text()) == rows
    md = (tmp_path / "realistic.md").read_text()
    assert table in md and "realistic.png" in md and (tmp_path / "realistic.png").is_file()


def test_ctrl_c_keeps_the_finished_runs(monkeypatch, tmp_path):
    from drake_etnmpc import simulation

    monkeypatch.setattr(simulation, "simulate", _FakeRuns(stop_at=4))
    with pytest.raises(realistic.SuiteInterrupted):
        realistic.run_realistic_suite(tmp_path, duration=2.5, scenarios=("wind-gust",), progress=False)
    rows = json.loads((tmp_path / "realistic.json").read_text())
    assert [r["run"] for r in rows] == [label for label, *_ in realistic.RUNS[:3]]
    assert not (tmp_path / "realistic.png").exists() and "realistic.png" not in (tmp_path / "realistic.md").read_text()
    assert all(math.isfinite(r["payload_position_rmse_after_settle_m"]) for r in rows)
