"""The scenario schema is the dataclass fields: every field a key, every bound enforced with a
message naming the key, the key reference current, TOML out (tomli-w) read back unchanged."""
import ast
import dataclasses
import math
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from drake_etnmpc import ScenarioError
from drake_etnmpc.config.loading import builtin_scenarios, grasp_matrix_rank, load_scenario, scenario_from_dict
from drake_etnmpc.config.params import (
    CONTROLLERS, NMPC_CONTROLLERS, SOLVERS, TRIGGER_PRESETS, TopLevelKeys, box_inertia, polygon_attachments,
)
from drake_etnmpc.config.schema import SECTIONS, key_reference, keys_of, section_keys
from drake_etnmpc.control.allocation import allocation_matrices
from drake_etnmpc.core.plain import jsonable, plain
from drake_etnmpc.core.text import first_line

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "drake_etnmpc" / "config"

# How each key of the sections that build SystemParams reaches the scenario.
SYSTEM_KEYS = {
    ("payload", "mass"): lambda s: s.system.payload_mass,
    ("payload", "box"): lambda s: tuple(s.system.payload_box),
    ("payload", "inertia"): lambda s: tuple(np.diag(s.system.payload_inertia)),
    ("quadrotor", "mass"): lambda s: s.system.quad_mass,
    ("quadrotor", "inertia"): lambda s: tuple(np.diag(s.system.quad_inertia)),
    ("quadrotor", "thrust_min"): lambda s: s.system.thrust_min,
    ("quadrotor", "thrust_max"): lambda s: s.system.thrust_max,
    ("cables", "attachments"): lambda s: tuple(map(tuple, s.system.attachments)),
    ("cables", "lengths"): lambda s: tuple(s.system.cable_lengths),
    ("physics", "gravity"): lambda s: s.system.gravity,
}

ALL_KEYS = [("", k) for k in keys_of(TopLevelKeys)] + [(s, k) for s, cls in SECTIONS.items() for k in keys_of(cls)]
BOUNDED = [(s, k) for s, k in ALL_KEYS if k.bounds]
ID = lambda sk: f"{sk[0] or 'top'}.{sk[1].name}"  # noqa: E731


def tree_with(section: str, name: str, value) -> dict:
    if section == "":
        return {name: value}
    if section == "obstacles":
        return {"obstacles": [{name: value}]}
    return {section: {name: value}}


def label(section: str, name: str) -> str:
    return {"": name, "obstacles": f"obstacles[0] {name}"}.get(section, f"[{section}] {name}")


def toml_value(default):
    """The default as a TOML tree holds it (lists for tuples)."""
    if default is None:  # [payload] inertia: the box's
        return box_inertia(0.232, (0.6096, 0.6096, 0.4572)).tolist()
    return plain(default)


def reached(scen, section: str, name: str):
    if (section, name) in SYSTEM_KEYS:
        return SYSTEM_KEYS[section, name](scen)
    if section == "":
        return getattr(scen, name)
    owner = scen.obstacles[0] if section == "obstacles" else getattr(scen, section)
    return getattr(owner, name)


# --------------------------------------------------------------------------- one schema


def test_sections_are_the_dataclass_fields():
    keys = section_keys()
    assert set(keys) == set(SECTIONS)
    for section, cls in SECTIONS.items():
        assert keys[section] == tuple(f.name for f in dataclasses.fields(cls)), section
        for k in keys_of(cls):
            assert k.doc and "\n" not in k.doc, (section, k.name)
            assert k.kind != "str" or k.choices or section == "", (section, k.name)


@pytest.mark.parametrize("section, key", ALL_KEYS, ids=map(ID, ALL_KEYS))
def test_every_key_is_accepted_and_reaches_the_scenario(section, key):
    value = toml_value(key.default)
    scen = scenario_from_dict(tree_with(section, key.name, value))
    assert plain(reached(scen, section, key.name)) == value, (section, key.name)


VIOLATIONS = {">0": (0.0, -1.0), ">=0": (-1.0,), "[0,1]": (-0.1, 1.5), "(0,1]": (0.0, 1.5)}
PHRASES = {">0": "must be > 0", ">=0": "must be >= 0", "[0,1]": "must be between 0 and 1",
           "(0,1]": "must be > 0 and <= 1"}
