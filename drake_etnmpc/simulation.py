"""``simulate``: build the diagram, run Drake's Simulator, collect the results.

``simulate`` drives the diagram exactly as a caller would::

    diagram = build_diagram(scenario, controller)
    simulator = make_simulator(diagram, scenario)
    simulator.AdvanceTo(duration)

and reads the loggers, so that run and ``simulate``'s are the same trajectory.

A run that is interrupted (Ctrl-C) or whose simulation raises part-way still
returns what was computed up to then, with ``summary["completed"] = False`` and
the reason in ``summary["stopped_because"]``, so nothing is lost. Any exception
inside the stepping loop counts (``"simulation error: ..."`` for Drake's own
``RuntimeError`` s, ``"internal error: <type>: ..."`` for the rest, with
``summary["internal_error"] = True``).

Ctrl-C is taken at the end of an integration step, not wherever it lands: Python raises
``KeyboardInterrupt`` in whatever Python code runs when the signal comes, and inside a
system's callback, half-way through pybind11's conversion of its arguments, it came out of
Drake as a ``TypeError`` (an "internal error", CI once saw it). While the simulator runs,
SIGINT only sets a flag (:func:`_sigint_deferred`) and the simulator's monitor, called
after every step, ends the run there; a second Ctrl-C before that interrupts at once.
"""
from __future__ import annotations

import contextlib
import signal
import sys as _sys
import threading
import time

import numpy as np
from pydrake.systems.analysis import Simulator, SimulatorStatus
from pydrake.systems.framework import EventStatus

from drake_etnmpc.diagram import build_diagram, diagram_loggers, payload_controller_of
from drake_etnmpc.analysis.live_view import LiveView
from drake_etnmpc.analysis.results import SimulationResult, compute_summary, robust_metrics
from drake_etnmpc.config.params import NMPC_CONTROLLERS, SOLVERS, ScenarioError
from drake_etnmpc.config.scenario import Scenario
from drake_etnmpc.config.loading import check_ancillary_allowed, check_delay_modelled, load_scenario
from drake_etnmpc.core.text import first_line

__all__ = ["simulate", "prepare_scenario", "make_simulator", "log_final_sample", "collect_trajectory"]


def prepare_scenario(scenario: Scenario | str, *, solver: str | None = None, trigger: str | None = None,
                     ancillary: bool | None = None, robust: bool | None = None) -> Scenario:
    """The scenario with ``--solver`` / ``--trigger`` / ``--ancillary`` / ``--robust`` overrides
    applied."""
    import dataclasses

    if isinstance(scenario, str):
        scenario = load_scenario(scenario)
    if solver is not None:
        if solver not in SOLVERS:
            raise ScenarioError(f"solver {solver!r}: must be one of {', '.join(SOLVERS)}")
        scenario = scenario.replace(nmpc=dataclasses.replace(scenario.nmpc, solver=solver))
    if trigger is not None:
        scenario = scenario.replace(trigger=scenario.trigger.with_preset(trigger))
    if ancillary is not None:
        if ancillary:
            check_ancillary_allowed(scenario.comm, "--ancillary")
        scenario = scenario.replace(trigger=dataclasses.replace(scenario.trigger, ancillary=bool(ancillary)))
    if robust is not None:
        scenario = scenario.replace(nmpc=dataclasses.replace(scenario.nmpc, robust=bool(robust)))
        check_delay_modelled(scenario.nmpc, scenario.comm, "--robust")
    return scenario


@contextlib.contextmanager
def _sigint_deferred():
    """Within the block SIGINT sets a flag instead of raising; yields ``pending()`` (the flag).

    Only where Python's own SIGINT handler is in place and in the main thread (elsewhere,
    e.g. a dask worker's thread, nothing changes and ``pending()`` stays False). A second
    SIGINT while one is pending raises ``KeyboardInterrupt`` at once.
    """
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield lambda: False
        return
    hits = []

    def handler(signum, frame):
        if hits:
            raise KeyboardInterrupt
        hits.append(signum)

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield lambda: bool(hits)
    finally:
        signal.signal(signal.SIGINT, previous)


