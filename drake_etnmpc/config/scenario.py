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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "ScenarioError",
    "SystemParams",
    "ReferenceParams",
    "NmpcParams",
    "TriggerParams",
    "ControllerParams",
    "Obstacle",
    "SimulationParams",
    "DisturbanceParams",
    "WindParams",
    "MassChangeParams",
    "ThrustLossParams",
    "NoiseParams",
    "CommParams",
    "check_ancillary_allowed",
    "SolverFaultParams",
    "MismatchParams",
    "FAULT_SECTIONS",
    "Scenario",
    "load_scenario",
    "scenario_from_dict",
    "builtin_scenarios",
    "box_inertia",
    "polygon_attachments",
    "TRIGGER_PRESETS",
]

GRAVITY = 9.81
BUILTIN_DIR = Path(__file__).parent / "scenarios"
N_MIN, N_MAX = 3, 16
LIFT_MARGIN = 1.2


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message names the key and value."""


def box_inertia(mass: float, box) -> np.ndarray:
    """Diagonal inertia (3,) of a solid box of side lengths ``box`` (m)."""
    a, b, c = (float(x) for x in box)
    return mass / 12.0 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])


def polygon_attachments(n: int, radius: float, z: float, phase: float = 0.0) -> np.ndarray:
    """``n`` attachment points on a horizontal circle of ``radius`` at height ``z``."""
    ang = phase + 2.0 * np.pi * np.arange(n) / n
    return np.stack([radius * np.cos(ang), radius * np.sin(ang), np.full(n, z)], axis=1)


# --------------------------------------------------------------------------- params


@dataclass(frozen=True, eq=False)
class SystemParams:
    """Physical parameters of the team (DESIGN.md sections 2 and 4)."""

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


@dataclass(frozen=True, eq=False)
class ReferenceParams:
    kind: str = "circle"
    radius: float = 1.0
    period: float = 15.0
    height: float = 0.5
    center: tuple = (0.0, 0.0)
    size: tuple = (2.0, 1.0)
    yaw: float = 0.0


@dataclass(frozen=True, eq=False)
class NmpcParams:
    dt: float = 0.1
    horizon: int = 20
    # Smallest horizon of the ET-NMPC's shrink rule. It sets the least solve count: with the
    # input delay below, a plan of N stages is used up after floor((N dt - input_delay) / h)
    # steps, 6 steps (0.6 s) for N = 9, i.e. 25 forced solves in 15 s at the least.
    horizon_min: int = 9
    solver: str = "snopt"
    tension_min: float = 0.1
    tension_max: float = 1.6
    separation_min: float = 0.35
    separation_max: float = 1.6
    # Weights. The payload loop must stay below the cable-direction loop of the quadrotors
    # (ω_n = 6 rad/s, group delay ≈ k_omega / k_xi = 0.28 s): per unit payload mass the
    # translational part acts like an LQR with kp = sqrt(q_position / (r_force mL²)) ≈ 12 s⁻²
    # and kd ≈ sqrt(2 kp + q_velocity / (r_force mL²)) ≈ 6 s⁻¹ (ω_n ≈ 3.5 rad/s). The old
    # r_force = 0.05 (ω_n ≈ 16 rad/s, 1.6 N asked sideways from rest) diverged on the cable
    # plant; r_force = 25 / q_velocity 22 gave
    # 0.28 mm RMS (after 2 s, periodic, 15 s circle) with the input delay compensated;
    # r_force = 10 (q_velocity 10) already saturated thrust on 1 % of the samples. Attitude:
    # q_attitude weighs (θ/2)², so kp = sqrt(q_attitude / 4 / (r_moment J²)) ≈ 10 s⁻² for
    # r_moment = 1000 (ω_n ≈ 3.2 rad/s; the old 5 gave ω_n ≈ 12 rad/s).
    q_position: float = 200.0
    q_attitude: float = 50.0
    q_velocity: float = 22.0
    q_angular_velocity: float = 1.0
    r_force: float = 25.0
    r_moment: float = 1000.0
    r_lambda: float = 0.05
    # Input-rate weights on |U_k - U_(k-1)|^2 (U_(-1): the input applied before the solve);
    # see nmpc.py, "Input rate". Off: with the input delay compensated they only slowed the
    # convergence (periodic RMSE 0.6 -> 0.8 / 1.5 mm at r_force_rate 20 / 100). The built-in
    # obstacle scenario sets r_lambda_rate = 3000: next to an obstacle the real-time
    # iterations made λ jump from stage to stage and the cables chattered (obstacle.toml).
    r_force_rate: float = 0.0
    r_moment_rate: float = 0.0
    r_lambda_rate: float = 0.0
    # Input delay (s) of the cable/quadrotor layer that the NMPC and ET-NMPC compensate
    # (nmpc.py, "Input delay"); 0 = none. The linearised cable loop predicts k_omega/k_xi =
    # 0.28 s; in closed loop on the circle the steady tracking error was smallest at 0.23 s
    # (periodic, 15 s: 0.27 / 0.10 / 0.34 mm for 0.22 / 0.23 / 0.25 s; 0.2 s left a 0.56 mm
    # tangential lag; 0 diverges). Tied to the default [controller] gains.
    input_delay: float = 0.23
    # Lag model of the cable layer for the horizontal force (nmpc.py, "Cable lag"):
    # f = wn² / ((s² + 2 zeta wn s + wn²)(tau s + 1)) u for F_x, F_y; wn = 0: off (tau = 0:
    # no first-order stage). Exclusive with input_delay.
    cable_lag_wn: float = 0.0
    cable_lag_zeta: float = 0.8
    cable_lag_tau: float = 0.0
    terminal_scale: float = 5.0
    max_iterations: int = 200
    sqp_iterations: int = 1
    obstacle_margin: float = 0.1


TRIGGER_PRESETS = {
    # alpha (relative), beta (absolute), sigma (minimum steps between solves); the norm is the
    # weighted tangent norm of trigger.py with TriggerParams.weights. Tuned on paper-circle,
    # 15 s, OSQP (the paper reports 25, 33, 49 solves): loose 26, medium 30, tight 49 solves
    # against 150 for the periodic NMPC. In steady state a plan's prediction is off by about
    # 0.001-0.002 after 0.5 s (mostly attitude rate), so beta between 0.001 and 0.005 decides
    # whether the trigger, not the forced solve, sets the pace.
    "loose": {"alpha": 0.005, "beta": 0.005, "sigma": 4},
    "medium": {"alpha": 0.002, "beta": 0.002, "sigma": 2},
    "tight": {"alpha": 0.0, "beta": 0.0012, "sigma": 1},
}


@dataclass(frozen=True, eq=False)
class TriggerParams:
    preset: str = "medium"
    alpha: float = TRIGGER_PRESETS["medium"]["alpha"]
    beta: float = TRIGGER_PRESETS["medium"]["beta"]
    sigma: int = TRIGGER_PRESETS["medium"]["sigma"]
    # Terminal region radius of the shrink rule (same weighted norm): steady-state plans stay
    # within 0.001-0.002 of the reference, transients far outside; 0.005-0.02 gave the same
    # solves on the circle.
    epsilon: float = 0.02
    weights: tuple = (1.0, 0.5, 0.5, 0.1)  # position, attitude, velocity, angular velocity
    period: float = 0.0  # h; 0 means h = nmpc.dt
    # Ancillary feedback between solves (drake_etnmpc/ancillary.py; opt-in, not the paper's
    # open-loop scheme): the plan's input plus a discrete-LQR correction of the payload's
    # translational deviation from the plan, held over each trigger period, for the input
    # delay or the cable-lag model. q_scale multiplies the NMPC's q_position/q_velocity in
    # the LQR (1: the NMPC's own weights; 3 measured best, 10 amplified sensor noise).
    ancillary: bool = False
    ancillary_q_scale: float = 3.0
    # Real-time QPs of an OSQP solve (SQP) whose look-ahead is not admissible (the reference
    # ahead leaves the constraint set, e.g. runs through an obstacle; et_nmpc.py): such a plan
    # is held open loop next to active clearance constraints, where one QP from the shifted
    # plan is far from the solution. Measured on obstacle (6 s, OSQP, full horizon there):
    # medium with 1 QP slackened the cables 156 times; 2 QPs clear by 7.5 cm (0.06 N smallest
    # tension), 3 by 8.8 cm (0.14 N), converged by 8.6 cm (SNOPT's 8.6 cm). Elsewhere the
    # solve keeps [nmpc] sqp_iterations; SNOPT and IPOPT are not affected.
    constrained_sqp_iterations: int = 3

    def with_preset(self, preset: str) -> "TriggerParams":
        if preset not in TRIGGER_PRESETS:
            raise ScenarioError(f"[trigger] preset = {preset!r}: must be one of {sorted(TRIGGER_PRESETS)}")
        return dataclasses.replace(self, preset=preset, **TRIGGER_PRESETS[preset])


@dataclass(frozen=True, eq=False)
class ControllerParams:
    """Gains of the quadrotor cable controllers and the geometric payload controller."""

    rate_hz: float = 256.0
    # Cable direction tracking on S^2 (Lee 2014), per unit mass*length: the linearised
    # cable loop is θ̈ + k_omega θ̇ + k_xi θ = 0, ω_n = 6 rad/s, ζ = 0.85. Chosen from
    # closed-loop runs of the team (geometric payload controller, paper-circle, 8 s):
    # the original 12/4 (with k_R 0.6, k_Omega 0.08) diverged, 25/8.5 left a 5 cm
    # lightly damped payload oscillation, 36/10.2 gives ≈ 3 mm RMS; 49/11.9 is as good
    # on the circle but a 20° cable step then saturates the thrust (4.3 N > 4.24 N)
    # and slackens the cable.
    k_xi: float = 36.0
    k_omega: float = 10.2
    # SO(3) attitude controller of each quadrotor (absolute, N m/rad and N m s/rad):
    # for J = 6.01e-4 kg m² roll/pitch get ω_n = 30 rad/s, ζ = 0.9 (5× the cable loop;
    # discrete poles at 256 Hz |z| = 0.89); yaw (J = 1.076e-3) ω_n ≈ 15 rad/s. The old
    # 0.6/0.08 had a slow real pole at −8 rad/s, slower than the cable loop.
    k_R: tuple = (0.54, 0.54, 0.25)
    k_Omega: tuple = (0.032, 0.032, 0.03)
    # Geometric payload controller (baseline), per unit payload mass/inertia. The cable
    # loop realises horizontal force only through cable tilt, so the payload loop must
    # stay well below it: kp = 6, kd = 4 (ω_n = 2.45 rad/s, ζ = 0.82) gives ≈ 3 mm RMS
    # on the circle; 8/5 gave 6 mm, and kd = 8 (with k_xi = 64) slackened cables.
    kp: float = 6.0
    kd: float = 4.0
    ki: float = 0.0
    kr: float = 6.0
    kw: float = 3.0


@dataclass(frozen=True, eq=False)
class Obstacle:
    kind: str = "cylinder"  # "sphere" or "cylinder" (vertical, infinite)
    center: tuple = (0.0, 0.0, 0.0)
    radius: float = 0.2
    margin: float = 0.1

    def surface_distance(self, points) -> np.ndarray:
        """Distance (m) of points (..., 3) from the obstacle's surface, negative inside:
        from the axis (horizontal distance) for the vertical cylinder, from the centre for
        the sphere, less the radius."""
        d = np.asarray(points, dtype=float) - np.asarray(self.center, dtype=float)
        return np.linalg.norm(d[..., :2] if self.kind == "cylinder" else d, axis=-1) - self.radius


@dataclass(frozen=True, eq=False)
class SimulationParams:
    duration: float = 15.0
    # 0: fixed-step RK2 at the quadrotor controllers' period (the default, see
    # simulation.make_simulator); > 0: error-controlled RK3 with this target accuracy and
    # steps no longer than that period, to check a result's integration error.
    accuracy: float = 0.0


@dataclass(frozen=True, eq=False)
class DisturbanceParams:
    force: tuple = (0.0, 0.0, 0.0)
    moment: tuple = (0.0, 0.0, 0.0)
    t_start: float = 0.0
    t_end: float = math.inf

    @property
    def active(self) -> bool:
        return bool(np.any(np.asarray(self.force)) or np.any(np.asarray(self.moment)))


# ----------------------------------------------------------------- faults
# Each section's defaults mean "no fault"; ``active`` says whether it changes anything.


@dataclass(frozen=True, eq=False)
class WindParams:
    """A gust on the payload: world force ``amplitude · s(t) · direction`` (N).

    ``s(t)`` is ``½ (1 − cos(2π (t − t_start)/duration))`` (``shape = "1-cos"``,
    the discrete gust of the airworthiness standards: smooth, peak ``amplitude``
    at mid-gust) or 1 (``"step"``) for ``t_start ≤ t < t_start + duration``, 0
    otherwise. ``direction`` is normalised when loaded.
    """

    amplitude: float = 0.0
    direction: tuple = (1.0, 0.0, 0.0)
    t_start: float = 0.0
    duration: float = 1.0
    shape: str = "1-cos"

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
    """The plant's payload mass and inertia change at ``time`` (s) by these factors.

    The controllers are not told. The added mass moves with the payload
    (velocities are continuous, no impulse), e.g. a load taken on or shed at
    the payload's own speed.
    """

    time: float = 0.0
    mass_factor: float = 1.0
    inertia_factor: float = 1.0  # when not given in the file: mass_factor (same shape)

    @property
    def active(self) -> bool:
        return self.mass_factor != 1.0 or self.inertia_factor != 1.0


@dataclass(frozen=True, eq=False)
class ThrustLossParams:
    """Quadrotor ``quad``'s thrust limit drops to ``fraction · thrust_max`` for ``t_start ≤ t < t_end``."""

    quad: int = 0
    fraction: float = 1.0
    t_start: float = 0.0
    t_end: float = math.inf

    @property
    def active(self) -> bool:
        return self.fraction < 1.0


