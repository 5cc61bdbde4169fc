"""simulate / the CLI's main job: every summary field, every trajectory array, figures on disk."""
import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from drake_etnmpc import load_scenario, simulate
from drake_etnmpc.plots import FIGURE_NAMES
from drake_etnmpc.results import SUMMARY_KEYS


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
        if name == "horizon.png" and controller == "geometric":
            continue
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