def make_simulator(diagram, scenario: Scenario) -> Simulator:
    """A Simulator of ``build_diagram(scenario, ...)`` with the integrator ``simulate`` uses.

    The diagram's default context is already the run's start (the plant's default state
    is the scenario's initial state), so ``make_simulator(diagram, scenario).AdvanceTo(T)``
    is ``simulate(scenario, ..., duration=T)``'s run.

    Fixed-step RK2 at the quadrotor controllers' period (1/256 s by default): the
    controllers hold their commands over that period anyway (the measurements behind
    the choice: ``docs/tuning.md``). Witness functions (slack -> taut cables) are
    isolated within 1e-5 s (see :func:`drake_etnmpc.plant.simulator.configure_simulator`).
    ``[simulation] accuracy > 0`` selects error-controlled RK3 at that target accuracy
    instead, its steps no longer than the controllers' period, to check a result's
    integration error.

    Args:
        diagram: the ``Diagram`` of :func:`~drake_etnmpc.diagram.build_diagram`.
        scenario: the scenario it was built from (``[controller] rate_hz``,
            ``[simulation] accuracy``).

    Returns:
        The ``Simulator``, not yet initialised.
    """
    from drake_etnmpc.plant.simulator import configure_simulator

    simulator = Simulator(diagram)
    period = 1.0 / scenario.controller.rate_hz
    if scenario.simulation.accuracy > 0:
        configure_simulator(simulator, integrator="runge_kutta3", accuracy=scenario.simulation.accuracy,
                            max_step=period)
    else:
        configure_simulator(simulator, integrator="runge_kutta2", fixed_step=period)
    return simulator


