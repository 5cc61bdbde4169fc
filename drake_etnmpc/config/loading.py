"""Scenarios: parameter dataclasses, TOML loading and validation, in one place.

A scenario is a TOML file (DESIGN.md section 5); every key is optional and
defaults to the ``paper-circle`` value (DESIGN.md section 4). Validation
happens here and only here: an unknown section or key, a wrong type, a wrong
array length or a physically impossible value raises :class:`ScenarioError`
with a message that names the key and the value.

Sections and keys (units SI)::

    name = "paper-circle"
    description = "..."
    [payload]     mass, box = [lx, ly, lz]  or  inertia = [Ixx, Iyy, Izz]
    [quadrotor]   mass, inertia = [Ixx, Iyy, Izz], thrust_min, thrust_max
    [cables]      attachments = [[x, y, z], ...] (payload frame), lengths = [...]
    [physics]     gravity (m/s², >= 0)
    [reference]   kind = "circle" | "rectangle" | "hover", radius, period,
                  height, center = [x, y], size = [a, b] (rectangle), yaw
    [nmpc]        dt, horizon, horizon_min, solver, tension_min, tension_max,
                  separation_min, separation_max, obstacle_margin,
                  q_position, q_attitude, q_velocity, q_angular_velocity,
                  r_force, r_moment, r_lambda, r_force_rate, r_moment_rate,
                  r_lambda_rate, input_delay, cable_lag_wn, cable_lag_zeta,
                  cable_lag_tau, terminal_scale, max_iterations, sqp_iterations
    [trigger]     preset = "loose" | "medium" | "tight", alpha, beta, sigma,
                  epsilon, weights = [w_p, w_q, w_v, w_w], period,
                  ancillary (bool), ancillary_q_scale, constrained_sqp_iterations
    [controller]  rate_hz, k_xi, k_omega (cable), k_R, k_Omega (attitude),
                  kp, kd, ki, kr, kw (geometric payload controller)
    [[obstacles]] kind = "sphere" | "cylinder", center = [x, y, z], radius, margin
    [simulation]  duration, accuracy (0: fixed-step RK2; > 0: error-controlled RK3)
    [disturbance] force = [Fx, Fy, Fz] (world), moment = [Mx, My, Mz] (body),
                  t_start, t_end

Faults and uncertainty (every default means "no fault", see
:mod:`drake_etnmpc.faults` for the systems that realise them)::

    seed = 0                                  # drives noise, message loss, injected failures
    [wind]          amplitude (N, peak), direction = [x, y, z] (world), t_start,
                    duration, shape = "1-cos" | "step"
    [mass_change]   time, mass_factor, inertia_factor (default = mass_factor);
                    the plant's payload changes in flight, the controllers' model does not
    [thrust_loss]   quad, fraction (of thrust_max), t_start, t_end
    [noise]         position_std (m), attitude_std (rad), velocity_std (m/s),
                    angular_velocity_std (rad/s), rate_hz (0: controller rate)
    [comm]          loss_probability, delay (s): plan messages NMPC -> team
    [solver_faults] failure_probability, t_start, t_end, time_limit (s, 0: none)
    [mismatch]      payload_mass_factor, attachment_offsets = [[dx, dy, dz], ...]:
                    the plant's true payload differs from the controllers' model

The cable count N is the number of attachment points (3 to 16). When only
``attachments`` is given every cable gets the default length; when both are
given their lengths must match.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from drake_etnmpc.config.params import (
    GRAVITY, TRIGGER_PRESETS, CommParams, ControllerParams, DisturbanceParams, MassChangeParams, MismatchParams,
    NmpcParams, NoiseParams, Obstacle, ReferenceParams, ScenarioError, SimulationParams, SolverFaultParams,
    SystemParams, ThrustLossParams, TriggerParams, WindParams, box_inertia,
)
from drake_etnmpc.config.scenario import Scenario

__all__ = ["load_scenario", "scenario_from_dict", "builtin_scenarios", "check_ancillary_allowed"]

BUILTIN_DIR = Path(__file__).parent / "scenarios"
N_MIN, N_MAX = 3, 16
LIFT_MARGIN = 1.2


# --------------------------------------------------------------------------- schema

_NUM = (int, float)
_REQUIRED_POSITIVE = object()


def _default_tree() -> dict:
    """The paper-circle values, as the TOML tree."""
    r = [[sx * 0.3048, sy * 0.3048, 0.2286] for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    return {
        "payload": {"mass": 0.232, "box": [0.6096, 0.6096, 0.4572]},
        "quadrotor": {"mass": 0.25, "inertia": [6.01e-4, 5.89e-4, 1.076e-3], "thrust_min": 0.48, "thrust_max": 4.24},
        "cables": {"attachments": r, "lengths": [1.0] * 4},
    }


# key -> (kind, constraint). kinds: "float", "int", "str", "vec3", "vec2", "vec4", "bool".
_SCHEMA: dict[str, dict[str, tuple]] = {
    "payload": {"mass": ("float", ">0"), "box": ("vec3", ">0"), "inertia": ("vec3", ">0")},
    "quadrotor": {
        "mass": ("float", ">0"),
        "inertia": ("vec3", ">0"),
        "thrust_min": ("float", ">=0"),
        "thrust_max": ("float", ">0"),
    },
    "cables": {"attachments": ("points", None), "lengths": ("floats", ">0")},
    "physics": {"gravity": ("float", ">=0")},
    "reference": {
        "kind": ("str", ("circle", "rectangle", "hover")),
        "radius": ("float", ">0"),
        "period": ("float", ">0"),
        "height": ("float", None),
        "center": ("vec2", None),
        "size": ("vec2", ">0"),
        "yaw": ("float", None),
    },
    "nmpc": {
        "dt": ("float", ">0"),
        "horizon": ("int", ">0"),
        "horizon_min": ("int", ">0"),
        "solver": ("str", ("snopt", "ipopt", "osqp")),
        "tension_min": ("float", ">=0"),
        "tension_max": ("float", ">0"),
        "separation_min": ("float", ">=0"),
        "separation_max": ("float", ">0"),
        "q_position": ("float", ">=0"),
        "q_attitude": ("float", ">=0"),
        "q_velocity": ("float", ">=0"),
        "q_angular_velocity": ("float", ">=0"),
        "r_force": ("float", ">=0"),
        "r_moment": ("float", ">=0"),
        "r_lambda": ("float", ">=0"),
        "r_force_rate": ("float", ">=0"),
        "r_moment_rate": ("float", ">=0"),
        "r_lambda_rate": ("float", ">=0"),
        "input_delay": ("float", ">=0"),
        "cable_lag_wn": ("float", ">=0"),
        "cable_lag_zeta": ("float", ">0"),
        "cable_lag_tau": ("float", ">=0"),
        "terminal_scale": ("float", ">=0"),
        "max_iterations": ("int", ">0"),
        "sqp_iterations": ("int", ">0"),
        "obstacle_margin": ("float", ">=0"),
    },
    "trigger": {
        "preset": ("str", tuple(TRIGGER_PRESETS)),
        "ancillary": ("bool", None),
        "ancillary_q_scale": ("float", ">0"),
        "constrained_sqp_iterations": ("int", ">0"),
        "alpha": ("float", ">=0"),
        "beta": ("float", ">=0"),
        "sigma": ("int", ">0"),
        "epsilon": ("float", ">=0"),
        "weights": ("vec4", ">=0"),
        "period": ("float", ">=0"),
    },
    "controller": {
        "rate_hz": ("float", ">0"),
        "k_xi": ("float", ">0"),
        "k_omega": ("float", ">0"),
        "k_R": ("vec3", ">0"),
        "k_Omega": ("vec3", ">0"),
        "kp": ("float", ">0"),
        "kd": ("float", ">0"),
        "ki": ("float", ">=0"),
        "kr": ("float", ">0"),
        "kw": ("float", ">0"),
    },
    "simulation": {"duration": ("float", ">0"), "accuracy": ("float", ">=0")},
    "disturbance": {
        "force": ("vec3", None),
        "moment": ("vec3", None),
        "t_start": ("float", ">=0"),
        "t_end": ("time", ">=0"),
    },
    "wind": {
        "amplitude": ("float", ">=0"),
        "direction": ("vec3", None),
        "t_start": ("float", ">=0"),
        "duration": ("float", ">0"),
        "shape": ("str", ("1-cos", "step")),
    },
    "mass_change": {"time": ("float", ">=0"), "mass_factor": ("float", ">0"), "inertia_factor": ("float", ">0")},
    "thrust_loss": {
        "quad": ("int", ">=0"),
        "fraction": ("float", "(0,1]"),
        "t_start": ("float", ">=0"),
        "t_end": ("time", ">=0"),
    },
    "noise": {
        "position_std": ("float", ">=0"),
        "attitude_std": ("float", ">=0"),
        "velocity_std": ("float", ">=0"),
        "angular_velocity_std": ("float", ">=0"),
        "rate_hz": ("float", ">=0"),
    },
    "comm": {"loss_probability": ("float", "[0,1]"), "delay": ("float", ">=0")},
    "solver_faults": {
        "failure_probability": ("float", "[0,1]"),
        "t_start": ("float", ">=0"),
        "t_end": ("time", ">=0"),
        "time_limit": ("float", ">=0"),
    },
    "mismatch": {"payload_mass_factor": ("float", ">0"), "attachment_offsets": ("points", None)},
    "obstacles": {
        "kind": ("str", ("sphere", "cylinder")),
        "center": ("vec3", None),
        "radius": ("float", ">0"),
        "margin": ("float", ">=0"),
    },
}
_TOP_KEYS = {"name": "str", "description": "str", "seed": "int"}


def _fmt(v) -> str:
    return repr(v) if isinstance(v, str) else str(v)


def _check_number(where: str, v, kind: str) -> float:
    if isinstance(v, bool) or not isinstance(v, _NUM):
        raise ScenarioError(f"{where} = {_fmt(v)}: must be a number")
    if kind == "int":
        if isinstance(v, float) and not v.is_integer():
            raise ScenarioError(f"{where} = {_fmt(v)}: must be a whole number")
        return int(v)
    if not math.isfinite(v):
        raise ScenarioError(f"{where} = {_fmt(v)}: must be finite")
    return float(v)


def _check_constraint(where: str, v, constraint) -> None:
    vals = np.atleast_1d(np.asarray(v, dtype=float))
    if constraint == ">0" and np.any(vals <= 0):
        raise ScenarioError(f"{where} = {_fmt(v)}: must be > 0")
    if constraint == ">=0" and np.any(vals < 0):
        raise ScenarioError(f"{where} = {_fmt(v)}: must be >= 0")
    if constraint == "[0,1]" and np.any((vals < 0) | (vals > 1)):
        raise ScenarioError(f"{where} = {_fmt(v)}: must be between 0 and 1")
    if constraint == "(0,1]" and np.any((vals <= 0) | (vals > 1)):
        raise ScenarioError(f"{where} = {_fmt(v)}: must be > 0 and <= 1")


def _check_value(where: str, v, kind: str, constraint):
    if kind == "time" and isinstance(v, float) and v == math.inf:
        return v  # an open-ended time interval
    if kind in ("float", "int", "time"):
        out = _check_number(where, v, "int" if kind == "int" else "float")
    elif kind == "bool":
        if not isinstance(v, bool):
            raise ScenarioError(f"{where} = {_fmt(v)}: must be true or false")
        return v
    elif kind == "str":
        if not isinstance(v, str):
            raise ScenarioError(f"{where} = {_fmt(v)}: must be a string")
        if isinstance(constraint, tuple) and v not in constraint:
            raise ScenarioError(f"{where} = {_fmt(v)}: must be one of {', '.join(constraint)}")
        return v
    elif kind in ("vec2", "vec3", "vec4", "floats"):
        n = {"vec2": 2, "vec3": 3, "vec4": 4}.get(kind)
        if not isinstance(v, list):
            raise ScenarioError(f"{where} = {_fmt(v)}: must be a list of numbers")
        if n is not None and len(v) != n:
            raise ScenarioError(f"{where} = {_fmt(v)}: must have {n} entries, has {len(v)}")
        out = [_check_number(where, x, "float") for x in v]
    elif kind == "points":
        if not isinstance(v, list) or not all(isinstance(p, list) for p in v):
            raise ScenarioError(f"{where} = {_fmt(v)}: must be a list of [x, y, z] points")
        for p in v:
            if len(p) != 3:
                raise ScenarioError(f"{where} = {_fmt(v)}: every point needs 3 coordinates, {_fmt(p)} has {len(p)}")
        out = [[_check_number(where, x, "float") for x in p] for p in v]
        return out
    else:  # pragma: no cover - schema typo
        raise AssertionError(kind)
    if constraint in (">0", ">=0", "[0,1]", "(0,1]"):
        _check_constraint(where, out, constraint)
    return out


def _validate_tree(tree: dict, origin: str) -> dict:
    """Type/shape/range checks of a raw TOML tree; returns a cleaned copy."""
    if not isinstance(tree, dict):
        raise ScenarioError(f"{origin}: a scenario must be a table of sections")
    clean: dict[str, Any] = {}
    for key, value in tree.items():
        if key in _TOP_KEYS:
            kind = _TOP_KEYS[key]
            clean[key] = _check_value(key, value, kind, ">=0" if kind == "int" else None)
            continue
        if key not in _SCHEMA:
            known = ", ".join(sorted(list(_SCHEMA) + list(_TOP_KEYS)))
            raise ScenarioError(f"unknown key {key!r} (known: {known})")
        if key == "obstacles":
            if not isinstance(value, list) or not all(isinstance(o, dict) for o in value):
                raise ScenarioError("obstacles: must be an array of tables ([[obstacles]])")
            items = []
            for j, o in enumerate(value):
                items.append(_validate_section(f"obstacles[{j}]", o, _SCHEMA["obstacles"]))
            clean[key] = items
            continue
        if not isinstance(value, dict):
            raise ScenarioError(f"[{key}] = {_fmt(value)}: must be a table")
        clean[key] = _validate_section(f"[{key}]", value, _SCHEMA[key])
    return clean


def _validate_section(label: str, section: dict, schema: dict) -> dict:
    out = {}
    for k, v in section.items():
        if k not in schema:
            raise ScenarioError(f"{label} unknown key {k!r} (known: {', '.join(schema)})")
        kind, constraint = schema[k]
        out[k] = _check_value(f"{label} {k}", v, kind, constraint)
    return out


def _merge(base: dict, over: dict) -> dict:
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = {**out[k], **v}
        else:
            out[k] = v
    return out


def scenario_from_dict(tree: dict, origin: str = "<dict>") -> Scenario:
    """Validate a TOML-shaped dict (missing keys take paper-circle values)."""
    clean = _validate_tree(tree, origin)
    full = _merge(_default_tree(), clean)

    pay = full["payload"]
    quad = full["quadrotor"]
    cab = full["cables"]

    attachments = np.asarray(cab["attachments"], dtype=float).reshape(-1, 3)
    n = attachments.shape[0]
    if not (N_MIN <= n <= N_MAX):
        raise ScenarioError(f"[cables] attachments: {n} points, the team needs {N_MIN} to {N_MAX} quadrotors")
    if "lengths" in clean.get("cables", {}):
        lengths = np.asarray(cab["lengths"], dtype=float)
        if lengths.shape[0] != n:
            raise ScenarioError(
                f"[cables] lengths = {cab['lengths']}: {lengths.shape[0]} lengths for {n} attachment points"
            )
    elif "attachments" in clean.get("cables", {}):
        lengths = np.full(n, 1.0)
    else:
        lengths = np.asarray(cab["lengths"], dtype=float)
    if lengths.shape[0] != n:
        raise ScenarioError(f"[cables] lengths = {lengths.tolist()}: {lengths.shape[0]} lengths for {n} attachment points")

    mass_L = pay["mass"]
    box = np.asarray(pay.get("box", [0.6096, 0.6096, 0.4572]), dtype=float)
    if "inertia" in pay:
        JL = np.asarray(pay["inertia"], dtype=float)
    else:
        JL = box_inertia(mass_L, box)
    _check_triangle(f"[payload] inertia", JL)
    Jq = np.asarray(quad["inertia"], dtype=float)
    _check_triangle(f"[quadrotor] inertia", Jq)
    if quad["thrust_min"] >= quad["thrust_max"]:
        raise ScenarioError(
            f"[quadrotor] thrust_min = {quad['thrust_min']}: must be below thrust_max = {quad['thrust_max']}"
        )
    g = full.get("physics", {}).get("gravity", GRAVITY)
    system = SystemParams(
        payload_mass=mass_L,
        payload_inertia=np.diag(JL),
        payload_box=box,
        quad_mass=quad["mass"],
        quad_inertia=np.diag(Jq),
        thrust_min=quad["thrust_min"],
        thrust_max=quad["thrust_max"],
        attachments=attachments,
        cable_lengths=lengths,
        gravity=g,
    )
    _check_attachments_span(attachments)
    weight = system.total_mass * (g if g > 0 else GRAVITY)
    if n * system.thrust_max < LIFT_MARGIN * weight:
        raise ScenarioError(
            f"[quadrotor] thrust_max = {system.thrust_max}: {n} quadrotors give {n * system.thrust_max:.2f} N, "
            f"less than {LIFT_MARGIN:.1f} x the team's weight {weight:.2f} N"
        )

    def section(cls, key, extra=None):
        vals = dict(full.get(key, {}))
        if extra:
            vals = extra(vals)
        for k, v in list(vals.items()):
            if isinstance(v, list):
                vals[k] = tuple(v)
        return cls(**vals)

    def trigger_vals(vals):
        preset = vals.get("preset", "medium")
        base = dict(TRIGGER_PRESETS[preset])
        base.update(vals)
        base["preset"] = preset
        return base

    nmpc = section(NmpcParams, "nmpc")
    if nmpc.tension_min >= nmpc.tension_max:
        raise ScenarioError(f"[nmpc] tension_min = {nmpc.tension_min}: must be below tension_max = {nmpc.tension_max}")
    if nmpc.separation_min >= nmpc.separation_max:
        raise ScenarioError(
            f"[nmpc] separation_min = {nmpc.separation_min}: must be below separation_max = {nmpc.separation_max}"
        )
    if nmpc.horizon_min > nmpc.horizon:
        raise ScenarioError(f"[nmpc] horizon_min = {nmpc.horizon_min}: must not exceed horizon = {nmpc.horizon}")
    if nmpc.cable_lag_wn > 0.0 and nmpc.input_delay > 0.0:
        raise ScenarioError(f"[nmpc] cable_lag_wn = {nmpc.cable_lag_wn}: the lag model and input_delay = "
                            f"{nmpc.input_delay} exclude each other (set one of them to 0)")
    if nmpc.input_delay >= nmpc.horizon_min * nmpc.dt:
        raise ScenarioError(f"[nmpc] input_delay = {nmpc.input_delay}: must be shorter than the shortest plan, "
                            f"horizon_min x dt = {nmpc.horizon_min * nmpc.dt:g} s (a plan's delayed inputs "
                            "would all arrive after it ends)")
    _check_separation_reachable(nmpc, system)
    dist = section(DisturbanceParams, "disturbance")
    if dist.t_end < dist.t_start:
        raise ScenarioError(f"[disturbance] t_end = {dist.t_end}: must not be before t_start = {dist.t_start}")
    obstacles = tuple(Obstacle(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in o.items()})
                      for o in full.get("obstacles", []))
    reference = section(ReferenceParams, "reference")
    _check_start_clear(obstacles, reference)
    faults = _fault_sections(full, system, section)
    trigger = section(TriggerParams, "trigger", trigger_vals)
    if trigger.ancillary:
        check_ancillary_allowed(faults["comm"], "[trigger] ancillary = true")
    return Scenario(
        name=full.get("name", "custom"),
        description=full.get("description", ""),
        system=system,
        reference=reference,
        nmpc=nmpc,
        trigger=trigger,
        controller=section(ControllerParams, "controller"),
        obstacles=obstacles,
        simulation=section(SimulationParams, "simulation"),
        disturbance=dist,
        seed=full.get("seed", 0),
        raw=clean,
        **faults,
    )


def _check_attachments_span(attachments: np.ndarray) -> None:
    """The cables must be able to produce every payload wrench (the grasp matrix has rank 6)."""
    from drake_etnmpc.control.allocation import allocation_matrices

    try:
        allocation_matrices(attachments)
    except ValueError:
        raise ScenarioError(f"[cables] attachments = {attachments.tolist()}: the points lie on one line, so "
                            "the cables cannot produce every payload wrench (the allocation needs them spread "
                            "in a plane)") from None


def _check_separation_reachable(nmpc: "NmpcParams", system: SystemParams) -> None:
    """``[nmpc] separation_min/max`` within what cables of these lengths can reach at all.

    Quadrotors i and j are at most ``|a_i − a_j| + l_i + l_j`` and at least ``|a_i − a_j| −
    l_i − l_j`` apart, whatever the payload's pose; a bound outside that makes every plan
    infeasible.
    """
    r, lengths = system.attachments, system.cable_lengths
    i, j = np.triu_indices(len(lengths), 1)
    span = np.linalg.norm(r[i] - r[j], axis=1)
    widest = span + lengths[i] + lengths[j]
    k = int(np.argmin(widest))
    if nmpc.separation_min > widest[k]:
        raise ScenarioError(f"[nmpc] separation_min = {nmpc.separation_min}: quadrotors {i[k]} and {j[k]} can be "
                            f"at most {widest[k]:.3f} m apart on these cables and attachment points")
    nearest = np.maximum(span - lengths[i] - lengths[j], 0.0)
    k = int(np.argmax(nearest))
    if nmpc.separation_max < nearest[k]:
        raise ScenarioError(f"[nmpc] separation_max = {nmpc.separation_max}: quadrotors {i[k]} and {j[k]} are at "
                            f"least {nearest[k]:.3f} m apart on these cables and attachment points")


def _check_start_clear(obstacles, reference: "ReferenceParams") -> None:
    """The payload must not start inside an obstacle's keep-out (radius + margin): the NMPC's
    clearance constraint could not hold from the first stage on."""
    from drake_etnmpc.control.reference import make_reference

    if not obstacles:
        return
    p = make_reference(reference).evaluate(0.0).position
    for k, o in enumerate(obstacles):
        clearance = float(o.surface_distance(p))
        if clearance < o.margin:
            raise ScenarioError(f"[[obstacles]] {k + 1} ({o.kind} at {list(o.center)}, radius {o.radius}, margin "
                                f"{o.margin}): the payload starts {clearance + o.radius:.3f} m from its centre, "
                                "inside the keep-out")


def check_ancillary_allowed(comm: "CommParams", where: str) -> None:
    """Refuse the ancillary feedback (``[trigger] ancillary``) with an active ``[comm]``; ``where``
    names the setting in the message."""
    if comm.active:
        raise ScenarioError(f"{where}: not with [comm] (the channel carries plans; the feedback is "
                            "added at the NMPC's outputs, which the team does not receive)")


def _fault_sections(full: dict, system: SystemParams, section) -> dict:
    """The fault/uncertainty dataclasses of a merged tree, with the checks that need N or the team."""
    n = system.n_quads
    wind = section(WindParams, "wind")
    direction = np.asarray(wind.direction, dtype=float)
    norm = float(np.linalg.norm(direction))
    if norm == 0.0:
        raise ScenarioError(f"[wind] direction = {list(wind.direction)}: must not be the zero vector")
    wind = dataclasses.replace(wind, direction=tuple((direction / norm).tolist()))

    mc_vals = dict(full.get("mass_change", {}))
    if "mass_factor" in mc_vals and "inertia_factor" not in mc_vals:
        mc_vals["inertia_factor"] = mc_vals["mass_factor"]
    mass_change = MassChangeParams(**mc_vals)

    loss = section(ThrustLossParams, "thrust_loss")
    if loss.quad >= n:
        raise ScenarioError(f"[thrust_loss] quad = {loss.quad}: the team has quadrotors 0 to {n - 1}")
    if loss.t_end < loss.t_start:
        raise ScenarioError(f"[thrust_loss] t_end = {loss.t_end}: must not be before t_start = {loss.t_start}")

    solver_faults = section(SolverFaultParams, "solver_faults")
    if solver_faults.t_end < solver_faults.t_start:
        raise ScenarioError(f"[solver_faults] t_end = {solver_faults.t_end}: must not be before "
                            f"t_start = {solver_faults.t_start}")

    mm_vals = dict(full.get("mismatch", {}))
    offsets = mm_vals.get("attachment_offsets", [])
    if offsets and len(offsets) != n:
        raise ScenarioError(f"[mismatch] attachment_offsets: {len(offsets)} points for {n} attachment points")
    mm_vals["attachment_offsets"] = tuple(tuple(p) for p in offsets)
    mismatch = MismatchParams(**mm_vals)

    # The true payload (mismatch, then the mass change) must still be liftable at all.
    k = mismatch.payload_mass_factor * max(mass_change.mass_factor, 1.0)
    g = system.gravity if system.gravity > 0 else GRAVITY
    weight = (k * system.payload_mass + n * system.quad_mass) * g
    if n * system.thrust_max < weight:
        key = "[mass_change] mass_factor" if mass_change.mass_factor > 1.0 else "[mismatch] payload_mass_factor"
        val = mass_change.mass_factor if mass_change.mass_factor > 1.0 else mismatch.payload_mass_factor
        raise ScenarioError(f"{key} = {val}: a {k * system.payload_mass:.3f} kg payload is more than "
                            f"{n} quadrotors can lift ({n * system.thrust_max:.2f} N < {weight:.2f} N)")
    return dict(wind=wind, mass_change=mass_change, thrust_loss=loss, noise=section(NoiseParams, "noise"),
                comm=section(CommParams, "comm"), solver_faults=solver_faults, mismatch=mismatch)


def _check_triangle(where: str, J: np.ndarray) -> None:
    a, b, c = J
    if a + b < c or a + c < b or b + c < a:
        raise ScenarioError(f"{where} = {J.tolist()}: violates the triangle inequality of principal moments")


def builtin_scenarios() -> dict[str, str]:
    """Built-in scenario names mapped to their one-line descriptions."""
    out = {}
    for p in sorted(BUILTIN_DIR.glob("*.toml")):
        with open(p, "rb") as f:
            out[p.stem] = tomllib.load(f).get("description", "")
    return out


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a built-in scenario by name, or a TOML file by path.

    Args:
        name_or_path: a name listed by :func:`builtin_scenarios` (e.g.
            ``"paper-circle"``) or the path of a ``.toml`` file.

    Returns:
        The validated :class:`Scenario`.

    Raises:
        ScenarioError: unknown name, unreadable file, bad TOML or a bad value;
            the message names the file, the key and the value.
    """
    text_path = Path(name_or_path)
    builtin = BUILTIN_DIR / f"{name_or_path}.toml"
    if isinstance(name_or_path, str) and builtin.is_file() and not text_path.is_file():
        path = builtin
    elif text_path.is_file():
        path = text_path
    elif text_path.is_dir():
        raise ScenarioError(f"scenario {str(name_or_path)!r}: is a directory, not a .toml file")
    else:
        names = ", ".join(builtin_scenarios())
        raise ScenarioError(f"scenario {str(name_or_path)!r}: no such file or built-in (built-ins: {names})")
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise ScenarioError(f"scenario file {path}: cannot be read: {e.strerror}") from None
    try:
        text = raw.decode("utf-8-sig")  # a leading byte-order mark is not TOML, but harmless
    except UnicodeDecodeError as e:
        raise ScenarioError(f"scenario file {path}: not UTF-8 text (byte {e.start}: {raw[e.start:e.start + 1]!r}); "
                            "TOML files are UTF-8") from None
    try:
        tree = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"scenario file {path}: not valid TOML: {e}") from None
    try:
        scen = scenario_from_dict(tree, origin=str(path))
    except ScenarioError as e:
        raise ScenarioError(f"scenario file {path}: {e}") from None
    if "name" not in tree:
        scen = dataclasses.replace(scen, name=path.stem)
    return scen


