"""Speed and accuracy benchmark of :class:`~drake_etnmpc.plant.cable_plant.CableSuspendedPayloadPlant`.

:func:`plant_benchmark` simulates the plant alone (no controllers) for a few
team sizes, command patterns and integrator settings and reports the
real-time factor (median over repeats), the derivative cost and the worst
cable length error of the taut cables. ``benchmarks/bench_plant.py`` prints
its result as JSON.

Cases:

* ``hover`` -- exact hover commands from the hover state (an equilibrium:
  says little about accuracy, shows the floor cost);
* ``swing`` -- constant hover commands, the payload starts with 0.36 m/s
  sideways and 0.2 rad/s about z, so it swings under the quadrotors;
* ``swing_zoh256`` -- the same swing under seeded random commands around
  hover held for 1/256 s, as a 256 Hz discrete controller would give
  (the simulator must stop at every update): thrust ± 25 % of each cable's
  hover tension, moments ± 1e-5 N m. (With ± 0.15 N on each of 16
  quadrotors, more than their 0.14 N hover tension, cables slacken and
  jerk ~600 times per simulated second and the simulation slows to about
  1/17 real time: ~14 ms wall per cable event.)

Settings: ``rk3_1e-4`` / ``rk3_1e-3`` (error-controlled RK3, max step
0.05 s), ``rk2_fixed_256`` / ``rk2_fixed_512`` (fixed-step RK2, 1/256 s and
1/512 s). Witness isolation window 1e-5 s in every case (see
:func:`~drake_etnmpc.plant.simulator.configure_simulator`).
"""
from __future__ import annotations

import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from drake_etnmpc.plant.cable_plant import CableSuspendedPayloadPlant
from drake_etnmpc.plant.geometry import cable_geometry, hover_commands, hover_state, solve_lcp
from drake_etnmpc.plant.simulator import configure_simulator
from drake_etnmpc.config.params import polygon_attachments, SystemParams
from drake_etnmpc.config.loading import load_scenario, scenario_from_dict

__all__ = ["plant_benchmark", "team_system", "SETTINGS", "CASES"]

SETTINGS = {
    "rk3_1e-4": dict(integrator="runge_kutta3", accuracy=1e-4),
    "rk3_1e-3": dict(integrator="runge_kutta3", accuracy=1e-3),
    "rk2_fixed_256": dict(integrator="runge_kutta2", fixed_step=1 / 256),
    "rk2_fixed_512": dict(integrator="runge_kutta2", fixed_step=1 / 512),
}
CASES = ("hover", "swing", "swing_zoh256")


def team_system(n_quads: int) -> SystemParams:
    """The paper's team for N = 4; otherwise N attachment points on a 0.35 m circle (payload top, z = 0.2286 m)."""
    if n_quads == 4:
        return load_scenario("paper-circle").system
    pts = polygon_attachments(n_quads, 0.35, 0.2286, phase=np.pi / n_quads)
    return scenario_from_dict({"cables": {"attachments": pts.tolist()}}).system


class _ZohCommands(LeafSystem):
    """Hover plus seeded uniform random commands, one sample per period, one port per quadrotor."""

    def __init__(self, system: SystemParams, seed: int = 0, period: float = 1 / 256,
                 thrust_fraction: float = 0.25, moment: float = 1e-5):
        super().__init__()
        self._rng = np.random.default_rng(seed)
        self._base = hover_commands(system)
        # Thrust noise a fraction of each cable's hover tension, so the cables stay taut
        # (larger noise slackens them hundreds of times a second; see the module docstring).
        amp = np.full_like(self._base, moment)
        amp[:, 0] = thrust_fraction * system.hover_tensions()
        self._amp = amp
        self.DeclareDiscreteState(self._base.ravel())
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        for i in range(system.n_quads):
            self.DeclareVectorOutputPort(
                f"command_{i}", 4,
                lambda c, o, i=i: o.SetFromVector(c.get_discrete_state_vector().value()[4 * i:4 * i + 4]),
                prerequisites_of_calc={self.xd_ticket()})

    def _update(self, context, xd):
        u = self._base + self._rng.uniform(-1.0, 1.0, self._base.shape) * self._amp
        xd.get_mutable_vector().SetFromVector(u.ravel())


def _initial_state(system: SystemParams, case: str) -> np.ndarray:
    x = hover_state(system, (0.0, 0.0, 1.0))
    if case != "hover":
        x[7:10] = [0.3, 0.2, 0.0]
        x[10:13] = [0.0, 0.0, 0.2]
    return x


def _build(system: SystemParams, case: str, seed: int):
    b = DiagramBuilder()
    plant = b.AddNamedSystem("plant", CableSuspendedPayloadPlant(system))
    if case == "swing_zoh256":
        src = b.AddNamedSystem("commands", _ZohCommands(system, seed))
        for i in range(system.n_quads):
            b.Connect(src.get_output_port(i), plant.GetInputPort(f"quad_{i}_command"))
    diagram = b.Build()
    sim = Simulator(diagram)
    root = sim.get_mutable_context()
    pctx = plant.GetMyMutableContextFromRoot(root)
    if case != "swing_zoh256":
        for port, u in zip(plant.command_ports, hover_commands(system)):
            port.FixValue(pctx, u)
    pctx.SetContinuousState(_initial_state(system, case))
    return sim, plant, pctx