@dataclass(frozen=True, eq=False)
class NoiseParams:
    """Gaussian noise on the payload state fed to the payload controller (seeded by ``seed``).

    Position, velocity and angular velocity: additive, standard deviations per
    axis; attitude: a random body-frame rotation vector with ``attitude_std``
    (rad) per axis. A new sample every ``1/rate_hz`` s (0: the quadrotor
    controllers' rate), held in between. The allocator and the cable
    controllers keep the true states (their measurements are local).
    """

    position_std: float = 0.0
    attitude_std: float = 0.0
    velocity_std: float = 0.0
    angular_velocity_std: float = 0.0
    rate_hz: float = 0.0

    @property
    def active(self) -> bool:
        return any(v > 0.0 for v in (self.position_std, self.attitude_std, self.velocity_std,
                                     self.angular_velocity_std))


@dataclass(frozen=True, eq=False)
class CommParams:
    """Plan messages from the NMPC to the team: each lost with ``loss_probability``, the rest
    arrive ``delay`` s late; the team applies the last plan it received."""

    loss_probability: float = 0.0
    delay: float = 0.0

    @property
    def active(self) -> bool:
        return self.loss_probability > 0.0 or self.delay > 0.0


@dataclass(frozen=True, eq=False)
class SolverFaultParams:
    """Injected NMPC solve failures: each solve in ``[t_start, t_end)`` fails with
    ``failure_probability``; with ``time_limit > 0`` a solve slower than that (s,
    wall clock, so the outcome depends on the machine) is rejected too."""

    failure_probability: float = 0.0
    t_start: float = 0.0
    t_end: float = math.inf
    time_limit: float = 0.0

    @property
    def active(self) -> bool:
        return self.failure_probability > 0.0 or self.time_limit > 0.0


