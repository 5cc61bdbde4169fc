"""The scenario's parameter dataclasses, one per TOML section (DESIGN.md sections 4 and 5).

Every field of a section dataclass is a TOML key, declared with :func:`param`: its type and
shape come from the annotation, its default (the ``paper-circle`` value), bounds or choices,
unit and meaning from the field, and only from there (``config/schema.py`` validates files
against them and renders ``docs/scenario-keys.md``). Every class is frozen. Why the defaults
are what they are: ``docs/tuning.md``. This module imports nothing else of the package:
everything else reads its parameters, and the names shared across the package (controllers,
solvers, trigger presets), from here.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

GRAVITY = 9.81
#: The controllers of ``build_diagram``/``simulate``/the CLI, and the NMPC ones among them.
CONTROLLERS = ("etnmpc", "periodic-nmpc", "geometric")
NMPC_CONTROLLERS = ("etnmpc", "periodic-nmpc")
#: The NMPC's solvers (``osqp``: the real-time SQP).
SOLVERS = ("snopt", "ipopt", "osqp")
#: Bounds a :func:`param` may carry (elementwise on lists).
BOUNDS = (">0", ">=0", "[0,1]", "(0,1]")
#: What the payload measurement delivers (``[noise] measurement``): the state, or the pose only.
MEASUREMENTS = ("full", "pose")
#: Cable length (m) of every cable when a file gives attachment points but no lengths.
DEFAULT_CABLE_LENGTH = 1.0


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message names the key and value."""


def param(default, bounds: str | None = None, *, doc: str, unit: str = "", choices: tuple = (),
          inf: bool = False, default_doc: str = ""):
    """A dataclass field that is a TOML key.

    Args:
        default: the ``paper-circle`` value (tuples for lists).
        bounds: one of :data:`BOUNDS`, or None.
        doc: the key's meaning, one line.
        unit: SI unit ("" for none).
        choices: the strings a ``str`` key may take.
        inf: ``inf`` is allowed (an open-ended time).
        default_doc: what the default means when it is not the value itself.
    """
    if bounds is not None and bounds not in BOUNDS:
        raise ValueError(f"param bounds {bounds!r}: must be one of {', '.join(BOUNDS)}")
    meta = {"doc": doc, "unit": unit, "bounds": bounds, "choices": tuple(choices), "inf": inf,
            "default_doc": default_doc}
    return dataclasses.field(default=default, metadata=meta)


def box_inertia(mass: float, box) -> np.ndarray:
    """Diagonal inertia (3,) of a solid box of side lengths ``box`` (m)."""
    a, b, c = (float(x) for x in box)
    return mass / 12.0 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])


def polygon_attachments(n: int, radius: float, z: float, phase: float = 0.0) -> np.ndarray:
    """``n`` attachment points on a horizontal circle of ``radius`` at height ``z``."""
    ang = phase + 2.0 * np.pi * np.arange(n) / n
    return np.stack([radius * np.cos(ang), radius * np.sin(ang), np.full(n, z)], axis=1)


# --------------------------------------------------------------------------- the team


@dataclass(frozen=True, eq=False)
class TopLevelKeys:
    """The keys outside any section."""

    name: str = param("custom", doc="the scenario's name", default_doc="the file's stem")
    description: str = param("", doc="one line for `drake-etnmpc scenarios`")
    seed: int = param(0, ">=0", doc="seed of the measurement noise, message loss and injected solver failures")


@dataclass(frozen=True, eq=False)
class PayloadSection:
    """``[payload]`` as written in the file (it builds :class:`SystemParams`)."""

    mass: float = param(0.232, ">0", unit="kg", doc="payload mass")
    box: tuple[float, float, float] = param((0.6096, 0.6096, 0.4572), ">0", unit="m",
                                            doc="side lengths of the payload box (drawing, default inertia)")
    inertia: tuple[float, float, float] | None = param(None, ">0", unit="kg m²",
                                                       doc="principal moments [Ixx, Iyy, Izz] (body frame)",
                                                       default_doc="a solid box of `box`")


