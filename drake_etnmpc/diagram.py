"""The whole closed loop as one Drake Diagram (DESIGN.md section 3).

::

    reference ─► payload controller ─(wrench, λ)─► allocator ─(cable_i_command)─► quad_i_controller ─(f, M)─► plant
                       ▲                               ▲                               ▲                          │
                       └──────── payload state ────────┴──── quad i state ─────────────┴──────────────────────────┘

``build_diagram(scenario, controller=...)`` returns the built, named ``Diagram``
with these named subsystems: ``plant``, ``reference``, ``disturbance``, the payload
controller (``payload_controller`` for the geometric baseline, ``nmpc`` for the
event-triggered and periodic NMPC), ``allocator``, ``cable_command_hold`` (geometric
controller), ``quad_{i}_controller`` and one ``log_<signal>`` logger per logged signal. It exports the input
``payload_disturbance`` (6, world force + body moment, zero when unconnected;
added to the scenario's own ``[disturbance]``) and the outputs
``payload_state``, ``payload_reference`` and ``cable_tensions``. Its default context is
the run's start: the plant's default state is :func:`initial_state`, so
``make_simulator(diagram, scenario).AdvanceTo(T)`` is :func:`~drake_etnmpc.simulation.simulate`'s run.

Rates: the quadrotor controllers update at ``controller.rate_hz`` (256 Hz). With
the geometric payload controller a ``cable_command_hold``
(:class:`~drake_etnmpc.control.allocation.CableCommandHold`) samples the allocator's cable
commands at ``allocation_rate_hz`` (64 Hz), so the allocator and the payload
controller are evaluated 64 times a second instead of 256 (the payload loop's
bandwidth is ≈ 2.5 rad/s, the cable loop's 6 rad/s; what it costs in tracking:
``docs/tuning.md``); the NMPC diagrams have no hold unless asked for (see
``build_diagram``).

Active fault sections of the scenario add systems (see :mod:`drake_etnmpc.faults`):
``wind`` (after ``disturbance``), ``payload_measurement`` (noise, between the
plant's ``payload_state`` and the payload controller only), ``plan_channel``
(between ``nmpc`` and ``allocator``), ``quad_{i}_thrust_limiter`` (between
``quad_{i}_controller`` and the plant); the plant simulates
``scenario.plant_system()`` and its ``[mass_change]``. The robust variant (``[nmpc] robust``, NMPC
controllers) adds ``estimator`` between the measurement and ``nmpc``, and ``cable_wrench_sensor``
and ``external_estimator``, whose external-wrench estimate is logged (docs/robust.md); with
``[noise] tension_std``, ``tension_measurement`` between the plant's tensions and that sensor.
"""
from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from drake_etnmpc.config.params import DisturbanceParams
from drake_etnmpc.core.state import P_SLICE, Q_SLICE, WRENCH_SIZE, plant_state_size, split_state
from drake_etnmpc.control.reference import make_reference
from drake_etnmpc.control.reference_source import ReferenceSource
from drake_etnmpc.core.rotations import quat_to_rot
from drake_etnmpc.config.params import CONTROLLERS, NMPC_CONTROLLERS, ScenarioError
from drake_etnmpc.config.scenario import Scenario

__all__ = [
    "DisturbanceSource",
    "build_diagram",
    "initial_state",
    "diagram_loggers",
    "payload_controller_of",
    "estimator_period",
]

#: Sample rate (Hz) of the cable commands under the geometric payload controller
#: (``build_diagram(..., allocation_rate_hz="auto")``); see the module docstring.
GEOMETRIC_ALLOCATION_RATE_HZ = 64.0

#: The robust variant's ``external_estimator`` updates at every this many measurements (64 Hz at
#: the default 256 Hz, the default log rate): it is logged and fed back to nothing. Measured on constant-push
#: ET medium --robust (OSQP, 15 s): 0.454 N at 3 s with 1 and with 4; the run 1.25x (1) and
#: 1.11x (4) the time without it (medians of 6, same call).
EXTERNAL_ESTIMATOR_DIVIDER = 4