@dataclass(frozen=True, eq=False)
class MismatchParams:
    """The plant's true payload against the controllers' model.

    ``payload_mass_factor`` scales the true payload mass and inertia;
    ``attachment_offsets`` (N points, m, payload frame) move the true
    attachment points. Empty offsets: none.
    """

    payload_mass_factor: float = 1.0
    attachment_offsets: tuple = ()

    @property
    def active(self) -> bool:
        return self.payload_mass_factor != 1.0 or bool(np.any(np.asarray(self.attachment_offsets, dtype=float)))


#: Scenario attribute -> TOML section of the fault/uncertainty sections.
FAULT_SECTIONS = ("wind", "mass_change", "thrust_loss", "noise", "comm", "solver_faults", "mismatch")


@dataclass(frozen=True, eq=False)
class Scenario:
    name: str
    system: SystemParams
    reference: ReferenceParams = field(default_factory=ReferenceParams)
    nmpc: NmpcParams = field(default_factory=NmpcParams)
    trigger: TriggerParams = field(default_factory=TriggerParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    obstacles: tuple = ()
    simulation: SimulationParams = field(default_factory=SimulationParams)
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)
    wind: WindParams = field(default_factory=WindParams)
    mass_change: MassChangeParams = field(default_factory=MassChangeParams)
    thrust_loss: ThrustLossParams = field(default_factory=ThrustLossParams)
    noise: NoiseParams = field(default_factory=NoiseParams)
    comm: CommParams = field(default_factory=CommParams)
    solver_faults: SolverFaultParams = field(default_factory=SolverFaultParams)
    mismatch: MismatchParams = field(default_factory=MismatchParams)
    seed: int = 0
    description: str = ""
    raw: dict = field(default_factory=dict, repr=False)  # the validated TOML tree

    @property
    def n_quads(self) -> int:
        return self.system.n_quads

    def replace(self, **sections) -> "Scenario":
        """A copy with whole sections replaced (``scenario.replace(nmpc=...)``)."""
        return dataclasses.replace(self, **sections)

    def plant_system(self) -> SystemParams:
        """The physical team the plant simulates: ``system`` with ``[mismatch]`` applied.

        Equal to ``system`` without a mismatch. The controllers always use
        ``system`` (their model); ``[mass_change]`` acts later, inside the plant.
        """
        m = self.mismatch
        if not m.active:
            return self.system
        s = self.system
        att = s.attachments
        if len(m.attachment_offsets):
            att = att + np.asarray(m.attachment_offsets, dtype=float)
        k = float(m.payload_mass_factor)
        return dataclasses.replace(s, payload_mass=k * s.payload_mass, payload_inertia=k * s.payload_inertia,
                                   attachments=att)

    def active_faults(self) -> list[str]:
        """Names of the fault/uncertainty sections that change the run (``FAULT_SECTIONS`` order)."""
        return [k for k in FAULT_SECTIONS if getattr(self, k).active]

    def initial_state(self) -> np.ndarray:
        """Plant state: payload at rest at the reference start, cables vertical and taut.

        Layout ``[payload (13), quad_0 (13), ...]``, each ``[p, q, v, Ω]``;
        quadrotors level, at ``a_i + l_i e3``.
        """
        from drake_etnmpc.control.reference import make_reference
        from drake_etnmpc.core.rotations import quat_to_rot

        ref = make_reference(self.reference)
        s = ref.evaluate(0.0)
        sys = self.plant_system()  # the true attachment points: cables start exactly taut
        xL = s.position
        qL = s.quaternion
        RL = quat_to_rot(qL)
        x = np.zeros(13 * (1 + sys.n_quads))
        x[0:3] = xL
        x[3:7] = qL
        a = xL + sys.attachments @ RL.T
        for i in range(sys.n_quads):
            b = 13 * (1 + i)
            x[b : b + 3] = a[i] + sys.cable_lengths[i] * np.array([0.0, 0.0, 1.0])
            x[b + 3 : b + 7] = [1.0, 0.0, 0.0, 0.0]
        return x

    def to_dict(self) -> dict:
        """The scenario as a TOML-shaped dict (every key explicit)."""
        s = self.system
        d: dict[str, Any] = {"name": self.name}
        if self.description:
            d["description"] = self.description
        if self.seed:
            d["seed"] = self.seed
        d["payload"] = {
            "mass": s.payload_mass,
            "inertia": np.diag(s.payload_inertia).tolist(),
            "box": s.payload_box.tolist(),
        }
        d["quadrotor"] = {
            "mass": s.quad_mass,
            "inertia": np.diag(s.quad_inertia).tolist(),
            "thrust_min": s.thrust_min,
            "thrust_max": s.thrust_max,
        }
        d["cables"] = {"attachments": s.attachments.tolist(), "lengths": s.cable_lengths.tolist()}
        for key in ("reference", "nmpc", "trigger", "controller", "simulation", "disturbance"):
            d[key] = {k: _plain(v) for k, v in dataclasses.asdict(getattr(self, key)).items()}
        for key in self.active_faults():  # fault sections only when they do something
            d[key] = {k: _plain(v) for k, v in dataclasses.asdict(getattr(self, key)).items()}
            if key == "mismatch" and not len(self.mismatch.attachment_offsets):
                del d[key]["attachment_offsets"]
        if s.gravity != GRAVITY:
            d["physics"] = {"gravity": s.gravity}
        if self.obstacles:
            d["obstacles"] = [{k: _plain(v) for k, v in dataclasses.asdict(o).items()} for o in self.obstacles]
        return d

    def to_toml(self) -> str:
        """TOML text that :func:`load_scenario` reads back to an equal scenario."""
        return _dump_toml(self.to_dict())


def _plain(v):
    if isinstance(v, (tuple, list, np.ndarray)):
        return [_plain(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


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


# --------------------------------------------------------------------------- TOML out


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _dump_toml(d: dict) -> str:
    lines = []
    for k, v in d.items():
        if not isinstance(v, (dict, list)) or (isinstance(v, list) and not (v and isinstance(v[0], dict))):
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v in d.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            lines.extend(f"{kk} = {_toml_value(vv)}" for kk, vv in v.items())
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines.append(f"\n[[{k}]]")
                lines.extend(f"{kk} = {_toml_value(vv)}" for kk, vv in item.items())
    return "\n".join(lines) + "\n"
