"""Scenario files: loading, the checks across keys, the built-in scenarios.

A scenario is a TOML file (DESIGN.md section 5); every key is optional and defaults to the
``paper-circle`` value. The keys are the fields of ``config/params.py`` (their table:
``docs/scenario-keys.md``) and ``config/schema.py`` checks each value on its own. The checks
here need several keys; each raises :class:`ScenarioError` naming a key and its value:

* the team: 3 to 16 attachment points, one cable length per point (a file with attachment
  points but no lengths gets 1 m cables), principal moments that satisfy the triangle
  inequality, ``thrust_min < thrust_max``, N ``thrust_max`` at least 1.2 x the team's weight,
  attachment points not on one line (the grasp matrix must have rank 6);
* ``[nmpc]``: tension and separation bounds ordered, the separation bounds reachable on these
  cables, ``horizon_min <= horizon``, the lag model or the input delay (not both), the input
  delay shorter than the shortest plan;
* time windows that do not end before they start, a nonzero ``[wind] direction``, a
  ``[thrust_loss] quad`` of the team, one ``[mismatch]`` offset per attachment point, a true
  payload (mismatch, mass change) the team can still lift;
* the payload starts outside every obstacle's keep-out; no ancillary feedback with ``[comm]``; no
  velocity noise on a pose-only measurement.

The two geometric checks: the payload's start is the reference's own
(:mod:`drake_etnmpc.control.reference`, numpy only, which imports just ``config.params`` and
``core``: no cycle); the grasp matrix's rank is computed here by the rule of
``control.allocation.allocation_matrices`` (that module loads pydrake, which ``import
drake_etnmpc`` does not), and ``tests/unit/test_schema.py`` holds the two to the same answer.
"""
from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np

from drake_etnmpc.config.params import (
    DEFAULT_CABLE_LENGTH, GRAVITY, TRIGGER_PRESETS, CablesSection, CommParams, ControllerParams, DisturbanceParams,
    EstimatorParams, MassChangeParams, MismatchParams, NmpcParams, NoiseParams, Obstacle, PayloadSection, PhysicsSection,
    QuadrotorSection, ReferenceParams, ScenarioError, SimulationParams, SolverFaultParams, SystemParams,
    ThrustLossParams, TopLevelKeys, TriggerParams, WindParams, box_inertia,
)
from drake_etnmpc.config.scenario import Scenario
from drake_etnmpc.config.schema import validate_tree
from drake_etnmpc.control.reference import make_reference
from drake_etnmpc.core.rotations import hat

__all__ = ["load_scenario", "scenario_from_dict", "builtin_scenarios", "check_ancillary_allowed",
           "grasp_matrix_rank"]

BUILTIN_DIR = Path(__file__).parent / "scenarios"
N_MIN, N_MAX = 3, 16
LIFT_MARGIN = 1.2


def _tuples(v):
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def _section(cls, clean: dict, key: str, **given):
    """``cls`` from the cleaned tree's section ``key`` (lists as tuples), ``given`` overriding."""
    vals = {k: _tuples(v) for k, v in clean.get(key, {}).items()}
    return cls(**{**vals, **given})


def scenario_from_dict(tree: dict, origin: str = "<dict>") -> Scenario:
    """Validate a TOML-shaped dict (missing keys take paper-circle values)."""
    clean = validate_tree(tree, origin)
    system = _system(clean)

    nmpc = _section(NmpcParams, clean, "nmpc")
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
    dist = _section(DisturbanceParams, clean, "disturbance")
    if dist.t_end < dist.t_start:
        raise ScenarioError(f"[disturbance] t_end = {dist.t_end}: must not be before t_start = {dist.t_start}")
    obstacles = tuple(Obstacle(**{k: _tuples(v) for k, v in o.items()}) for o in clean.get("obstacles", []))
    reference = _section(ReferenceParams, clean, "reference")
    _check_start_clear(obstacles, reference)
    faults = _fault_sections(clean, system)
    given = clean.get("trigger", {})
    preset = given.get("preset", TriggerParams.preset)
    trigger = _section(TriggerParams, clean, "trigger",
                       **{k: v for k, v in TRIGGER_PRESETS[preset].items() if k not in given})
    if trigger.ancillary:
        check_ancillary_allowed(faults["comm"], "[trigger] ancillary = true")
    check_delay_modelled(nmpc, faults["comm"], "[nmpc] robust = true")
    top = TopLevelKeys(**{f.name: clean[f.name] for f in dataclasses.fields(TopLevelKeys) if f.name in clean})
    return Scenario(
        name=top.name,
        description=top.description,
        system=system,
        reference=reference,
        nmpc=nmpc,
        trigger=trigger,
        estimator=_section(EstimatorParams, clean, "estimator"),
        controller=_section(ControllerParams, clean, "controller"),
        obstacles=obstacles,
        simulation=_section(SimulationParams, clean, "simulation"),
        disturbance=dist,
        seed=top.seed,
        raw=clean,
        **faults,
    )


