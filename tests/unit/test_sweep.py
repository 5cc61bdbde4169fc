"""Sweeps without running them: parameter parsing, the grid, bad values named, seeded perturbations in
their documented ranges, the N-quadrotor polygon. The runs are in tests/integration/test_sweep.py."""
import math

import numpy as np
import pytest

from drake_etnmpc import ScenarioError, load_scenario
from drake_etnmpc.analysis.sweep import expand_grid, make_scenario, parse_param


@pytest.mark.parametrize(
    "text, path, values",
    [
        ("trigger.alpha=0.01,0.05,0.1", "trigger.alpha", [0.01, 0.05, 0.1]),
        ("seed=0:5", "seed", [0, 1, 2, 3, 4]),
        ("seed=2:10:4", "seed", [2, 6]),
        ("controller=geometric,etnmpc", "controller", ["geometric", "etnmpc"]),
        ("reference.center=[0.0, 1.0],[1.0, 0.0]", "reference.center", [[0.0, 1.0], [1.0, 0.0]]),
        ("nmpc.solver='osqp'", "nmpc.solver", ["osqp"]),
        ("n_quads=3,4,6", "n_quads", [3, 4, 6]),
        ("mass_jitter=0.3", "mass_jitter", [0.3]),
    ],
)
def test_parse_param(text, path, values):
    assert parse_param(text) == (path, values)


@pytest.mark.parametrize(
    "text, words",
    [
        ("trigger.alpha", ["PATH=VALUES"]),
        ("=1,2", ["PATH=VALUES"]),
        ("nosuch.key=1", ["nosuch.key", "not a parameter"]),
        ("trigger.alfa=1", ["trigger.alfa", "no key 'alfa'"]),
        ("obstacles.radius=1", ["obstacles.radius", "not a parameter"]),
        ("bogus=1", ["bogus", "not a parameter"]),
        ("seed=", ["no values"]),
        ("seed=5:2", ["range is empty"]),
        ("seed=0:a", ["start:stop"]),
        ("seed=0:10:0", ["positive step"]),
        ("trigger.alpha=0.1,,0.2", ["empty value"]),
    ],
)
def test_parse_param_errors(text, words):
    with pytest.raises(ScenarioError) as e:
        parse_param(text)
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_grid_order_and_duplicates():
    g = expand_grid([("a.b", [1, 2]), ("seed", [0, 1, 2])])
    assert g[:4] == [{"a.b": 1, "seed": 0}, {"a.b": 1, "seed": 1}, {"a.b": 1, "seed": 2}, {"a.b": 2, "seed": 0}]
    assert len(g) == 6
    with pytest.raises(ScenarioError, match="given twice"):
        expand_grid([("seed", [0]), ("seed", [1])])


@pytest.mark.parametrize(
    "params, words",
    [
        ({"trigger.alpha": "abc"}, ["trigger.alpha=abc", "[trigger] alpha", "number"]),
        ({"payload.mass": -1.0}, ["payload.mass=-1.0", "[payload] mass", "> 0"]),
        ({"seed": -1}, ["seed=-1", ">= 0"]),
        ({"n_quads": 2}, ["n_quads=2", "3 to 16"]),
        ({"mass_jitter": 1.5}, ["mass_jitter=1.5", "below 1"]),
        ({"gust_jitter": -0.1}, ["gust_jitter=-0.1", ">= 0"]),
    ],
)
def test_bad_values_name_the_parameter(params, words):
    base = dict(load_scenario("paper-circle").raw, name="paper-circle")
    with pytest.raises(ScenarioError) as e:
        make_scenario(base, params)
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_perturbations_are_seeded_and_documented_ranges():
    base = dict(load_scenario("paper-circle").raw, name="paper-circle")
    p = {"seed": 3, "mass_jitter": 0.3, "attachment_jitter": 0.02, "gust_jitter": 0.5, "force_jitter": 0.2}
    s1, d1 = make_scenario(base, p, duration=8.0)
    s2, d2 = make_scenario(base, p, duration=8.0)
    s3, d3 = make_scenario(base, dict(p, seed=4), duration=8.0)
    assert d1 == d2 and d1 != d3 and s1.to_dict() == s2.to_dict()
    assert s1.seed == 3
    assert 0.7 <= d1["payload_mass_factor"] <= 1.3
    off = np.asarray(s1.mismatch.attachment_offsets)
    assert off.shape == (4, 3) and np.all(np.abs(off) <= 0.02)
    assert 0 <= s1.wind.amplitude <= 0.5 and s1.wind.shape == "1-cos" and 1.0 <= s1.wind.t_start <= 4.8
    assert abs(s1.wind.direction[2]) <= math.sin(math.radians(15)) + 1e-12
    assert 0.0 <= np.linalg.norm(s1.disturbance.force) <= 0.2
    assert s1.system.payload_mass == 0.232  # controllers keep the nominal model
    # streams are independent: dropping the gust leaves the mass draw unchanged
    _, d4 = make_scenario(base, {k: v for k, v in p.items() if k != "gust_jitter"}, duration=8.0)
    assert d4["payload_mass_factor"] == d1["payload_mass_factor"] and d4["gust_amplitude_n"] == 0.0


@pytest.mark.parametrize("n", [3, 4, 6])
def test_n_quads_polygon(n):
    base = dict(load_scenario("paper-circle").raw, name="paper-circle")
    s, _ = make_scenario(base, {"n_quads": n})
    assert s.n_quads == n and np.allclose(s.system.cable_lengths, 1.0)
    r = np.hypot(s.system.attachments[:, 0], s.system.attachments[:, 1])
    assert np.allclose(r, 0.3048 * math.sqrt(2))
    if n == 4:  # the paper-circle box corners again
        ref = load_scenario("paper-circle").system.attachments
        assert np.allclose(s.system.attachments, ref)