class DisturbanceSource(LeafSystem):
    """Payload disturbance wrench: a scenario's ``[disturbance]`` plus an external input.

    .. pydrake_system::

        name: DisturbanceSource
        input_ports:
        - external (optional)
        output_ports:
        - payload_disturbance

    ``external`` (6, zero when unconnected) and ``payload_disturbance`` (6) are
    ``[Fx, Fy, Fz]`` in the world frame (N) and ``[Mx, My, Mz]`` in the payload
    frame (N m). The scenario's wrench is applied for ``t_start <= t < t_end``.

    The plant reads this output at every derivative evaluation. When the scenario's
    wrench does not change in time (zero, or on from ``t <= 0`` to ``t_end = inf``) the
    output depends on ``external`` only, and says so, so Drake's cache serves the
    repeated reads without calling back into Python.
    """

    def __init__(self, disturbance: DisturbanceParams):
        super().__init__()
        d = disturbance
        self._w = np.concatenate([np.asarray(d.force, float), np.asarray(d.moment, float)])
        self._t0, self._t1 = d.t_start, d.t_end
        self._zero = np.zeros(WRENCH_SIZE)
        self._external = self.DeclareVectorInputPort("external", WRENCH_SIZE)
        constant = not np.any(self._w) or (self._t0 <= 0.0 and self._t1 == math.inf)
        if constant:
            self._t0, self._t1 = -math.inf, math.inf
        prerequisites = {self._external.ticket()} if constant else {self.all_sources_ticket()}
        self.DeclareVectorOutputPort("payload_disturbance", WRENCH_SIZE, self.CalcPayloadDisturbance,
                                     prerequisites_of_calc=prerequisites)

    def CalcPayloadDisturbance(self, context, output: BasicVector):
        t = context.get_time()
        w = self._w if self._t0 <= t < self._t1 else self._zero
        if self._external.HasValue(context):
            w = w + self._external.Eval(context)
        output.SetFromVector(w)


def initial_state(scenario: Scenario) -> np.ndarray:
    """The plant's state at the start of a run: payload at rest at the reference start,
    cables vertical and taut, quadrotors level at ``a_i + l_i e3``.

    Layout ``[payload (13), quad_0 (13), ...]``, each ``[p, q, v, Ω]``. The attachment
    points are the plant's true ones (``scenario.plant_system()``), so every cable starts
    exactly taut under a ``[mismatch]``.
    """
    s = make_reference(scenario.reference).evaluate(0.0)
    team = scenario.plant_system()
    x = np.zeros(plant_state_size(team.n_quads))
    payload, quads = split_state(x)
    payload[P_SLICE] = s.position
    payload[Q_SLICE] = s.quaternion
    a = s.position + team.attachments @ quat_to_rot(s.quaternion).T
    quads[:, P_SLICE] = a + team.cable_lengths[:, None] * np.array([0.0, 0.0, 1.0])
    quads[:, Q_SLICE] = [1.0, 0.0, 0.0, 0.0]
    return x


