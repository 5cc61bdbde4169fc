"""The scenario file's schema, derived from the section dataclasses of ``config/params.py``.

:data:`SECTIONS` names the dataclass of each TOML section; a field's annotation gives its key's
type and shape (``float``, ``int``, ``bool``, ``str``, ``tuple[float, float]`` for a list of
two numbers, ``tuple[float, ...]`` for any number, ``tuple[tuple[float, float, float], ...]``
for a list of points) and its :func:`~drake_etnmpc.config.params.param` metadata the bounds,
choices, unit and meaning. :func:`validate_tree` checks a TOML tree key by key against them;
the checks that need several keys are in ``config/loading.py``. :func:`key_reference` renders
the same fields as the table of ``docs/scenario-keys.md``.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drake_etnmpc.config.params import (
    CablesSection, CommParams, ControllerParams, DisturbanceParams, EstimatorParams, MassChangeParams, MismatchParams,
    NmpcParams, NoiseParams, Obstacle, PayloadSection, PhysicsSection, QuadrotorSection, ReferenceParams, ScenarioError,
    SimulationParams, SolverFaultParams, ThrustLossParams, TopLevelKeys, TriggerParams, WindParams,
)

__all__ = ["SECTIONS", "Key", "keys_of", "section_keys", "validate_tree", "key_reference", "write_key_reference"]

#: TOML section -> the dataclass whose fields are its keys (``obstacles``: each ``[[obstacles]]`` table).
SECTIONS = {
    "payload": PayloadSection,
    "quadrotor": QuadrotorSection,
    "cables": CablesSection,
    "physics": PhysicsSection,
    "reference": ReferenceParams,
    "nmpc": NmpcParams,
    "trigger": TriggerParams,
    "estimator": EstimatorParams,
    "controller": ControllerParams,
    "obstacles": Obstacle,
    "simulation": SimulationParams,
    "disturbance": DisturbanceParams,
    "wind": WindParams,
    "mass_change": MassChangeParams,
    "thrust_loss": ThrustLossParams,
    "noise": NoiseParams,
    "comm": CommParams,
    "solver_faults": SolverFaultParams,
    "mismatch": MismatchParams,
}


@dataclass(frozen=True)
class Key:
    """One TOML key, as its dataclass field declares it.

    ``kind`` is ``float``, ``int``, ``bool``, ``str``, ``vector`` (a list of numbers, ``length``
    entries, any number when None) or ``points`` (a list of [x, y, z]).
    """

    name: str
    kind: str
    length: int | None
    default: Any
    bounds: str | None
    choices: tuple
    unit: str
    doc: str
    inf: bool
    default_doc: str


def _kind(annotation) -> tuple[str, int | None]:
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return _kind(args[0])
    if annotation in (float, int, bool, str):
        return annotation.__name__, None
    if typing.get_origin(annotation) is tuple:
        args = typing.get_args(annotation)
        if args == (tuple[float, float, float], ...):
            return "points", None
        if args == (float, ...):
            return "vector", None
        if args and all(a is float for a in args):
            return "vector", len(args)
    raise TypeError(f"no TOML kind for the annotation {annotation!r}")


@functools.cache
def keys_of(cls) -> tuple[Key, ...]:
    """The TOML keys of a section dataclass (or :class:`TopLevelKeys`), in field order."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if "doc" not in f.metadata:
            raise TypeError(f"{cls.__name__}.{f.name}: a section field must be declared with param()")
        kind, length = _kind(hints[f.name])
        m = f.metadata
        out.append(Key(f.name, kind, length, f.default, m["bounds"], m["choices"], m["unit"], m["doc"], m["inf"],
                       m["default_doc"]))
    return tuple(out)


def section_keys() -> dict[str, tuple[str, ...]]:
    """Every section's key names, in field order (``obstacles`` included)."""
    return {s: tuple(k.name for k in keys_of(cls)) for s, cls in SECTIONS.items()}


# --------------------------------------------------------------------------- validation


def _fmt(v) -> str:
    return repr(v) if isinstance(v, str) else str(v)