def _run(system, case, setting, duration, seed=0, monitor=False):
    sim, plant, pctx = _build(system, case, seed)
    integ = configure_simulator(sim, **SETTINGS[setting])
    worst = [0.0]
    if monitor:
        def check(root):
            c = plant.GetMyContextFromRoot(root)
            taut = plant.cable_taut_flags(c)
            if taut.any():
                err = cable_geometry(system, c.get_continuous_state_vector().CopyToVector()).length_error
                worst[0] = max(worst[0], float(np.abs(err[taut]).max()))
        sim.set_monitor(check)
    sim.Initialize()
    start = time.perf_counter()
    sim.AdvanceTo(duration)
    wall = time.perf_counter() - start
    return dict(wall_s=wall, steps=integ.get_num_steps_taken(), derivative_evaluations=integ.get_num_derivative_evaluations(),
                max_cable_length_error_m=worst[0], impulses=plant.impulse_count(pctx))


def _derivative_cost_us(system: SystemParams, repeats: int = 2000) -> dict:
    """µs per call: the plant's numpy dynamics alone and a full ``EvalTimeDerivatives`` (cache invalidated)."""
    plant = CableSuspendedPayloadPlant(system)
    ctx = plant.CreateDefaultContext()
    for port, u in zip(plant.command_ports, hover_commands(system)):
        port.FixValue(ctx, u)
    x = _initial_state(system, "swing")
    ctx.SetContinuousState(x)
    args = plant._read(ctx)
    start = time.perf_counter()
    for _ in range(repeats):
        plant._dynamics(*args)
    numpy_us = (time.perf_counter() - start) / repeats * 1e6
    start = time.perf_counter()
    for k in range(repeats):
        x[0] = 1e-9 * k  # a new state each call: no cache hit
        ctx.SetContinuousState(x)
    set_us = (time.perf_counter() - start) / repeats * 1e6
    start = time.perf_counter()
    for k in range(repeats):
        x[0] = 1e-9 * k
        ctx.SetContinuousState(x)
        plant.EvalTimeDerivatives(ctx)
    eval_us = (time.perf_counter() - start) / repeats * 1e6 - set_us
    return {"dynamics_numpy_us": numpy_us, "eval_time_derivatives_us": eval_us}


def _lcp_comparison(sizes=(4, 8, 16), repeats: int = 300) -> dict:
    """Our solve_lcp against pydrake's MobyLcpSolver (through MathematicalProgram) on random SPD problems."""
    from pydrake.solvers import MathematicalProgram, MobyLcpSolver

    rng = np.random.default_rng(0)
    moby = MobyLcpSolver()
    out = {}
    for k in sizes:
        A = rng.normal(size=(k, k))
        G = A @ A.T / k + np.eye(k)
        b_pos = G @ rng.uniform(0.5, 1.5, k)  # all tensions positive: the fast path
        b_mix = rng.normal(size=k)  # about half zero: principal pivoting
        row = {}
        for label, b in (("all_taut", b_pos), ("mixed", b_mix)):
            start = time.perf_counter()
            for _ in range(repeats):
                t = solve_lcp(G, b)
            ours = (time.perf_counter() - start) / repeats * 1e6
            start = time.perf_counter()
            for _ in range(repeats // 10):
                prog = MathematicalProgram()
                z = prog.NewContinuousVariables(k)
                prog.AddLinearComplementarityConstraint(G, -b, z)
                res = moby.Solve(prog)
            theirs = (time.perf_counter() - start) / (repeats // 10) * 1e6
            diff = float(np.abs(res.GetSolution(z) - t).max()) if res.is_success() else None
            row[label] = {"solve_lcp_us": ours, "moby_lcp_us": theirs, "max_abs_difference": diff}
        out[str(k)] = row
    return out


def plant_benchmark(n_quads_list=(4, 16), duration: float = 5.0, *, repeats: int = 3,
                    settings=tuple(SETTINGS), cases=CASES) -> dict:
    """Real-time factors, derivative cost and cable length error of the cable plant.

    Args:
        n_quads_list: team sizes (see :func:`team_system`).
        duration: simulated seconds per run.
        repeats: timed runs per (N, case, setting); the median is reported.
        settings: keys of :data:`SETTINGS`.
        cases: entries of :data:`CASES`.

    Returns:
        ``{"duration_s", "repeats", "lcp", "teams": {N: {"derivative": {...},
        "runs": {case: {setting: {realtime_factor, wall_s, steps,
        derivative_evaluations, us_per_derivative_in_simulation,
        max_cable_length_error_m, impulses}}}}}}``. The cable error comes from
        an extra monitored run (the monitor's cost is not in the timings).
    """
    teams = {}
    for n in n_quads_list:
        system = team_system(n)
        runs = {}
        for case in cases:
            runs[case] = {}
            for setting in settings:
                if case == "hover" and setting not in ("rk3_1e-4", "rk2_fixed_256"):
                    continue
                timed = [_run(system, case, setting, duration) for _ in range(repeats)]
                checked = _run(system, case, setting, duration, monitor=True)
                wall = float(np.median([r["wall_s"] for r in timed]))
                r0 = timed[0]
                runs[case][setting] = {
                    "realtime_factor": duration / wall,
                    "wall_s": wall,
                    "steps": r0["steps"],
                    "derivative_evaluations": r0["derivative_evaluations"],
                    "us_per_derivative_in_simulation": wall / max(r0["derivative_evaluations"], 1) * 1e6,
                    "max_cable_length_error_m": checked["max_cable_length_error_m"],
                    "impulses": checked["impulses"],
                }
        teams[str(n)] = {"derivative": _derivative_cost_us(system), "runs": runs}
    return {"duration_s": duration, "repeats": repeats, "lcp": _lcp_comparison(), "teams": teams}