@dataclass(frozen=True, eq=False)
class QuadrotorSection:
    """``[quadrotor]`` as written in the file, the same for every quadrotor."""

    mass: float = param(0.25, ">0", unit="kg", doc="quadrotor mass")
    inertia: tuple[float, float, float] = param((6.01e-4, 5.89e-4, 1.076e-3), ">0", unit="kg m²",
                                                doc="principal moments [Ixx, Iyy, Izz] (body frame)")
    thrust_min: float = param(0.48, ">=0", unit="N", doc="least collective thrust (below thrust_max)")
    thrust_max: float = param(4.24, ">0", unit="N", doc="largest collective thrust (the team lifts 1.2 x its weight)")


@dataclass(frozen=True, eq=False)
class CablesSection:
    """``[cables]`` as written in the file; the cable count N is the number of attachment points."""

    attachments: tuple[tuple[float, float, float], ...] = param(
        tuple((sx * 0.3048, sy * 0.3048, 0.2286) for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))), unit="m",
        doc="attachment points [[x, y, z], ...] in the payload frame, 3 to 16, not on one line",
        default_doc="the box's top corners, [±0.3048, ±0.3048, 0.2286]")
    lengths: tuple[float, ...] = param((DEFAULT_CABLE_LENGTH,) * 4, ">0", unit="m",
                                       doc="cable lengths, one per attachment point",
                                       default_doc=f"{DEFAULT_CABLE_LENGTH} m each")


@dataclass(frozen=True, eq=False)
class PhysicsSection:
    """``[physics]``."""

    gravity: float = param(GRAVITY, ">=0", unit="m/s²", doc="gravitational acceleration along -z")


@dataclass(frozen=True, eq=False)
class SystemParams:
    """Physical parameters of the team (DESIGN.md sections 2 and 4), built from ``[payload]``,
    ``[quadrotor]``, ``[cables]`` and ``[physics]``."""

    payload_mass: float
    payload_inertia: np.ndarray  # (3, 3) body frame, kg m^2
    payload_box: np.ndarray  # (3,) side lengths for drawing, m
    quad_mass: float
    quad_inertia: np.ndarray  # (3, 3), kg m^2
    thrust_min: float  # N
    thrust_max: float  # N
    attachments: np.ndarray  # (N, 3) payload frame, m
    cable_lengths: np.ndarray  # (N,), m
    gravity: float = GRAVITY

    @property
    def n_quads(self) -> int:
        return int(self.attachments.shape[0])

    @property
    def total_mass(self) -> float:
        return self.payload_mass + self.n_quads * self.quad_mass

    def hover_tensions(self) -> np.ndarray:
        """Tensions (N,) that hold the level payload still with vertical cables.

        The minimum-norm solution of ``Σ t_i e3 = mL g e3`` and
        ``Σ r_i × t_i e3 = 0``, which is the static solution whenever the
        attachment points are placed symmetrically about the CoM.
        """
        r = self.attachments
        A = np.vstack([np.ones(self.n_quads), r[:, 1], -r[:, 0]])
        b = np.array([self.payload_mass * self.gravity, 0.0, 0.0])
        return np.linalg.lstsq(A, b, rcond=None)[0]


# --------------------------------------------------------------------------- reference and control


@dataclass(frozen=True, eq=False)
class ReferenceParams:
    """``[reference]``: the payload's reference trajectory (``control/reference.py``)."""

    kind: str = param("circle", choices=("circle", "rectangle", "hover"),
                      doc="circle, the paper's rectangle with smoothed corners, or hover at the centre")
    radius: float = param(1.0, ">0", unit="m", doc="circle radius")
    period: float = param(15.0, ">0", unit="s", doc="time of one lap (circle, rectangle)")
    height: float = param(0.5, unit="m", doc="payload height")
    center: tuple[float, float] = param((0.0, 0.0), unit="m", doc="horizontal centre [x, y]")
    size: tuple[float, float] = param((2.0, 1.0), ">0", unit="m", doc="rectangle side lengths [a, b]")
    yaw: float = param(0.0, unit="rad", doc="constant yaw of the reference attitude")


