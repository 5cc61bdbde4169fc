"""The scenario's parameter dataclasses, one per TOML section (DESIGN.md sections 4 and 5).

Every class is frozen; defaults are the ``paper-circle`` values. This module imports nothing
else of the package: everything else reads its parameters from here.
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


