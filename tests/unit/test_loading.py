"""Scenario loading and validation: each rule has a test, and paper-circle round-trips."""
import numpy as np
import pytest

from drake_etnmpc import ScenarioError, load_scenario
from drake_etnmpc.config.loading import builtin_scenarios, scenario_from_dict
from drake_etnmpc.diagram import initial_state


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_paper_circle_defaults():
    s = load_scenario("paper-circle")
    sys = s.system
    assert s.n_quads == 4
    assert sys.payload_mass == 0.232 and sys.quad_mass == 0.25
    assert np.allclose(np.diag(sys.quad_inertia), [6.01e-4, 5.89e-4, 1.076e-3])
    assert (sys.thrust_min, sys.thrust_max) == (0.48, 4.24)
    a, b, c = 0.6096, 0.6096, 0.4572
    assert np.allclose(np.diag(sys.payload_inertia), 0.232 / 12 * np.array([b*b + c*c, a*a + c*c, a*a + b*b]))
    assert np.allclose(np.abs(sys.attachments), [0.3048, 0.3048, 0.2286])
    assert np.allclose(sys.cable_lengths, 1.0)
    assert (s.reference.kind, s.reference.radius, s.reference.period, s.reference.height) == ("circle", 1.0, 15.0, 0.5)


def test_initial_state_is_vertical_taut_and_at_rest():
    s = load_scenario("paper-circle")
    x = initial_state(s).reshape(5, 13)
    assert np.allclose(x[0, :3], [1.0, 0.0, 0.5])
    assert np.allclose(x[:, 7:], 0.0)
    quads = x[1:, :3]
    a = x[0, :3] + s.system.attachments
    assert np.allclose(quads - a, [0, 0, 1.0])
    d = np.linalg.norm(quads[:, None] - quads[None], axis=-1)
    assert np.isclose(d[0, 1], 0.6096) and np.isclose(d[0, 2], 0.862, atol=1e-3)  # the paper's 0.6 and 0.86 m


def test_builtins_all_load():
    names = builtin_scenarios()
    assert {"paper-circle", "paper-rectangle", "hover", "triangle-3", "hexagon-6", "obstacle"} <= set(names)
    for n in names:
        assert load_scenario(n).name == n


def test_round_trip_through_toml(tmp_path):
    s = load_scenario("paper-circle")
    p = write(tmp_path, s.to_toml())
    s2 = load_scenario(p)
    assert s2.to_dict() == s.to_dict()
    assert np.array_equal(initial_state(s2), initial_state(s))
    s3 = load_scenario("obstacle")
    assert load_scenario(write(tmp_path, s3.to_toml(), "o.toml")).to_dict() == s3.to_dict()


def test_partial_file_takes_defaults(tmp_path):
    s = load_scenario(write(tmp_path, "[payload]\nmass = 0.3\n"))
    assert s.system.payload_mass == 0.3 and s.n_quads == 4 and s.name == "s"


@pytest.mark.parametrize(
    "text, words",
    [
        ("[payload]\nmas = 0.3\n", ["[payload]", "mas"]),
        ("[payloadd]\nmass = 0.3\n", ["payloadd"]),
        ("[payload]\nmass = 'heavy'\n", ["[payload] mass", "heavy", "number"]),
        ("[payload]\nmass = 0.0\n", ["[payload] mass", "0.0", "> 0"]),
        ("[payload]\nmass = -1.0\n", ["[payload] mass", "-1.0"]),
        ("[quadrotor]\nmass = 0\n", ["[quadrotor] mass", "> 0"]),
        ("[quadrotor]\ninertia = [1e-3, 0.0, 1e-3]\n", ["[quadrotor] inertia", "> 0"]),
        ("[quadrotor]\ninertia = [1e-3, 1e-3]\n", ["[quadrotor] inertia", "3 entries"]),
        ("[payload]\ninertia = [1.0, 0.1, 0.1]\n", ["[payload] inertia", "triangle"]),
        ("[quadrotor]\nthrust_min = 5.0\n", ["thrust_min", "5.0", "thrust_max"]),
        ("[quadrotor]\nthrust_max = 3.0\n", ["thrust_max", "3.0", "weight"]),
        ("[cables]\nlengths = [1.0, 1.0, 1.0]\n", ["[cables] lengths", "3 lengths", "4 attachment"]),
        ("[cables]\nlengths = [1.0, 1.0, -1.0, 1.0]\n", ["[cables] lengths", "> 0"]),
        ("[cables]\nlengths = [1.0, 1.0, 0.0, 1.0]\n", ["[cables] lengths", "> 0"]),
        ("[cables]\nattachments = [[0.3, 0, 0], [-0.3, 0, 0]]\n", ["[cables] attachments", "2 points", "3 to 16"]),
        ("[cables]\nattachments = [[0.3, 0], [-0.3, 0, 0], [0, 0.3, 0]]\n", ["[cables] attachments", "3 coordinates"]),
        ("[reference]\nkind = 'spiral'\n", ["[reference] kind", "spiral", "circle"]),
        ("[nmpc]\nhorizon = 2.5\n", ["[nmpc] horizon", "whole number"]),
        ("[nmpc]\nsolver = 'cplex'\n", ["[nmpc] solver", "cplex"]),
        ("[nmpc]\ntension_min = 2.0\ntension_max = 1.0\n", ["tension_min", "tension_max"]),
        ("[trigger]\npreset = 'extreme'\n", ["[trigger] preset", "extreme"]),
        ("name = 3\n", ["name", "string"]),
        ("[[obstacles]]\nkind = 'cube'\n", ["obstacles[0] kind", "cube"]),
        ("payload = 3\n", ["[payload]", "table"]),
    ],
)
def test_validation_names_key_and_value(tmp_path, text, words):
    p = write(tmp_path, text)
    with pytest.raises(ScenarioError) as e:
        load_scenario(p)
    msg = str(e.value)
    assert "\n" not in msg
    assert str(p) in msg
    for w in words:
        assert w in msg, (w, msg)


def test_bad_toml_and_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(write(tmp_path, "[payload\nmass=1"))
    with pytest.raises(ScenarioError, match="no such file or built-in"):
        load_scenario("no-such-scenario")


@pytest.mark.parametrize("n", [3, 6, 16])
def test_any_team_size(n):
    from drake_etnmpc.config.params import polygon_attachments

    r = polygon_attachments(n, 0.4, 0.05)
    s = scenario_from_dict({"cables": {"attachments": r.tolist()}, "payload": {"mass": 0.2}})
    assert s.n_quads == n and np.allclose(s.system.cable_lengths, 1.0)
    t = s.system.hover_tensions()
    assert np.allclose(t, 0.2 * 9.81 / n)


def test_lift_margin_boundary():
    # 4 * thrust_max must cover 1.2 x the team's weight (4*0.25 + 0.232) * 9.81 = 14.503 N.
    ok = scenario_from_dict({"quadrotor": {"thrust_max": 3.63}})
    assert ok.system.thrust_max == 3.63
    with pytest.raises(ScenarioError, match="thrust_max"):
        scenario_from_dict({"quadrotor": {"thrust_max": 3.62}})
