"""Sweeps that run: a crash as a row, Dask == sequential, the small robustness suite through the
CLI, an existing scheduler. Parsing and the seeded perturbations are in tests/unit/test_sweep.py."""
import contextlib
import csv
import json
import math
import socket
import warnings

import numpy as np
import pytest

from drake_etnmpc.analysis.sweep import SUITES, make_run_specs, make_scenario, run_one, run_sweep, write_sweep

# Fields that depend on the machine's speed, not on the parameters.
TIMING = ("wall_time_s",)


def test_run_one_reports_a_crash_as_a_row():
    spec = make_run_specs("paper-circle", [("seed", [0])], duration=0.2)[0]
    spec = dict(spec, base_tree=dict(spec["base_tree"], payload={"mass": -1.0}))  # invalid on the worker
    row = run_one(spec)
    assert row["crashed"] is True and "[payload] mass" in row["error"]



def _strip(rows):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]



def _equal_rows(a, b):
    assert len(a) == len(b)
    for ra, rb in zip(_strip(a), _strip(b)):
        assert ra.keys() == rb.keys()
        for k in ra:
            va, vb = ra[k], rb[k]
            if isinstance(va, float) and math.isnan(va):
                assert isinstance(vb, float) and math.isnan(vb), k
            else:
                assert va == vb, (k, va, vb)



def test_local_cluster_rows_equal_sequential_runs(tmp_path):
    params = [("n_quads", [3, 4]), ("seed", [0, 1]), ("gust_jitter", [0.5]), ("mass_jitter", [0.3]),
              ("noise.position_std", [0.005])]
    specs = make_run_specs("paper-circle", params, controller="geometric", duration=1.5)
    assert len(specs) == 4
    with contextlib.ExitStack() as stack:  # dask's default HTTP port taken, as by a second sweep
        busy = stack.enter_context(socket.socket())
        with contextlib.suppress(OSError):  # already taken: the same case
            busy.bind(("127.0.0.1", 8787))
            busy.listen()
        seen = stack.enter_context(warnings.catch_warnings(record=True))
        warnings.simplefilter("always")
        dask_rows, finished = run_sweep(specs, workers=2)
    assert finished
    assert not [str(w.message) for w in seen if "8787" in str(w.message)]
    seq_rows = [run_one(s) for s in specs]
    assert [r["index"] for r in dask_rows] == [0, 1, 2, 3]
    assert not any(r["crashed"] for r in dask_rows), [r["error"] for r in dask_rows]
    _equal_rows(dask_rows, seq_rows)
    # the seeds matter: the two seeds of one team size differ
    assert dask_rows[0]["payload_position_rmse_m"] != dask_rows[1]["payload_position_rmse_m"]
    report = write_sweep(dask_rows, tmp_path, meta={"runs_planned": 4})
    assert report["runs"] == 4 and report["crashes"] == 0 and report["nans"] == 0
    with open(tmp_path / "sweep.csv") as f:
        table = list(csv.DictReader(f))
    assert len(table) == 4 and {"n_quads", "seed", "payload_position_rmse_m", "crashed"} <= set(table[0])
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert len(doc["rows"]) == 4 and doc["rows"][2]["param:n_quads"] == 4
    assert (tmp_path / "sweep.png").stat().st_size > 10_000



def test_small_robustness_suite_through_the_cli(tmp_path, capsys):
    from drake_etnmpc.cli import main

    out = tmp_path / "rob"
    rc = main(["sweep", "--suite", "robustness-small", "--workers", "0", "--out", str(out), "--quiet"])
    assert rc == 0
    doc = json.loads((out / "sweep.json").read_text())
    n = math.prod(len(v) for _, v in SUITES["robustness-small"]["params"])
    assert doc["runs"] == doc["runs_planned"] == n == 6
    assert doc["crashes"] == 0 and doc["nans"] == 0
    assert sorted({r["n_quads"] for r in doc["rows"]}) == [3, 4, 6]
    assert doc["worst_rmse_m"] == max(r["payload_position_rmse_m"] for r in doc["rows"])
    _check_rows_against_nominal_plus_linear_response(doc["rows"])
    with open(out / "worst_cases.csv") as f:
        worst = list(csv.DictReader(f))
    assert float(worst[0]["payload_position_rmse_m"]) == pytest.approx(doc["worst_rmse_m"])
    assert "worst cases" in capsys.readouterr().out