EDGES = {">0": (), ">=0": (0.0,), "[0,1]": (0.0, 1.0), "(0,1]": (1.0,)}


def entries(key, x, others=None):
    """A value of the key's shape: ``x``, for a list its last entry (the others ``others``, default ``x``)."""
    x = int(x) if key.kind == "int" and float(x).is_integer() else x
    if key.kind != "vector":
        return x
    n = key.length or 4
    return [x if others is None else others] * (n - 1) + [x]


@pytest.mark.parametrize("section, key", BOUNDED, ids=map(ID, BOUNDED))
def test_each_bound_violated_is_one_message_naming_key_and_value(section, key):
    for x in VIOLATIONS[key.bounds]:
        v = entries(key, x, others=0.5)
        with pytest.raises(ScenarioError) as e:
            scenario_from_dict(tree_with(section, key.name, v))
        assert str(e.value) == f"{label(section, key.name)} = {v}: {PHRASES[key.bounds]}"


@pytest.mark.parametrize("section, key", BOUNDED, ids=map(ID, BOUNDED))
def test_each_bound_admits_its_edge(section, key):
    for x in EDGES[key.bounds]:
        v = entries(key, x)
        scen = scenario_from_dict(tree_with(section, key.name, v))
        assert plain(reached(scen, section, key.name)) == v


@pytest.mark.parametrize("section, key", ALL_KEYS, ids=map(ID, ALL_KEYS))
def test_wrong_type_shape_and_inf_are_refused_by_kind(section, key):
    where = label(section, key.name)
    bad, words = {"str": (3, "must be a string"), "bool": (1, "must be true or false"),
                  "points": ([[0.0, 0.0]], "3 coordinates"), "vector": ("x", "must be a list of numbers")
                  }.get(key.kind, ("x", "must be a number"))
    with pytest.raises(ScenarioError, match=f"^{re.escape(where)} = .*{words}"):
        scenario_from_dict(tree_with(section, key.name, bad))
    if key.kind == "vector" and key.length:
        v = [1.0] * (key.length + 1)
        with pytest.raises(ScenarioError, match=f"must have {key.length} entries, has {key.length + 1}"):
            scenario_from_dict(tree_with(section, key.name, v))
    if key.kind == "float":
        if key.inf:  # an open-ended time
            assert reached(scenario_from_dict(tree_with(section, key.name, math.inf)), section, key.name) == math.inf
        else:
            with pytest.raises(ScenarioError, match=f"^{re.escape(where)} = inf: must be finite"):
                scenario_from_dict(tree_with(section, key.name, math.inf))


def test_choices_are_the_shared_names():
    choices = {(s, k.name): k.choices for s, k in ALL_KEYS if k.choices}
    assert choices[("nmpc", "solver")] == SOLVERS == ("snopt", "ipopt", "osqp")
    assert choices[("trigger", "preset")] == tuple(TRIGGER_PRESETS) == ("loose", "medium", "tight")
    assert CONTROLLERS == ("etnmpc", "periodic-nmpc", "geometric") and set(NMPC_CONTROLLERS) < set(CONTROLLERS)
    for (section, name), allowed in choices.items():
        with pytest.raises(ScenarioError) as e:
            scenario_from_dict(tree_with(section, name, "no-such-choice"))
        assert str(e.value) == f"{label(section, name)} = 'no-such-choice': must be one of {', '.join(allowed)}"


def test_key_reference_is_current():
    path = ROOT / "docs" / "scenario-keys.md"
    fix = ("run: python -c 'from drake_etnmpc.config.schema import write_key_reference; "
           "write_key_reference(\"docs/scenario-keys.md\")'")
    assert path.is_file(), f"{path} missing; {fix}"
    assert path.read_text(encoding="utf-8") == key_reference(), f"{path} is out of date; {fix}"
    for s, k in ALL_KEYS:
        assert f"| `{k.name}` |" in key_reference()


# --------------------------------------------------------------------------- TOML out