def _system(clean: dict) -> SystemParams:
    """``SystemParams`` from ``[payload]``, ``[quadrotor]``, ``[cables]`` and ``[physics]``."""
    pay = _section(PayloadSection, clean, "payload")
    quad = _section(QuadrotorSection, clean, "quadrotor")
    cab = clean.get("cables", {})
    cables = _section(CablesSection, clean, "cables")

    attachments = np.asarray(cables.attachments, dtype=float).reshape(-1, 3)
    n = attachments.shape[0]
    if not (N_MIN <= n <= N_MAX):
        raise ScenarioError(f"[cables] attachments: {n} points, the team needs {N_MIN} to {N_MAX} quadrotors")
    if "lengths" in cab:
        lengths = np.asarray(cab["lengths"], dtype=float)
        if lengths.shape[0] != n:
            raise ScenarioError(
                f"[cables] lengths = {cab['lengths']}: {lengths.shape[0]} lengths for {n} attachment points"
            )
    elif "attachments" in cab:
        lengths = np.full(n, DEFAULT_CABLE_LENGTH)
    else:
        lengths = np.asarray(cables.lengths, dtype=float)
    if lengths.shape[0] != n:
        raise ScenarioError(f"[cables] lengths = {lengths.tolist()}: {lengths.shape[0]} lengths for {n} "
                            "attachment points")

    box = np.asarray(pay.box, dtype=float)
    JL = np.asarray(pay.inertia, dtype=float) if pay.inertia is not None else box_inertia(pay.mass, box)
    _check_triangle("[payload] inertia", JL)
    Jq = np.asarray(quad.inertia, dtype=float)
    _check_triangle("[quadrotor] inertia", Jq)
    if quad.thrust_min >= quad.thrust_max:
        raise ScenarioError(f"[quadrotor] thrust_min = {quad.thrust_min}: must be below thrust_max = {quad.thrust_max}")
    g = _section(PhysicsSection, clean, "physics").gravity
    system = SystemParams(
        payload_mass=pay.mass,
        payload_inertia=np.diag(JL),
        payload_box=box,
        quad_mass=quad.mass,
        quad_inertia=np.diag(Jq),
        thrust_min=quad.thrust_min,
        thrust_max=quad.thrust_max,
        attachments=attachments,
        cable_lengths=lengths,
        gravity=g,
    )
    if grasp_matrix_rank(attachments) < 6:
        raise ScenarioError(f"[cables] attachments = {attachments.tolist()}: the points lie on one line, so "
                            "the cables cannot produce every payload wrench (the allocation needs them spread "
                            "in a plane)")
    weight = system.total_mass * (g if g > 0 else GRAVITY)
    if n * system.thrust_max < LIFT_MARGIN * weight:
        raise ScenarioError(
            f"[quadrotor] thrust_max = {system.thrust_max}: {n} quadrotors give {n * system.thrust_max:.2f} N, "
            f"less than {LIFT_MARGIN:.1f} x the team's weight {weight:.2f} N"
        )
    return system


def grasp_matrix_rank(attachments: np.ndarray) -> int:
    """Rank of the grasp matrix ``P = [I … I; hat(r_1) … hat(r_N)]`` (6 x 3N) of the attachment
    points (N, 3), by the allocator's rule: singular values above 1e-9 times the largest. Below 6
    (the points on one line) some payload wrench has no cable forces."""
    r = np.asarray(attachments, dtype=float)
    P = np.vstack([np.tile(np.eye(3), len(r)), np.concatenate(list(hat(r)), axis=1)])
    s = np.linalg.svd(P, compute_uv=False)
    return int(np.sum(s > 1e-9 * s[0]))


def _check_separation_reachable(nmpc: NmpcParams, system: SystemParams) -> None:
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


def _check_start_clear(obstacles, reference: ReferenceParams) -> None:
    """The payload must not start inside an obstacle's keep-out (radius + margin): the NMPC's
    clearance constraint could not hold from the first stage on."""
    if not obstacles:
        return
    p = make_reference(reference).evaluate(0.0).position
    for k, o in enumerate(obstacles):
        clearance = float(o.surface_distance(p))
        if clearance < o.margin:
            raise ScenarioError(f"[[obstacles]] {k + 1} ({o.kind} at {list(o.center)}, radius {o.radius}, margin "
                                f"{o.margin}): the payload starts {clearance + o.radius:.3f} m from its centre, "
                                "inside the keep-out")