def build_diagram(
    scenario: Scenario,
    controller: str = "etnmpc",
    *,
    solver: str | None = None,
    log_period: float = 1.0 / 64.0,
    nmpc=None,
    allocation_rate_hz: float | None | str = "auto",
) -> Diagram:
    """Build the closed-loop diagram for ``scenario``.

    Args:
        scenario: a loaded :class:`~drake_etnmpc.config.scenario.Scenario`.
        controller: ``"etnmpc"`` (event-triggered NMPC, the paper's method),
            ``"periodic-nmpc"`` (NMPC solved every step, the baseline) or
            ``"geometric"`` (PD + feed-forward payload controller).
        solver: NMPC solver (``snopt``, ``ipopt``, ``osqp``); default the
            scenario's ``[nmpc] solver``.
        log_period: sample period of the loggers (s).
        nmpc: an already built ``PayloadNmpc`` to reuse (its programs are cached).
        allocation_rate_hz: sample rate (Hz) of the cable commands: a
            ``cable_command_hold`` between the allocator and the quadrotor
            controllers, so the allocator and the payload controller are evaluated
            at this rate only. ``None``: no hold, the allocator is evaluated at
            every quadrotor-controller update (``controller.rate_hz``).
            ``"auto"`` (default): :data:`GEOMETRIC_ALLOCATION_RATE_HZ` for the
            geometric controller, ``None`` for the NMPC controllers (their plan is
            already a zero-order hold at ``nmpc.dt`` whose stage boundaries are
            not on the hold's grid, and their solves, not the allocator, set their
            speed).
    Returns:
        The built ``Diagram``, named ``"<scenario>-<controller>"``.
    """
    from drake_etnmpc.control.allocation import CableCommandHold, TensionAllocator
    from drake_etnmpc import faults
    from drake_etnmpc.control.cable_controller import QuadrotorCableController
    from drake_etnmpc.plant.cable_plant import CableSuspendedPayloadPlant

    if controller not in CONTROLLERS:
        raise ScenarioError(f"controller {controller!r}: must be one of {', '.join(CONTROLLERS)}")
    sys = scenario.system
    n = sys.n_quads
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", CableSuspendedPayloadPlant(
        scenario.plant_system(), mass_change=scenario.mass_change, initial_state=initial_state(scenario)))
    reference = builder.AddNamedSystem("reference", ReferenceSource(scenario.reference))
    disturbance = builder.AddNamedSystem("disturbance", DisturbanceSource(scenario.disturbance))
    disturbance_port = faults.add_wind(builder, scenario.wind, disturbance.get_output_port())
    builder.Connect(disturbance_port, plant.GetInputPort("payload_disturbance"))

    if controller == "geometric":
        from drake_etnmpc.control.payload_controller import GeometricPayloadController

        payload_ctrl = builder.AddNamedSystem(
            "payload_controller", GeometricPayloadController(sys, scenario.controller, scenario.reference))
    else:
        from drake_etnmpc.nmpc.et_nmpc import EtNmpcParams, EventTriggeredNmpc

        nmpc = faults.nmpc_for(scenario, solver=solver, nmpc=nmpc)

        mode = "event" if controller == "etnmpc" else "periodic"
        payload_ctrl = builder.AddNamedSystem(
            "nmpc", EventTriggeredNmpc(EtNmpcParams.from_scenario(scenario), nmpc, mode=mode)
        )
    allocator = builder.AddNamedSystem("allocator", TensionAllocator(sys, scenario.nmpc))

    payload_state = plant.GetOutputPort("payload_state")
    measured_state = faults.add_measurement_noise(builder, scenario.noise, payload_state, seed=scenario.seed,
                                                  rate_hz=scenario.controller.rate_hz)
    robust = controller in NMPC_CONTROLLERS and scenario.nmpc.robust
    if not robust:
        builder.Connect(measured_state, payload_ctrl.GetInputPort("payload_state"))
    builder.Connect(payload_state, allocator.GetInputPort("payload_state"))
    if controller in NMPC_CONTROLLERS:
        wrench_port, lambda_port = faults.add_plan_channel(builder, scenario.comm, payload_ctrl, seed=scenario.seed,
                                                           payload_weight=sys.payload_mass * sys.gravity)
        # The plan carries λ; the geometric baseline leaves it to the allocator's default.
        builder.Connect(lambda_port, allocator.GetInputPort("lambda"))
    else:
        wrench_port = payload_ctrl.GetOutputPort("wrench")
    builder.Connect(wrench_port, allocator.GetInputPort("wrench"))
    estimator = None
    if robust:  # under [comm] the team's received wrench (the NMPC does not know what was lost)
        expected = wrench_port if scenario.comm.active else payload_ctrl.GetOutputPort("expected_wrench")
        estimator = _add_estimator(builder, scenario, measured_state, payload_ctrl, expected)
        external = _add_external_estimator(builder, scenario, measured_state, plant)
        if scenario.comm.active:  # the team's acknowledgement of what it received
            builder.Connect(wrench_port.get_system().GetOutputPort("received_plan"),
                            payload_ctrl.GetInputPort("team_plan"))

    # The allocator (and the payload controller upstream of it) at allocation_rate_hz:
    # the quadrotor controllers read the held cable commands.
    if allocation_rate_hz == "auto":
        allocation_rate_hz = GEOMETRIC_ALLOCATION_RATE_HZ if controller == "geometric" else None
    commands = allocator
    if allocation_rate_hz is not None:
        commands = builder.AddNamedSystem("cable_command_hold", CableCommandHold(n, 1.0 / allocation_rate_hz))
        for i in range(n):
            builder.Connect(allocator.GetOutputPort(f"cable_{i}_command"), commands.GetInputPort(f"cable_{i}_command"))

    quad_ctrls = []
    for i in range(n):
        qc = builder.AddNamedSystem(f"quad_{i}_controller", QuadrotorCableController(sys, scenario.controller, i))
        quad_ctrls.append(qc)
        quad_state = plant.GetOutputPort(f"quad_{i}_state")
        builder.Connect(quad_state, allocator.GetInputPort(f"quad_{i}_state"))
        builder.Connect(quad_state, qc.GetInputPort("quad_state"))
        builder.Connect(payload_state, qc.GetInputPort("payload_state"))
        builder.Connect(commands.GetOutputPort(f"cable_{i}_command"), qc.GetInputPort("cable_command"))
        command = faults.add_thrust_limiter(builder, scenario.thrust_loss, i, qc.GetOutputPort("command"),
                                            thrust_max=sys.thrust_max)
        builder.Connect(command, plant.GetInputPort(f"quad_{i}_command"))

    builder.ExportInput(disturbance.GetInputPort("external"), "payload_disturbance")
    builder.ExportOutput(payload_state, "payload_state")
    builder.ExportOutput(reference.GetOutputPort("payload_reference"), "payload_reference")
    builder.ExportOutput(plant.GetOutputPort("cable_tensions"), "cable_tensions")

    def log(port, name):
        logger = LogVectorOutput(port, builder, publish_period=log_period)
        logger.set_name(f"log_{name}")

    log(payload_state, "payload_state")
    log(reference.GetOutputPort("payload_reference"), "payload_reference")
    log(plant.GetOutputPort("cable_tensions"), "cable_tensions")
    log(plant.GetOutputPort("applied_commands"), "applied_commands")
    log(disturbance_port, "payload_disturbance")
    log(wrench_port, "wrench")  # what the allocator receives
    if measured_state is not payload_state:
        log(measured_state, "payload_state_measured")
    if estimator is not None:
        for name in ("payload_estimate", "estimate_std", "disturbance_estimate"):
            log(estimator.GetOutputPort(name), name)
        log(external.GetOutputPort("disturbance_estimate"), "external_wrench_estimate")
    for i in range(n):
        log(plant.GetOutputPort(f"quad_{i}_state"), f"quad_{i}_state")
        log(quad_ctrls[i].GetOutputPort("command"), f"quad_{i}_command")

    diagram = builder.Build()
    diagram.set_name(f"{scenario.name}-{controller}")
    return diagram