def _check_number(where: str, v, kind: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ScenarioError(f"{where} = {_fmt(v)}: must be a number")
    if kind == "int":
        if isinstance(v, float) and not v.is_integer():
            raise ScenarioError(f"{where} = {_fmt(v)}: must be a whole number")
        return int(v)
    if not math.isfinite(v):
        raise ScenarioError(f"{where} = {_fmt(v)}: must be finite")
    return float(v)


def _check_bounds(where: str, v, bounds: str | None) -> None:
    vals = np.atleast_1d(np.asarray(v, dtype=float))
    if bounds == ">0" and np.any(vals <= 0):
        raise ScenarioError(f"{where} = {_fmt(v)}: must be > 0")
    if bounds == ">=0" and np.any(vals < 0):
        raise ScenarioError(f"{where} = {_fmt(v)}: must be >= 0")
    if bounds == "[0,1]" and np.any((vals < 0) | (vals > 1)):
        raise ScenarioError(f"{where} = {_fmt(v)}: must be between 0 and 1")
    if bounds == "(0,1]" and np.any((vals <= 0) | (vals > 1)):
        raise ScenarioError(f"{where} = {_fmt(v)}: must be > 0 and <= 1")


def check_value(where: str, v, key: Key):
    """``v`` checked against ``key`` (type, shape, bounds, choices) and cleaned (ints, floats,
    lists); ``where`` names the key in the message."""
    if key.inf and isinstance(v, float) and v == math.inf:
        return v  # an open-ended time interval
    if key.kind == "bool":
        if not isinstance(v, bool):
            raise ScenarioError(f"{where} = {_fmt(v)}: must be true or false")
        return v
    if key.kind == "str":
        if not isinstance(v, str):
            raise ScenarioError(f"{where} = {_fmt(v)}: must be a string")
        if key.choices and v not in key.choices:
            raise ScenarioError(f"{where} = {_fmt(v)}: must be one of {', '.join(key.choices)}")
        return v
    if key.kind == "points":
        if not isinstance(v, list) or not all(isinstance(p, list) for p in v):
            raise ScenarioError(f"{where} = {_fmt(v)}: must be a list of [x, y, z] points")
        for p in v:
            if len(p) != 3:
                raise ScenarioError(f"{where} = {_fmt(v)}: every point needs 3 coordinates, {_fmt(p)} has {len(p)}")
        return [[_check_number(where, x, "float") for x in p] for p in v]
    if key.kind == "vector":
        if not isinstance(v, list):
            raise ScenarioError(f"{where} = {_fmt(v)}: must be a list of numbers")
        if key.length is not None and len(v) != key.length:
            raise ScenarioError(f"{where} = {_fmt(v)}: must have {key.length} entries, has {len(v)}")
        out = [_check_number(where, x, "float") for x in v]
    else:
        out = _check_number(where, v, key.kind)
    _check_bounds(where, out, key.bounds)
    return out


def _validate_section(label: str, section: dict, cls) -> dict:
    keys = {k.name: k for k in keys_of(cls)}
    out = {}
    for k, v in section.items():
        if k not in keys:
            raise ScenarioError(f"{label} unknown key {k!r} (known: {', '.join(keys)})")
        out[k] = check_value(f"{label} {k}", v, keys[k])
    return out


def validate_tree(tree: dict, origin: str) -> dict:
    """Each key of a raw TOML tree checked on its own (unknown sections and keys, types, shapes,
    bounds, choices); returns the cleaned tree. Raises :class:`ScenarioError` naming the key."""
    if not isinstance(tree, dict):
        raise ScenarioError(f"{origin}: a scenario must be a table of sections")
    top = {k.name: k for k in keys_of(TopLevelKeys)}
    clean: dict[str, Any] = {}
    for key, value in tree.items():
        if key in top:
            clean[key] = check_value(key, value, top[key])
            continue
        if key not in SECTIONS:
            known = ", ".join(sorted(list(SECTIONS) + list(top)))
            raise ScenarioError(f"unknown key {key!r} (known: {known})")
        if key == "obstacles":
            if not isinstance(value, list) or not all(isinstance(o, dict) for o in value):
                raise ScenarioError("obstacles: must be an array of tables ([[obstacles]])")
            clean[key] = [_validate_section(f"obstacles[{j}]", o, Obstacle) for j, o in enumerate(value)]
            continue
        if not isinstance(value, dict):
            raise ScenarioError(f"[{key}] = {_fmt(value)}: must be a table")
        clean[key] = _validate_section(f"[{key}]", value, SECTIONS[key])
    return clean


# --------------------------------------------------------------------------- the key reference

_BOUNDS_TEXT = {">0": "> 0", ">=0": "≥ 0", "[0,1]": "in [0, 1]", "(0,1]": "in (0, 1]"}


def _cell(v) -> str:
    """A default value as TOML writes it, on one line."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, tuple):
        return "[" + ", ".join(_cell(x) for x in v) + "]"
    return repr(v)


def _type_text(k: Key) -> str:
    if k.kind == "vector":
        return f"float[{k.length}]" if k.length else "float[…]"
    if k.kind == "points":
        return "[[x, y, z], …]"
    return "string" if k.kind == "str" else k.kind


def _row(section: str, k: Key) -> str:
    value = "" if k.default is None else f"`{_cell(k.default)}`"
    if k.default_doc:  # what the default means; instead of a value too long for the table
        value = k.default_doc if not value or len(value) > 40 else f"{value} ({k.default_doc})"
    limits = ("one of " + ", ".join(f"`{c}`" for c in k.choices)) if k.choices else _BOUNDS_TEXT.get(k.bounds, "")
    if k.inf:
        limits += ", or inf"
    cells = (section, f"`{k.name}`", _type_text(k), value, limits, k.unit, k.doc)
    return "| " + " | ".join(cells) + " |"


def key_reference() -> str:
    """Every scenario key as a Markdown table (section, key, type, default, bounds, unit, meaning)."""
    lines = [
        "# Scenario keys",
        "",
        "Generated from the fields of `drake_etnmpc/config/params.py` by",
        "`drake_etnmpc.config.schema.write_key_reference(\"docs/scenario-keys.md\")`; a test keeps it current.",
        "Every key is optional; the defaults are the `paper-circle` values, and the fault sections' defaults",
        "mean no fault. Bounds apply to every entry of a list. The checks across keys (thrust against",
        "weight, cable lengths against attachment points, ...) are listed in `drake_etnmpc/config/loading.py`.",
        "",
        "| section | key | type | default | bounds | unit | meaning |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += [_row("(top level)", k) for k in keys_of(TopLevelKeys)]
    for section, cls in SECTIONS.items():
        label = "[[obstacles]]" if section == "obstacles" else f"[{section}]"
        lines += [_row(label, k) for k in keys_of(cls)]
    return "\n".join(lines) + "\n"


def write_key_reference(path: str | Path) -> Path:
    """Write :func:`key_reference` to ``path`` (the repository's ``docs/scenario-keys.md``)."""
    path = Path(path)
    path.write_text(key_reference(), encoding="utf-8")
    return path