@dataclass(frozen=True, eq=False)
class NmpcParams:
    """``[nmpc]``: the payload NMPC (DESIGN.md 3.1). The weights keep the payload loop slower than
    the cable loop; they, ``input_delay`` and ``horizon_min`` were chosen as docs/tuning.md says."""

    dt: float = param(0.1, ">0", unit="s", doc="step of the prediction (RK4)")
    horizon: int = param(20, ">0", doc="prediction steps N")
    horizon_min: int = param(9, ">0", doc="least horizon of the ET-NMPC's shrink rule; sets the least solve count")
    solver: str = param("snopt", choices=SOLVERS, doc="solver of the program (osqp: real-time SQP)")
    tension_min: float = param(0.1, ">=0", unit="N", doc="least cable tension of a plan (below tension_max)")
    tension_max: float = param(1.6, ">0", unit="N", doc="largest cable tension of a plan")
    separation_min: float = param(0.35, ">=0", unit="m", doc="least distance between two quadrotors of a plan")
    separation_max: float = param(1.6, ">0", unit="m", doc="largest distance between two quadrotors of a plan")
    q_position: float = param(200.0, ">=0", doc="weight on the position error")
    q_attitude: float = param(50.0, ">=0", doc="weight on the attitude error (θ/2)²")
    q_velocity: float = param(22.0, ">=0", doc="weight on the velocity error")
    q_angular_velocity: float = param(1.0, ">=0", doc="weight on the angular-velocity error")
    r_force: float = param(25.0, ">=0", doc="weight on the force F minus the reference's")
    r_moment: float = param(1000.0, ">=0", doc="weight on the moment M minus the reference's")
    r_lambda: float = param(0.05, ">=0", doc="weight on the null-space coefficients λ")
    r_force_rate: float = param(0.0, ">=0", doc="weight on the force's change from stage to stage (0: off)")
    r_moment_rate: float = param(0.0, ">=0", doc="weight on the moment's change from stage to stage (0: off)")
    r_lambda_rate: float = param(0.0, ">=0", doc="weight on λ's change from stage to stage (0: off)")
    input_delay: float = param(0.23, ">=0", unit="s",
                               doc="delay of the cable layer the NMPC compensates (0: none); tied to [controller]")
    cable_lag_wn: float = param(0.0, ">=0", unit="rad/s",
                                doc="natural frequency of the cable-lag model of the horizontal force (0: off; "
                                    "not with input_delay)")
    cable_lag_zeta: float = param(0.8, ">0", doc="damping ratio of the cable-lag model")
    cable_lag_tau: float = param(0.0, ">=0", unit="s",
                                 doc="time constant of the lag model's first-order stage (0: none)")
    terminal_scale: float = param(5.0, ">=0", doc="terminal weight QN = terminal_scale × Q")
    max_iterations: int = param(200, ">0", doc="iteration limit of SNOPT, IPOPT and a converged SQP")
    sqp_iterations: int = param(1, ">0", doc="QPs per real-time-iteration solve (osqp)")
    obstacle_margin: float = param(0.1, ">=0", unit="m",
                                   doc="least clearance the NMPC keeps from an obstacle: max(its margin, this)")
    robust: bool = param(False, doc="the robust variant: payload estimator, offset-free prediction, a trigger on "
                                    "the estimate, feedback between solves (docs/robust.md)")
    disturbance_threshold: float = param(
        0.05, ">=0", unit="N", doc="robust variant: a force estimate below this is not compensated, from twice it "
                                   "fully (the cable layer's transients; 0: always fully)")


#: The trigger condition sets, loose to tight: the paper's (α, β, σ) (paper §IV; tuning:
#: docs/tuning.md) and the robust variant's σ waiver (docs/robust.md, "The σ waiver"; unused by
#: the paper's scheme).
TRIGGER_PRESETS = {
    "loose": {"alpha": 0.005, "beta": 0.005, "sigma": 4, "sigma_waiver": 5.5},
    "medium": {"alpha": 0.002, "beta": 0.002, "sigma": 2, "sigma_waiver": 20.0},
    "tight": {"alpha": 0.0, "beta": 0.0012, "sigma": 1, "sigma_waiver": 20.0},
}