def estimator_period(scenario: Scenario) -> float:
    """The robust variant's estimator period (s): the measurement's, ``1 / [noise] rate_hz`` (with
    noise and a rate), else the controllers' ``1 / [controller] rate_hz``."""
    if scenario.noise.active and scenario.noise.rate_hz > 0:
        return 1.0 / scenario.noise.rate_hz
    return 1.0 / scenario.controller.rate_hz


def _add_estimator(builder, scenario: Scenario, measured_state, nmpc, wrench_port):
    """The robust variant's ``estimator`` (a :class:`~drake_etnmpc.nmpc.estimator.PayloadEstimator`)
    between the measurement and the NMPC, fed ``wrench_port``: the NMPC's ``expected_wrench`` (what
    its model expects the payload to receive), or under ``[comm]`` the wrench the team received,
    whose horizontal force the estimator passes through the ``[estimator] input_lag_*`` model."""
    from drake_etnmpc.nmpc.cable_lag import CableLag
    from drake_etnmpc.nmpc.estimator import PayloadEstimator

    e = scenario.estimator
    lag = None  # the received wrench is the command: the filter models the cable layer's lag itself
    if scenario.comm.active and e.input_lag_wn > 0.0:
        lag = CableLag(e.input_lag_wn, e.input_lag_zeta, scenario.system.payload_mass, e.input_lag_tau)
    est = builder.AddNamedSystem("estimator", PayloadEstimator(
        scenario.system, e, scenario.noise, period=estimator_period(scenario), input_lag=lag))
    builder.Connect(wrench_port, est.GetInputPort("wrench"))
    builder.Connect(measured_state, est.GetInputPort("measurement"))
    builder.Connect(est.GetOutputPort("payload_estimate"), nmpc.GetInputPort("payload_state"))
    builder.Connect(est.GetOutputPort("estimate_std"), nmpc.GetInputPort("estimate_std"))
    builder.Connect(est.GetOutputPort("disturbance_estimate"), nmpc.GetInputPort("disturbance_estimate"))
    return est