def _linear_response_rms(scen, duration):
    """RMS over the run of the payload error that the drawn perturbations cause in the payload PD
    loop's linear model: ``ë + k_d ė + k_p e = F(t) / m_L`` per axis for the constant force and
    the gust (the lateral loop, stiffness ``k_p m_L``; the vertical loop is stiffer, so this
    over-estimates the vertical part), plus the unknown mass's sag ``Δm g`` on the vertical loop
    ``(m_L + N m_q)(ë + k_d ė + k_p e) = −Δm g`` (as in test_faults' mass-change bound). The
    attachment offsets are not modelled."""
    from scipy.signal import lsim

    c, sysp = scen.controller, scen.system
    t = np.arange(0.0, duration + 1e-9, 1.0 / 1024.0)
    force = np.array([np.asarray(scen.disturbance.force, dtype=float) + scen.wind.force(ti) for ti in t])
    dm = (scen.mismatch.payload_mass_factor - 1.0) * sysp.payload_mass
    accel = force / sysp.payload_mass
    accel[:, 2] -= dm * sysp.gravity / (sysp.payload_mass + sysp.n_quads * sysp.quad_mass)
    loop = ([1.0], [1.0, c.kd, c.kp])
    e = np.stack([lsim(loop, accel[:, k], t)[1] for k in range(3)], axis=1)
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))



def _check_rows_against_nominal_plus_linear_response(rows):
    """Each run's position RMSE is at most the unperturbed run's (same team, same 3 s) plus 1.25x
    the RMS of the linear model's response to that run's drawn perturbations
    (:func:`_linear_response_rms`). RMSE is a norm, so RMSE(e) <= RMSE(e_nominal) +
    RMSE(e − e_nominal) (Minkowski); the model stands for the second term. Measured: nominal
    RMSE 0.0578 / 0.0580 / 0.0584 m for N = 3 / 4 / 6 (the start transient); the perturbed runs
    0.064-0.116 m; the model's RMS 0.035-0.146 m against the simulated RMSE(e − e_nominal)
    0.034-0.102 m, i.e. 1.02-1.6x it (1.02-1.04 on the seed with small forces, where the
    unmodelled 2.5 cm attachment offsets weigh most): hence the 1.25 for what the model leaves
    out. The bounds come out 0.10-0.24 m per run (the old single bound was 0.5 m)."""
    suite = SUITES["robustness-small"]
    duration = suite["duration"]
    specs = make_run_specs(suite["scenario"], suite["params"], controller=suite["controller"], duration=duration)
    nominal = {s["params"]["n_quads"]: run_one(s)["payload_position_rmse_m"] for s in make_run_specs(
        suite["scenario"], [("n_quads", [3, 4, 6])], controller=suite["controller"], duration=duration)}
    assert len(rows) == len(specs)
    for row, spec in zip(rows, specs):
        scen, drawn = make_scenario(spec["base_tree"], spec["params"], duration=duration)
        assert row["n_quads"] == scen.n_quads and row["gust_amplitude_n"] == drawn["gust_amplitude_n"]
        assert row["payload_mass_factor"] == drawn["payload_mass_factor"]
        bound = nominal[scen.n_quads] + 1.25 * _linear_response_rms(scen, duration)
        assert row["payload_position_rmse_m"] <= bound, (
            row["index"], row["payload_position_rmse_m"], nominal[scen.n_quads], bound)



def test_existing_scheduler_address():
    """--scheduler ADDRESS: the runs go to an already running cluster (here a LocalCluster started by the test)."""
    import logging

    from dask.distributed import LocalCluster

    specs = make_run_specs("paper-circle", [("seed", [0, 1]), ("force_jitter", [0.3])], duration=1.0)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.CRITICAL) as cluster:
        rows, finished = run_sweep(specs, scheduler=cluster.scheduler_address)
    assert finished and [r["index"] for r in rows] == [0, 1]
    _equal_rows(rows, [run_one(s) for s in specs])
    assert rows[0]["disturbance_force_n"] != rows[1]["disturbance_force_n"]