@dataclass(frozen=True, eq=False)
class TriggerParams:
    """``[trigger]``: the event trigger and horizon shrink (DESIGN.md 3.2), the ancillary feedback.

    The norms are the weighted tangent norm of ``nmpc/trigger.py`` with ``weights``. The presets,
    ``epsilon`` and the ancillary settings were chosen as docs/tuning.md says.
    """

    preset: str = param("medium", choices=tuple(TRIGGER_PRESETS),
                        doc="the (alpha, beta, sigma, sigma_waiver) set; keys given here override it")
    alpha: float = param(TRIGGER_PRESETS["medium"]["alpha"], ">=0", doc="relative threshold α (paper eq. 16)",
                         default_doc="the preset's")
    beta: float = param(TRIGGER_PRESETS["medium"]["beta"], ">=0", doc="absolute threshold β (paper eq. 16)",
                        default_doc="the preset's")
    sigma: int = param(TRIGGER_PRESETS["medium"]["sigma"], ">0", doc="least steps between solves σ",
                       default_doc="the preset's")
    epsilon: float = param(0.02, ">=0", doc="terminal-region radius ε of the horizon shrink (paper eq. 29)")
    weights: tuple[float, float, float, float] = param(
        (1.0, 0.5, 0.5, 0.1), ">=0", doc="norm weights of position, attitude, velocity, angular velocity")
    period: float = param(0.0, ">=0", unit="s", doc="check period h (0: [nmpc] dt)")
    ancillary: bool = param(False, doc="LQR feedback on the deviation from the plan between solves (not with [comm])")
    ancillary_q_scale: float = param(3.0, ">0", doc="the feedback's LQR weights: this × q_position, q_velocity")
    constrained_sqp_iterations: int = param(
        3, ">0", doc="QPs of an osqp solve whose look-ahead is not admissible (active clearance constraints)")
    kappa: float = param(3.0, ">=0", doc="robust variant: the threshold grows by kappa x the estimate's weighted "
                                         "standard deviation")
    sigma_waiver: float = param(TRIGGER_PRESETS["medium"]["sigma_waiver"], ">=0",
                                doc="robust variant: a deviation beyond sigma_waiver x the threshold fires before "
                                    "sigma steps (0: never)", default_doc="the preset's")
    keep_lookahead: bool = param(True, doc="robust variant: every solve with the full horizon, and a forced solve "
                                 "when fewer than [nmpc] horizon_min stages of the plan are left ahead")
    resend_substeps: int = param(10, ">0", doc="robust variant under [comm]: the NMPC looks for a lost message this "
                                 "many times per period h and sends it again at once (1: at the next check)")
    repeat_plans: bool = param(True, doc="robust variant under a lossy [comm] with a delay longer than one resend "
                               "step (h / resend_substeps, resend_substeps > 1): each new plan goes again one "
                               "step after its solve, before its loss can be known")
    feedback_shrink: bool = param(True, doc="robust variant: the feedback between solves acts on each position and "
                                  "velocity deviation shrunk by e²/(e² + σ²), σ the estimate's std")
    robust_q_scale: float = param(2.0, ">0", doc="robust variant (with or without --ancillary): the feedback "
                                  "between solves' LQR weights, this × q_position, q_velocity (ancillary_q_scale: "
                                  "the paper's scheme with --ancillary)")

    def with_preset(self, preset: str) -> "TriggerParams":
        if preset not in TRIGGER_PRESETS:
            raise ScenarioError(f"[trigger] preset = {preset!r}: must be one of {sorted(TRIGGER_PRESETS)}")
        return dataclasses.replace(self, preset=preset, **TRIGGER_PRESETS[preset])


@dataclass(frozen=True, eq=False)
class ControllerParams:
    """``[controller]``: gains of the quadrotor cable controllers and the geometric payload
    controller; attitude, cable and payload loops each slower than the one below (docs/tuning.md)."""

    rate_hz: float = param(256.0, ">0", unit="Hz", doc="rate of the quadrotor cable controllers")
    k_xi: float = param(36.0, ">0", unit="1/s²", doc="cable-direction gain (per unit mass × length)")
    k_omega: float = param(10.2, ">0", unit="1/s", doc="cable angular-velocity gain (per unit mass × length)")
    k_R: tuple[float, float, float] = param((0.54, 0.54, 0.25), ">0", unit="N m/rad",
                                            doc="attitude gains (roll, pitch, yaw)")
    k_Omega: tuple[float, float, float] = param((0.032, 0.032, 0.03), ">0", unit="N m s/rad",
                                                doc="body-rate gains (roll, pitch, yaw)")
    kp: float = param(6.0, ">0", unit="1/s²", doc="geometric payload controller: position gain per unit mass")
    kd: float = param(4.0, ">0", unit="1/s", doc="geometric payload controller: velocity gain per unit mass")
    ki: float = param(0.0, ">=0", unit="1/s³", doc="geometric payload controller: integral gain (0: none)")
    kr: float = param(6.0, ">0", unit="1/s²", doc="geometric payload controller: attitude gain per unit inertia")
    kw: float = param(3.0, ">0", unit="1/s", doc="geometric payload controller: angular-velocity gain")


