"""The closed-loop benchmark (analysis/loop_bench.py, `bench --loop`): medians and ratios of real
time over configurations of the same diagram."""
import pytest

from drake_etnmpc.analysis.loop_bench import closed_loop_benchmark


def test_closed_loop_benchmark_reports_medians_and_ratios():
    configs = {"baseline": {"options": {"allocation_rate_hz": None}}, "default": {"options": {}}}
    r = closed_loop_benchmark("hover", "geometric", 0.25, repeats=1, configs=configs)
    assert r["baseline"] == "baseline" and set(r["configs"]) == {"baseline", "default"}
    for v in r["configs"].values():
        assert v["wall_s"] > 0 and v["realtime_factor"] == pytest.approx(0.25 / v["wall_s"])
        assert v["steps"] >= 64 and v["max_cable_length_error_m"] < 1e-4
    assert r["configs"]["baseline"]["speedup_wall"] == pytest.approx(1.0)