def check_delay_modelled(nmpc: NmpcParams, comm: CommParams, where: str) -> None:
    """Refuse what the robust variant cannot model under a ``[comm] delay`` (its plans then reach
    the team that late, docs/robust.md): a cable-lag model (propagated from the plan as sent), and
    ``input_delay + delay`` not shorter than the shortest plan; ``where`` names the setting."""
    if not (nmpc.robust and comm.delay > 0.0):
        return
    if nmpc.cable_lag_wn > 0.0:
        raise ScenarioError(f"{where}: [nmpc] cable_lag_wn = {nmpc.cable_lag_wn} is not modelled with [comm] delay "
                            f"= {comm.delay} in the robust variant (use input_delay)")
    if nmpc.input_delay + comm.delay >= nmpc.horizon_min * nmpc.dt:
        raise ScenarioError(f"{where}: [comm] delay = {comm.delay} with [nmpc] input_delay = {nmpc.input_delay}: "
                            f"must be shorter than the shortest plan, horizon_min x dt = "
                            f"{nmpc.horizon_min * nmpc.dt:g} s (no input of a plan would reach the payload)")


def check_ancillary_allowed(comm: CommParams, where: str) -> None:
    """Refuse the ancillary feedback (``[trigger] ancillary``) with an active ``[comm]``; ``where``
    names the setting in the message."""
    if comm.active:
        raise ScenarioError(f"{where}: not with [comm] (the channel carries plans; the feedback is "
                            "added at the NMPC's outputs, which the team does not receive)")


def _fault_sections(clean: dict, system: SystemParams) -> dict:
    """The fault/uncertainty dataclasses of a cleaned tree, with the checks that need N or the team."""
    n = system.n_quads
    wind = _section(WindParams, clean, "wind")
    direction = np.asarray(wind.direction, dtype=float)
    norm = float(np.linalg.norm(direction))
    if norm == 0.0:
        raise ScenarioError(f"[wind] direction = {list(wind.direction)}: must not be the zero vector")
    wind = dataclasses.replace(wind, direction=tuple((direction / norm).tolist()))

    mc = clean.get("mass_change", {})
    same_shape = {"inertia_factor": mc["mass_factor"]} if "mass_factor" in mc and "inertia_factor" not in mc else {}
    mass_change = _section(MassChangeParams, clean, "mass_change", **same_shape)

    loss = _section(ThrustLossParams, clean, "thrust_loss")
    if loss.quad >= n:
        raise ScenarioError(f"[thrust_loss] quad = {loss.quad}: the team has quadrotors 0 to {n - 1}")
    if loss.t_end < loss.t_start:
        raise ScenarioError(f"[thrust_loss] t_end = {loss.t_end}: must not be before t_start = {loss.t_start}")

    solver_faults = _section(SolverFaultParams, clean, "solver_faults")
    if solver_faults.t_end < solver_faults.t_start:
        raise ScenarioError(f"[solver_faults] t_end = {solver_faults.t_end}: must not be before "
                            f"t_start = {solver_faults.t_start}")

    mismatch = _section(MismatchParams, clean, "mismatch")
    offsets = mismatch.attachment_offsets
    if offsets and len(offsets) != n:
        raise ScenarioError(f"[mismatch] attachment_offsets: {len(offsets)} points for {n} attachment points")

    # The true payload (mismatch, then the mass change) must still be liftable at all.
    k = mismatch.payload_mass_factor * max(mass_change.mass_factor, 1.0)
    g = system.gravity if system.gravity > 0 else GRAVITY
    weight = (k * system.payload_mass + n * system.quad_mass) * g
    if n * system.thrust_max < weight:
        key = "[mass_change] mass_factor" if mass_change.mass_factor > 1.0 else "[mismatch] payload_mass_factor"
        val = mass_change.mass_factor if mass_change.mass_factor > 1.0 else mismatch.payload_mass_factor
        raise ScenarioError(f"{key} = {val}: a {k * system.payload_mass:.3f} kg payload is more than "
                            f"{n} quadrotors can lift ({n * system.thrust_max:.2f} N < {weight:.2f} N)")
    noise = _section(NoiseParams, clean, "noise")
    if noise.measurement == "pose":
        for key in ("velocity_std", "angular_velocity_std"):
            if getattr(noise, key) > 0.0:
                raise ScenarioError(f"[noise] {key} = {getattr(noise, key)}: not with measurement = \"pose\" "
                                    "(only p and q are measured; v and Ω are derived from them)")
    return dict(wind=wind, mass_change=mass_change, thrust_loss=loss, noise=noise,
                comm=_section(CommParams, clean, "comm"), solver_faults=solver_faults, mismatch=mismatch)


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