@dataclass(frozen=True, eq=False)
class Obstacle:
    """One ``[[obstacles]]`` table."""

    kind: str = param("cylinder", choices=("sphere", "cylinder"), doc="a sphere, or a vertical infinite cylinder")
    center: tuple[float, float, float] = param((0.0, 0.0, 0.0), unit="m", doc="centre (cylinder: a point of its axis)")
    radius: float = param(0.2, ">0", unit="m", doc="radius")
    margin: float = param(0.1, ">=0", unit="m", doc="keep-out beyond the radius, for the payload and the quadrotors")

    def surface_distance(self, points) -> np.ndarray:
        """Distance (m) of points (..., 3) from the obstacle's surface, negative inside:
        from the axis (horizontal distance) for the vertical cylinder, from the centre for
        the sphere, less the radius."""
        d = np.asarray(points, dtype=float) - np.asarray(self.center, dtype=float)
        return np.linalg.norm(d[..., :2] if self.kind == "cylinder" else d, axis=-1) - self.radius


@dataclass(frozen=True, eq=False)
class SimulationParams:
    """``[simulation]`` (``simulation.make_simulator``)."""

    duration: float = param(15.0, ">0", unit="s", doc="simulated time")
    accuracy: float = param(0.0, ">=0", doc="0: fixed-step RK2 at the controllers' period; > 0: error-controlled "
                                            "RK3 at this accuracy, steps no longer than that period")


@dataclass(frozen=True, eq=False)
class DisturbanceParams:
    """``[disturbance]``: a constant wrench on the payload over ``[t_start, t_end)``."""

    force: tuple[float, float, float] = param((0.0, 0.0, 0.0), unit="N", doc="force on the payload (world frame)")
    moment: tuple[float, float, float] = param((0.0, 0.0, 0.0), unit="N m", doc="moment on the payload (body frame)")
    t_start: float = param(0.0, ">=0", unit="s", doc="start")
    t_end: float = param(math.inf, ">=0", unit="s", inf=True, doc="end (inf: never; not before t_start)")

    @property
    def active(self) -> bool:
        return bool(np.any(np.asarray(self.force)) or np.any(np.asarray(self.moment)))


# ----------------------------------------------------------------- faults
# Each section's defaults mean "no fault"; ``active`` says whether it changes anything.


@dataclass(frozen=True, eq=False)
class WindParams:
    """``[wind]``: a gust on the payload, world force ``amplitude · s(t) · direction`` (N).

    ``s(t)`` is ``½ (1 − cos(2π (t − t_start)/duration))`` (``shape = "1-cos"``,
    the discrete gust of the airworthiness standards: smooth, peak ``amplitude``
    at mid-gust) or 1 (``"step"``) for ``t_start ≤ t < t_start + duration``, 0
    otherwise. ``direction`` is normalised when loaded.
    """

    amplitude: float = param(0.0, ">=0", unit="N", doc="peak gust force")
    direction: tuple[float, float, float] = param((1.0, 0.0, 0.0), doc="gust direction (world frame, not zero)")
    t_start: float = param(0.0, ">=0", unit="s", doc="start of the gust")
    duration: float = param(1.0, ">0", unit="s", doc="length of the gust")
    shape: str = param("1-cos", choices=("1-cos", "step"), doc="profile s(t) of the gust")

    @property
    def active(self) -> bool:
        return self.amplitude > 0.0

    @property
    def t_end(self) -> float:
        return self.t_start + self.duration

    def force(self, t: float) -> np.ndarray:
        """The gust force (3,) at time ``t`` (s)."""
        s = self.profile(t)
        return (self.amplitude * s) * np.asarray(self.direction, dtype=float)

    def profile(self, t):
        """``s(t)`` in [0, 1] (scalar or array ``t``)."""
        t = np.asarray(t, dtype=float)
        inside = (t >= self.t_start) & (t < self.t_end)
        if self.shape == "step":
            s = np.where(inside, 1.0, 0.0)
        else:
            s = np.where(inside, 0.5 * (1.0 - np.cos(2.0 * np.pi * (t - self.t_start) / self.duration)), 0.0)
        return float(s) if s.ndim == 0 else s


