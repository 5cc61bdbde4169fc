"""simulate / the CLI's main job: every summary field, every trajectory array, figures on disk."""
import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from drake_etnmpc import load_scenario, simulate
from drake_etnmpc.analysis.plots import FIGURE_NAMES
from drake_etnmpc.analysis.results import SUMMARY_KEYS


@pytest.mark.parametrize("controller", ["geometric", "etnmpc"])
def test_result_has_every_field(controller, tmp_path):
    res = simulate(load_scenario("paper-circle"), controller, 1.0, solver="osqp")
    s = res.summary
    for k in SUMMARY_KEYS:
        assert k in s, k
    assert s["n_quads"] == 4 and s["scenario"] == "paper-circle" and s["controller"] == controller
    assert abs(s["duration_s"] - 1.0) < 1e-9
    assert s["min_obstacle_clearance_m"] is None
    assert set(s["solve_time_ms"]) == {"median", "p95", "max"}
    tr = res.trajectory
    T = tr["t"].shape[0]
    assert tr["payload_state"].shape == (T, 13) and tr["payload_reference"].shape == (T, 13)
    assert tr["quad_state"].shape == (T, 4, 13) and tr["cable_tension"].shape == (T, 4)
    assert tr["quad_command"].shape == (T, 4, 4)
    sc = res.scenario.system
    assert np.all(tr["quad_command"][..., 0] <= sc.thrust_max + 1e-12)
    assert np.all(tr["quad_command"][..., 0] >= sc.thrust_min - 1e-12)
    if controller == "etnmpc":
        K = tr["solve_t"].shape[0]
        assert K == s["nmpc_solves"] >= 1 and tr["solve_time_s"].shape == (K,) and tr["horizon"].shape == (K,)
        assert s["messages_sent"] >= 1 and s["solve_time_ms"]["median"] > 0
    out = res.save(tmp_path / "out")
    assert json.loads((out / "summary.json").read_text())["controller"] == controller
    with np.load(out / "trajectory.npz") as z:
        assert z["payload_state"].shape == (T, 13)
    for name in FIGURE_NAMES:
        if (name == "horizon.png" and controller == "geometric") or name == "disturbance.png":
            continue  # no solves; not a robust run
        img = Image.open(out / name)
        assert img.size[0] > 400 and img.size[1] > 200
        assert np.asarray(img.convert("L")).std() > 5, name


def test_cli_simulate_writes_out(tmp_path):
    out = tmp_path / "o"
    p = subprocess.run([sys.executable, "-m", "drake_etnmpc", "simulate", "--controller", "geometric",
                        "--duration", "0.5", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert (out / "summary.json").is_file() and (out / "trajectory.npz").is_file()
    assert (out / "replay.html").stat().st_size > 100_000  # the 3-D Meshcat replay
    assert "payload_position_rmse_m" in p.stdout
    # progress is shown on stderr unless --quiet
    assert "sim-s" in p.stderr or "%" in p.stderr
    q = subprocess.run([sys.executable, "-m", "drake_etnmpc", "simulate", "--controller", "geometric",
                        "--duration", "0.2", "--out", str(out), "--quiet"], capture_output=True, text=True,
                       timeout=300)
    assert q.returncode == 0 and q.stderr.strip() == "", q.stderr


# --------------------------------------------------------------------------- Ctrl-C


def test_ctrl_c_inside_a_system_callback_stops_at_the_end_of_that_step(monkeypatch):
    """SIGINT while Drake is inside a Python callback (here the plant's derivative, about 0.22 s
    into the run) is taken at the end of the integration step it came in: the run stops as
    "interrupted" with its logs up to there and the state at the stop time as the last sample,
    instead of an exception escaping from the middle of the callback (CI once got a TypeError
    out of pybind11's argument conversion, an "internal error", exit 1)."""
    import os
    import signal

    from drake_etnmpc.plant.cable_plant import CableSuspendedPayloadPlant

    read = CableSuspendedPayloadPlant._read  # the inputs of every derivative evaluation
    times = []

    def interrupting(self, context):
        times.append(context.get_time())
        if len(times) == 2 * 64:
            os.kill(os.getpid(), signal.SIGINT)
        return read(self, context)

    monkeypatch.setattr(CableSuspendedPayloadPlant, "_read", interrupting)
    res = simulate(load_scenario("paper-circle"), "geometric", 2.0)
    s = res.summary
    assert s["completed"] is False and s["stopped_because"] == "interrupted" and not s["internal_error"]
    t_signal, h = times[2 * 64 - 1], 1.0 / 256.0  # RK2 at the controllers' period
    t = res.trajectory["t"]
    assert t_signal <= t[-1] <= t_signal + h + 1e-12, (t_signal, t[-1])  # that step, finished
    assert np.all(np.diff(t) > 0)  # the stop time's sample once, after the 64 Hz log's
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored


def test_sigint_deferred_flags_once_and_raises_on_the_second():
    import os
    import signal
    import threading

    from drake_etnmpc.simulation import _sigint_deferred

    with _sigint_deferred() as pending:
        assert not pending()
        os.kill(os.getpid(), signal.SIGINT)
        assert pending()
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    seen = []

    def off_main_thread():  # signal handlers can only be set in the main thread: nothing changes
        with _sigint_deferred() as p:
            seen.append((p(), signal.getsignal(signal.SIGINT) is signal.default_int_handler))

    th = threading.Thread(target=off_main_thread)
    th.start()
    th.join()
    assert seen == [(False, True)]


def test_the_plants_exact_slack_and_jerk_counts_reach_the_summary():
    """thrust-loss (quadrotor 0 at 60 % of thrust_max from 5 s): a cable goes slack. The plant's
    own counters (its witness functions) see every event, the 64 Hz log's ``slack_events`` at
    most as many; starting all taut, every jerk ends a slack episode, so the jerks are the slack
    events less the cables still slack at the end."""
    from drake_etnmpc.analysis.results import SLACK_TOL_N

    res = simulate(load_scenario("thrust-loss"), "geometric", 9.0)
    s = res.summary
    assert s["cable_slack_events_exact"] >= s["slack_events"] >= 1
    slack_at_end = int(np.sum(res.trajectory["cable_tension"][-1] <= SLACK_TOL_N))
    assert s["cable_jerks"] == s["cable_slack_events_exact"] - slack_at_end
    json.dumps(s)  # plain ints in summary.json