def _progress_bar(duration: float, label: str):
    """The run's progress bar on stderr, in simulated seconds; shown at once, so that building
    the diagram (and compiling the kernels on a first run) is not a silent pause."""
    from tqdm import tqdm

    bar = tqdm(total=round(duration, 3), unit="sim-s", file=_sys.stderr, leave=False, desc=label,
               bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s [{elapsed}<{remaining}]")
    bar.refresh()
    return bar


def _monitor(diagram, interrupted, bar, view=None):
    """The simulator's monitor: ends the run after a step once SIGINT is pending; moves the
    progress bar every 0.1 s of simulated time; draws the live ``view`` (when there is one)."""
    shown = [0.0]

    def monitor(context):
        if interrupted():
            return EventStatus.ReachedTermination(diagram, "interrupted")
        if view is not None:
            view(context)
        t = context.get_time()
        if bar is not None and t >= shown[0] + 0.1:
            shown[0] = t
            bar.n = round(t, 3)
            bar.refresh()
        return EventStatus.Succeeded()

    return monitor


def simulate(
    scenario: Scenario | str,
    controller: str = "etnmpc",
    duration: float | None = None,
    *,
    solver: str | None = None,
    trigger: str | None = None,
    ancillary: bool | None = None,
    robust: bool | None = None,
    progress: bool = False,
    progress_label: str | None = None,
    log_period: float = 1.0 / 64.0,
    nmpc=None,
    meshcat=None,
    realtime_rate: float = 0.0,
) -> SimulationResult:
    """Simulate the closed loop and return its results.

    Args:
        scenario: a :class:`Scenario` or a built-in name / TOML path.
        controller: ``"etnmpc"``, ``"periodic-nmpc"`` or ``"geometric"``.
        duration: simulated time (s); default the scenario's ``[simulation] duration``.
        solver: NMPC solver override (``snopt``, ``ipopt``, ``osqp``).
        trigger: trigger preset override (``loose``, ``medium``, ``tight``).
        ancillary: override of ``[trigger] ancillary`` (the ancillary feedback between
            solves, :mod:`drake_etnmpc.nmpc.ancillary`).
        robust: override of ``[nmpc] robust`` (the robust variant: estimator, offset-free
            prediction, trigger on the estimate, feedback between solves; docs/robust.md).
        progress: show a progress bar on stderr.
        progress_label: the progress bar's label (default ``"<scenario> <controller>"``).
        log_period: logger sample period (s); a multiple of the controllers'
            period, so logging adds no integration steps.
        nmpc: a ``PayloadNmpc`` to reuse across runs (saves build time).
        meshcat: a ``pydrake.geometry.Meshcat`` to draw the team in while it is simulated
            (:class:`~drake_etnmpc.analysis.live_view.LiveView`, 30 frames per simulated second).
        realtime_rate: the simulator's target real-time rate (``Simulator.set_target_realtime_rate``);
            0 runs as fast as it can.

    Returns:
        :class:`~drake_etnmpc.analysis.results.SimulationResult`.
    """
    scenario = prepare_scenario(scenario, solver=solver, trigger=trigger, ancillary=ancillary, robust=robust)
    if duration is None:
        duration = scenario.simulation.duration
    if not (isinstance(duration, (int, float)) and np.isfinite(duration) and duration > 0):
        raise ScenarioError(f"duration {duration!r}: must be a positive number of seconds")
    label = progress_label or f"{scenario.name} {controller}"
    bar = _progress_bar(duration, f"{label}: building the diagram") if progress else None
    try:
        diagram = build_diagram(scenario, controller, log_period=log_period, nmpc=nmpc)
    except BaseException:
        if bar is not None:
            bar.close()
        raise
    simulator = make_simulator(diagram, scenario)
    simulator.set_target_realtime_rate(realtime_rate)
    context = simulator.get_mutable_context()
    view = LiveView(meshcat, diagram, scenario, duration) if meshcat is not None else None

    stopped_because = None
    if bar is not None:  # the simulation starts: the bar's label and clock too
        bar.set_description_str(label, refresh=False)
        bar.reset(total=round(duration, 3))
    wall0 = time.perf_counter()
    try:
        with _sigint_deferred() as interrupted:
            simulator.set_monitor(_monitor(diagram, interrupted, bar, view))
            status = simulator.AdvanceTo(duration)
            if status.reason() == SimulatorStatus.ReturnReason.kReachedTerminationCondition or interrupted():
                raise KeyboardInterrupt
    except KeyboardInterrupt:
        stopped_because = "interrupted"
    except RuntimeError as e:  # e.g. an integrator failure: keep what was computed
        stopped_because = f"simulation error: {first_line(e)}"
    except Exception as e:  # a bug somewhere in the loop: still keep what was computed
        stopped_because = f"internal error: {type(e).__name__}: {first_line(e)}"
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - wall0
    try:
        log_final_sample(diagram, context)
    except Exception:  # noqa: BLE001 - the loop already stopped on this error; keep the logs as they are
        if stopped_because is None:
            raise

    traj = collect_trajectory(diagram, context, scenario)
    ctrl = payload_controller_of(diagram)
    plant = diagram.GetSubsystemByName("plant")
    plant_context = plant.GetMyContextFromRoot(context)
    # The plant's own event counters, exact (the log's slack_events sees only its 64 Hz samples).
    extra = {"completed": stopped_because is None, "stopped_because": stopped_because,
             "internal_error": bool(stopped_because and stopped_because.startswith("internal error")),
             "cable_slack_events_exact": plant.slack_count(plant_context),
             "cable_jerks": plant.impulse_count(plant_context)}
    solves = []
    solver_name = None
    if controller in NMPC_CONTROLLERS:
        solver_name = scenario.nmpc.solver
        stats = ctrl.get_statistics(ctrl.GetMyContextFromRoot(context))
        solves = stats["solves"]
        traj["solve_t"] = np.array([s["t"] for s in solves], dtype=float)
        traj["solve_time_s"] = np.array([s["solve_time_s"] for s in solves], dtype=float)
        traj["horizon"] = np.array([s["horizon"] for s in solves], dtype=int)
        traj["solve_success"] = np.array([s["success"] for s in solves], dtype=bool)
        traj["solve_cause"] = np.array([s["cause"] for s in solves], dtype="U16")
        traj["solve_constrained"] = np.array([s["constrained"] for s in solves], dtype=bool)
        extra.update(
            nmpc_failures=int(stats["nmpc_failures"]),
            messages_sent=int(stats["messages_sent"]),
            messages_resent=int(stats.get("messages_resent", 0)),
            floats_sent=int(stats.get("floats_sent", 0)),
            trigger={"mode": "event" if controller == "etnmpc" else "periodic", "preset": scenario.trigger.preset,
                     "alpha": scenario.trigger.alpha, "beta": scenario.trigger.beta,
                     "sigma": scenario.trigger.sigma, "epsilon": scenario.trigger.epsilon,
                     "weights": list(scenario.trigger.weights), "ancillary": scenario.trigger.ancillary,
                     "constrained_sqp_iterations": scenario.trigger.constrained_sqp_iterations,
                     "ancillary_q_scale": scenario.trigger.ancillary_q_scale,
                     "robust_q_scale": scenario.trigger.robust_q_scale,
                     "kappa": scenario.trigger.kappa, "sigma_waiver": scenario.trigger.sigma_waiver},
            trigger_checks=int(stats.get("trigger_checks", 0)),
            ancillary_corrections=int(stats.get("ancillary_corrections", 0)),
            ancillary_max_correction_n=float(stats.get("ancillary_max_correction_n", 0.0)),
            ancillary_limited=int(stats.get("ancillary_limited", 0)),
            trigger_causes={c: int(np.sum(traj["solve_cause"] == c)) for c in ("first", "forced", "threshold", "periodic")},
            injected_solver_failures=int(sum(1 for s in solves if not s["success"] and (
                str(s["status"]).startswith("injected failure") or str(s["status"]).startswith("time limit")))),
        )
        extra["robust"] = robust_metrics(scenario, traj, stats) if scenario.nmpc.robust else None
        if diagram.HasSubsystemNamed("plan_channel"):
            channel = diagram.GetSubsystemByName("plan_channel")
            sent = [s["t"] for s in solves if s["success"]] + list(stats.get("message_times", ()))
            t_end = float(traj["t"][-1]) if traj["t"].size else 0.0
            extra.update(channel.message_fates(sent, t_end))
    summary = compute_summary(scenario, traj, controller=controller, solver=solver_name, wall_time_s=wall, extra=extra)
    return SimulationResult(scenario=scenario, summary=summary, trajectory=traj, solves=solves)


def log_final_sample(diagram, context) -> None:
    """A last logger sample at the context's time when the periodic samples end before it (a
    run stopped early, a duration off the log period's grid): the loggers log on forced publish."""
    log = diagram_loggers(diagram)["payload_state"].FindLog(context)
    if log.num_samples() == 0 or log.sample_times()[-1] < context.get_time():
        diagram.ForcedPublish(context)


def collect_trajectory(diagram, context, scenario: Scenario) -> dict:
    """The logged signals as the trajectory.npz arrays (DESIGN.md section 5)."""
    logs = diagram_loggers(diagram)
    n = scenario.n_quads

    def data(name):
        lg = logs[name]
        log = lg.FindLog(context)
        return log.sample_times(), log.data().T

    # Every logger has the same samples, except after an error inside a publish (the run
    # stopped part-way through the loggers): then keep the samples all of them have.
    T = min(lg.FindLog(context).num_samples() for lg in logs.values())
    t, payload = data("payload_state")
    t, payload = t[:T], payload[:T]

    def aligned(name):
        _, d = data(name)
        return d[:T]

    traj = {
        "t": t,
        "payload_state": payload,
        "payload_reference": aligned("payload_reference"),
        "quad_state": np.stack([aligned(f"quad_{i}_state") for i in range(n)], axis=1),
        "cable_tension": aligned("cable_tensions"),
        "quad_command": aligned("applied_commands").reshape(T, n, 4),
        "quad_command_raw": np.stack([aligned(f"quad_{i}_command") for i in range(n)], axis=1),
        "wrench": aligned("wrench"),
        "payload_disturbance": aligned("payload_disturbance"),
    }
    if "payload_state_measured" in logs:
        traj["payload_state_measured"] = aligned("payload_state_measured")
    for name in ("payload_estimate", "estimate_std", "disturbance_estimate", "external_wrench_estimate"):
        if name in logs:
            traj[name] = aligned(name)
    return traj