@dataclass(frozen=True, eq=False)
class MassChangeParams:
    """``[mass_change]``: the plant's payload mass and inertia change at ``time`` by these factors.

    The controllers are not told. The added mass moves with the payload
    (velocities are continuous, no impulse), e.g. a load taken on or shed at
    the payload's own speed.
    """

    time: float = param(0.0, ">=0", unit="s", doc="time of the change")
    mass_factor: float = param(1.0, ">0", doc="factor on the payload mass")
    inertia_factor: float = param(1.0, ">0", doc="factor on the payload inertia", default_doc="= mass_factor")

    @property
    def active(self) -> bool:
        return self.mass_factor != 1.0 or self.inertia_factor != 1.0


@dataclass(frozen=True, eq=False)
class ThrustLossParams:
    """``[thrust_loss]``: quadrotor ``quad``'s thrust limit drops to ``fraction · thrust_max`` for
    ``t_start ≤ t < t_end``."""

    quad: int = param(0, ">=0", doc="index of the quadrotor (below N)")
    fraction: float = param(1.0, "(0,1]", doc="its thrust limit as a fraction of thrust_max")
    t_start: float = param(0.0, ">=0", unit="s", doc="start of the loss")
    t_end: float = param(math.inf, ">=0", unit="s", inf=True, doc="end of the loss (inf: never; not before t_start)")

    @property
    def active(self) -> bool:
        return self.fraction < 1.0


@dataclass(frozen=True, eq=False)
class NoiseParams:
    """``[noise]``: Gaussian noise on the payload state fed to the payload controller (seeded by ``seed``),
    and on the cable tensions the robust variant's external estimator reads (``tension_std``).

    Position, velocity and angular velocity: additive, standard deviations per
    axis; attitude: a random body-frame rotation vector with ``attitude_std``
    (rad) per axis. A new sample every ``1/rate_hz`` s (0: the quadrotor
    controllers' rate), held in between. The allocator and the cable
    controllers keep the true states (their measurements are local).
    """

    position_std: float = param(0.0, ">=0", unit="m", doc="standard deviation of the position, per axis")
    attitude_std: float = param(0.0, ">=0", unit="rad", doc="standard deviation of the attitude, per body axis")
    velocity_std: float = param(0.0, ">=0", unit="m/s", doc="standard deviation of the velocity, per axis")
    angular_velocity_std: float = param(0.0, ">=0", unit="rad/s",
                                        doc="standard deviation of the angular velocity, per axis")
    rate_hz: float = param(0.0, ">=0", unit="Hz", doc="sample rate of the noise (0: [controller] rate_hz)")
    measurement: str = param("full", choices=MEASUREMENTS,
                             doc="full: the noisy state; pose: p and q only, v and Ω by a filtered finite difference")
    velocity_cutoff_hz: float = param(10.0, ">0", unit="Hz",
                                      doc="pose measurement: cutoff of the finite-difference velocity filter")
    tension_std: float = param(0.0, ">=0", unit="N", doc="robust variant: standard deviation of each cable's "
                               "measured tension (the external estimator's load cells), sampled at rate_hz")

    @property
    def active(self) -> bool:
        """Whether the payload's measurement is noisy (``tension_std`` is the tension sensors')."""
        return self.measurement == "pose" or any(v > 0.0 for v in (
            self.position_std, self.attitude_std, self.velocity_std, self.angular_velocity_std))

    @property
    def std(self) -> np.ndarray:
        """The standard deviations (12,) of ``[p, θ, v, Ω]``, per axis."""
        return np.repeat([self.position_std, self.attitude_std, self.velocity_std, self.angular_velocity_std], 3)


@dataclass(frozen=True, eq=False)
class CommParams:
    """``[comm]``: plan messages from the NMPC to the team: each lost with ``loss_probability``,
    the rest arrive ``delay`` s late; the team applies the last plan it received."""

    loss_probability: float = param(0.0, "[0,1]", doc="probability that a plan message is lost")
    delay: float = param(0.0, ">=0", unit="s", doc="delay of the plan messages")

    @property
    def active(self) -> bool:
        return self.loss_probability > 0.0 or self.delay > 0.0