@pytest.mark.parametrize("name", sorted(builtin_scenarios()))
def test_every_builtin_round_trips_through_tomli_w(tmp_path, name):
    s = load_scenario(name)
    text = s.to_toml()
    assert tomllib.loads(text) == plain(s.to_dict())  # the text is exactly the dict
    assert "t_end = inf" in text  # [disturbance] t_end: open-ended by default
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    s2 = load_scenario(p)
    assert s2.to_dict() == s.to_dict()
    assert s2.disturbance.t_end == math.inf


def test_finite_and_infinite_times_round_trip(tmp_path):
    s = scenario_from_dict({"name": "times", "disturbance": {"force": [0.1, 0, 0], "t_start": 1.0, "t_end": 2.5},
                            "thrust_loss": {"fraction": 0.5, "t_start": 1.0},
                            "solver_faults": {"failure_probability": 0.2, "t_end": 4.0}})
    p = tmp_path / "t.toml"
    p.write_text(s.to_toml())
    s2 = load_scenario(p)
    assert (s2.disturbance.t_end, s2.thrust_loss.t_end, s2.solver_faults.t_end) == (2.5, math.inf, 4.0)
    assert s2.to_dict() == s.to_dict()


def test_plain_and_jsonable():
    v = {"a": np.array([[1.0, np.inf]]), "b": (np.int64(3), np.bool_(True)), "c": np.float32(0.5), "d": np.array(2.0)}
    assert plain(v) == {"a": [[1.0, math.inf]], "b": [3, True], "c": 0.5, "d": 2.0}
    assert type(plain(v)["b"][0]) is int and type(plain(v)["b"][1]) is bool
    assert jsonable(v)["a"] == [[1.0, None]] and jsonable([math.nan, -math.inf, 1]) == [None, None, 1]


def test_first_line():
    assert first_line(RuntimeError("  first\nsecond")) == "first"
    assert first_line(KeyError()) == "KeyError" and first_line(KeyError(), if_empty="") == ""


# --------------------------------------------------------------------------- layers


@pytest.mark.parametrize("points", [
    [[0.3, 0.3, 0.2], [-0.3, 0.3, 0.2], [-0.3, -0.3, 0.2], [0.3, -0.3, 0.2]],
    [[0.3, 0, 0], [-0.3, 0, 0], [0.1, 0, 0]],  # on one line through the CoM
    [[0.3, 0.5, 0.2], [-0.3, 0.5, 0.2], [0.1, 0.5, 0.2]],  # on one line away from the CoM
    *[[[0.3, 0.5, 0.2], [-0.3, 0.5, 0.2], [0.1, 0.5 + eps, 0.2]] for eps in (1e-12, 1e-10, 1e-9, 1e-8, 1e-6)],
    *[[[0.4, 0, 0], [-0.4, 0, 0], [0.0, eps, 0]] for eps in (1e-11, 1e-10, 1e-9, 1e-8)],
    polygon_attachments(3, 0.4, 0.05).tolist(), polygon_attachments(16, 0.4, 0.05).tolist(),
])
def test_grasp_rank_is_the_allocators(points):
    """The loading's rank test (numpy, no pydrake) accepts exactly what the allocator accepts."""
    try:
        allocation_matrices(np.array(points))
        allocator_ok = True
    except ValueError:
        allocator_ok = False
    assert (grasp_matrix_rank(np.array(points)) == 6) == allocator_ok
    if allocator_ok:
        scenario_from_dict({"cables": {"attachments": points}})
    else:
        with pytest.raises(ScenarioError, match=r"^\[cables\] attachments = .*the points lie on one line"):
            scenario_from_dict({"cables": {"attachments": points}})


def test_config_layers():
    """params imports nothing of the package; no config module imports the package inside a function;
    `import drake_etnmpc` (scenarios only) does not load pydrake."""
    tree = ast.parse((CONFIG / "params.py").read_text())
    assert not [n for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and (n.module or "").startswith("drake")]
    for path in CONFIG.glob("*.py"):
        for fn in ast.walk(ast.parse(path.read_text())):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                local = [n for n in ast.walk(fn) if isinstance(n, (ast.Import, ast.ImportFrom))]
                assert not local, f"{path.name}: {fn.name} imports inside the function"
    code = "import sys, drake_etnmpc; drake_etnmpc.load_scenario('obstacle'); print('pydrake' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "False"