def _add_external_estimator(builder, scenario: Scenario, measured_state, plant):
    """The robust variant's ``external_estimator``: the same filter as ``estimator`` fed the wrench
    the cables deliver (``cable_wrench_sensor``, from the plant's tensions and the cable
    directions) and the plant's ``cable_impulse`` (the jerks), so that its disturbance is the
    external wrench on the payload (a push, the wind, a heavier payload's extra weight) rather
    than what the NMPC's model misses; logged, not fed back (docs/robust.md). It updates at every
    ``EXTERNAL_ESTIMATOR_DIVIDER``-th measurement."""
    from drake_etnmpc import faults
    from drake_etnmpc.nmpc.estimator import PayloadEstimator
    from drake_etnmpc.plant.cable_wrench import CableWrenchSensor

    sensor = builder.AddNamedSystem("cable_wrench_sensor", CableWrenchSensor(scenario.system))
    tensions = faults.add_tension_noise(builder, scenario.noise, plant.GetOutputPort("cable_tensions"),
                                        n_cables=scenario.n_quads, seed=scenario.seed,
                                        rate_hz=scenario.controller.rate_hz)
    builder.Connect(tensions, sensor.GetInputPort("cable_tensions"))
    builder.Connect(plant.GetOutputPort("payload_state"), sensor.GetInputPort("payload_state"))
    for i in range(scenario.n_quads):
        builder.Connect(plant.GetOutputPort(f"quad_{i}_state"), sensor.GetInputPort(f"quad_{i}_state"))
    est = builder.AddNamedSystem("external_estimator", PayloadEstimator(
        scenario.system, scenario.estimator, scenario.noise,
        period=EXTERNAL_ESTIMATOR_DIVIDER * estimator_period(scenario), impulse_input=True))
    builder.Connect(sensor.GetOutputPort("cable_wrench"), est.GetInputPort("wrench"))
    builder.Connect(plant.GetOutputPort("cable_impulse"), est.GetInputPort("impulse"))
    builder.Connect(measured_state, est.GetInputPort("measurement"))
    return est


def diagram_loggers(diagram: Diagram) -> dict[str, VectorLogSink]:
    """The diagram's loggers by signal name (``payload_state``, ``quad_0_state``, ...)."""
    out = {}
    for s in diagram.GetSystems():
        if s.get_name().startswith("log_"):
            out[s.get_name()[4:]] = s
    return out


def payload_controller_of(diagram: Diagram):
    """The payload controller subsystem (``nmpc`` or ``payload_controller``)."""
    for name in ("nmpc", "payload_controller"):
        if diagram.HasSubsystemNamed(name):
            return diagram.GetSubsystemByName(name)
    raise KeyError("diagram has no payload controller")