@dataclass(frozen=True, eq=False)
class SolverFaultParams:
    """``[solver_faults]``: injected NMPC solve failures: each solve in ``[t_start, t_end)`` fails
    with ``failure_probability``; with ``time_limit > 0`` a solve slower than that (s, wall
    clock, so the outcome depends on the machine) is rejected too."""

    failure_probability: float = param(0.0, "[0,1]", doc="probability that a solve fails")
    t_start: float = param(0.0, ">=0", unit="s", doc="start of the faults")
    t_end: float = param(math.inf, ">=0", unit="s", inf=True, doc="end of the faults (inf: never; not before t_start)")
    time_limit: float = param(0.0, ">=0", unit="s", doc="wall-clock limit of a solve (0: none)")

    @property
    def active(self) -> bool:
        return self.failure_probability > 0.0 or self.time_limit > 0.0


@dataclass(frozen=True, eq=False)
class MismatchParams:
    """``[mismatch]``: the plant's true payload against the controllers' model.

    ``payload_mass_factor`` scales the true payload mass and inertia;
    ``attachment_offsets`` (N points, m, payload frame) move the true
    attachment points. Empty offsets: none.
    """

    payload_mass_factor: float = param(1.0, ">0", doc="factor on the true payload mass and inertia")
    attachment_offsets: tuple[tuple[float, float, float], ...] = param(
        (), unit="m", doc="offsets of the true attachment points (payload frame), one per point (empty: none)")

    @property
    def active(self) -> bool:
        return self.payload_mass_factor != 1.0 or bool(np.any(np.asarray(self.attachment_offsets, dtype=float)))


@dataclass(frozen=True, eq=False)
class EstimatorParams:
    """``[estimator]``: the payload estimator of the robust variant (``nmpc/estimator.py``).

    An EKF on the payload rigid body with a random-walk force and moment disturbance, fed the
    wrench the NMPC expects the payload to receive (under ``[comm]``: the team's received command
    through the ``input_lag_*`` cable-lag model). The noise densities are of continuous white noise (√ of the power
    spectral density); the measurement noise is the ``[noise]`` section's, at least
    ``measurement_std_floor``. Tuning: docs/robust.md.
    """

    acceleration_noise: float = param(0.1, ">0", unit="m/s²/√Hz",
                                      doc="unmodelled acceleration (what the cable layer does not deliver exactly)")
    angular_acceleration_noise: float = param(0.3, ">0", unit="rad/s²/√Hz", doc="unmodelled angular acceleration")
    force_rate_noise: tuple[float, float, float] = param((0.02, 0.02, 0.02), ">0", unit="N/s/√Hz",
                                                         doc="random walk of the force disturbance, per world axis")
    moment_rate_noise: float = param(0.002, ">0", unit="N m/s/√Hz", doc="random walk of the moment disturbance")
    initial_force_std: float = param(0.04, ">0", unit="N", doc="initial standard deviation of the force disturbance")
    initial_moment_std: float = param(0.005, ">0", unit="N m",
                                      doc="initial standard deviation of the moment disturbance")
    initial_rate_std: tuple[float, float] = param((0.5, 0.5), ">0", unit="m/s, rad/s",
                                                  doc="pose measurement: initial std of the unmeasured v, Ω")
    input_lag_wn: float = param(9.8, ">=0", unit="rad/s", doc="under [comm]: natural frequency of the cable-lag "
                                "model the team's received horizontal force goes through (0: none)")
    input_lag_zeta: float = param(0.785, ">0", doc="under [comm]: damping ratio of the input's cable-lag model")
    input_lag_tau: float = param(0.067, ">=0", unit="s",
                                 doc="under [comm]: first-order stage of the input's cable-lag model")
    measurement_std_floor: tuple[float, float, float, float] = param(
        (1e-5, 1e-5, 1e-4, 1e-4), ">0", unit="m, rad, m/s, rad/s",
        doc="least measurement standard deviation of p, θ, v, Ω (noise-free runs)")


#: Scenario attribute -> TOML section of the fault/uncertainty sections.
FAULT_SECTIONS = ("wind", "mass_change", "thrust_loss", "noise", "comm", "solver_faults", "mismatch")
