"""The payload NMPC's front end, :class:`PayloadNmpc` (paper section III-B, DESIGN.md 3.1).

It plans the payload's motion over a horizon of ``H`` steps of ``dt`` and returns a
:class:`~drake_etnmpc.nmpc.plan.Plan`: it samples the reference, builds the warm start, updates
the cached program of the horizon (:mod:`~drake_etnmpc.nmpc.nlp` for SNOPT and IPOPT,
:mod:`~drake_etnmpc.nmpc.sqp` for OSQP) and runs it. It is not a Drake system; the
event-triggered system calls it through :class:`~drake_etnmpc.nmpc.interface.NmpcInterface`.
docs/nmpc.md describes the problem, the solvers and the measured numbers.
"""
from __future__ import annotations

import math
import time

import numpy as np

from drake_etnmpc.config.params import SOLVERS, NmpcParams
from drake_etnmpc.config.scenario import Scenario
from drake_etnmpc.control.reference import make_reference
from drake_etnmpc.core.rotations import quat_normalize
from drake_etnmpc.core.state import P_SLICE, Q_SLICE, RIGID_BODY_STATE_SIZE as NX, V_SLICE
from drake_etnmpc.nmpc.cable_lag import CableLag
from drake_etnmpc.nmpc.interface import NmpcInterface, SolveRequest
from drake_etnmpc.nmpc.model import PayloadModel
from drake_etnmpc.nmpc.nlp import NlpProgram
from drake_etnmpc.nmpc.plan import Plan, wrench_reference
from drake_etnmpc.nmpc.sqp import SqpProgram
from drake_etnmpc.nmpc.transcription import ProgramBase, ProgramOptions, input_rate_weights

__all__ = ["PayloadNmpc"]


class PayloadNmpc(NmpcInterface):
    """NMPC of the payload pose with the wrench and null-space coefficients as inputs.

    Args:
        scenario: the scenario; uses ``system``, ``reference``, ``nmpc``
            (:class:`~drake_etnmpc.config.params.NmpcParams`) and ``obstacles``.
        solver: ``"snopt"``, ``"ipopt"`` or ``"osqp"`` (SQP); default
            ``scenario.nmpc.solver``.
        horizon: the largest horizon (steps); default ``scenario.nmpc.horizon``.
        wrench_bounds: optional ``(lower (6,), upper (6,))`` bounds on
            ``[F, M]`` at every stage.
        solver_options: extra options for the solver (names as the solver
            spells them), overriding the defaults (``nlp.nlp_solver_options``,
            ``sqp.osqp_options``).

    Attributes:
        n_lambda: ``3N - 6``.
        max_horizon: the largest horizon.
        dt: step (s).
        model: the prediction model (:class:`~drake_etnmpc.nmpc.model.PayloadModel`).
        last_plan: the last returned :class:`Plan` (or None).

    The event-triggered system calls :meth:`solve_request`; direct callers use :meth:`solve`.
    """

    def __init__(self, scenario: Scenario, *, solver: str | None = None, horizon: int | None = None,
                 wrench_bounds=None, solver_options: dict | None = None):
        self.scenario = scenario
        self.params: NmpcParams = scenario.nmpc
        self.solver = (solver or self.params.solver).lower()
        if self.solver not in SOLVERS:
            raise ValueError(f"solver {solver!r}: must be one of {', '.join(SOLVERS)}")
        self.max_horizon = int(horizon if horizon is not None else self.params.horizon)
        if self.max_horizon < 1:
            raise ValueError(f"horizon {horizon}: must be at least 1")
        self.dt = float(self.params.dt)
        self.model = PayloadModel(scenario.system, self.params, scenario.obstacles)
        self.n_lambda = self.model.n_lambda
        self.n_inputs = self.model.nu
        self.wrench_bounds = wrench_bounds
        #: Input delay (s) of the lower layer (``NmpcParams.input_delay``), and the whole
        #: stages of it that a caller can commit (``u_committed``).
        self.input_delay = float(self.params.input_delay)
        #: How late a plan reaches the team (``Scenario.plan_arrival_delay``), and its whole
        #: stages, of which a request commits every channel (they run on the plans sent before).
        self.arrival_delay = float(scenario.plan_arrival_delay)
        self.arrival_stages = int(math.floor(self.arrival_delay / self.dt + 1e-9))
        self.committed_stages = int(math.floor((self.input_delay + self.arrival_delay) / self.dt + 1e-9))
        #: Input channels (nu, bool) the lower layer realises with that delay: the horizontal
        #: force, the yaw moment and λ (cable tilt); F_z, M_x, M_y (tension magnitudes) are
        #: realised at once.
        self.delayed_channels = np.ones(self.n_inputs, dtype=bool)
        self.delayed_channels[[2, 3, 4]] = False
        #: Cable-lag model of F_x, F_y (:class:`CableLag`), or None (``cable_lag_wn = 0``).
        self.cable_lag = (CableLag(self.params.cable_lag_wn, self.params.cable_lag_zeta, self.model.mass,
                                   self.params.cable_lag_tau) if self.params.cable_lag_wn > 0.0 else None)
        self.extra_options = dict(solver_options or {})
        #: What every program of this NMPC takes of it.
        self.program_options = ProgramOptions(
            params=self.params, rate_weights=input_rate_weights(self.params, self.n_lambda),
            delayed_channels=self.delayed_channels, committed_stages=self.committed_stages,
            arrival_stages=self.arrival_stages,
            wrench_bounds=wrench_bounds, cable_lag=self.cable_lag, solver_options=self.extra_options)
        self.reference = make_reference(scenario.reference)
        self._programs: dict[int, ProgramBase] = {}
        self.build_time_s: dict[int, float] = {}
        self.last_plan: Plan | None = None
        self._warm_plan: Plan | None = None  # the last successful plan (warm starts)

    # ---- programs ---------------------------------------------------------------

    def program(self, horizon: int) -> ProgramBase:
        """The (cached) program of ``horizon`` steps, built on first use."""
        prog = self._programs.get(horizon)
        if prog is None:
            t0 = time.perf_counter()
            if self.solver == "osqp":
                prog = SqpProgram(self.model, self.program_options, horizon)
            else:
                prog = NlpProgram(self.model, self.program_options, horizon, self.solver)
            self._programs[horizon] = prog
            self.build_time_s[horizon] = time.perf_counter() - t0
        return prog

    def build(self, horizons=None) -> None:
        """Build the programs of ``horizons`` now (default ``horizon_min ... max_horizon``), so
        that an event-triggered loop never pays a build inside a solve."""
        if horizons is None:
            horizons = range(min(self.params.horizon_min, self.max_horizon), self.max_horizon + 1)
        for h in horizons:
            self.program(int(h))

    # ---- solve ------------------------------------------------------------------

    def references(self, t: float, horizon: int):
        """Reference states (H+1, 13) and wrenches (H, 6) at ``t + k dt``."""
        ts = t + self.dt * np.arange(horizon + 1)
        ref = self.reference.evaluate_many(ts)
        Xref = ref.state()
        Uref = wrench_reference(self.scenario.system, ref)[:-1]
        if self.cable_lag is not None:
            # The command whose lagged response is the reference force: to first order the
            # reference force one group delay ahead (the lag's DC group delay).
            lead = self.cable_lag.group_delay
            Uref[:, :2] = wrench_reference(self.scenario.system, self.reference.evaluate_many(ts[:-1] + lead))[:, :2]
        return Xref, Uref

    def reference_admissible(self, t: float, horizon: int | None = None) -> bool:
        """Whether the reference over ``[t, t + H dt]`` satisfies this NMPC's constraints.

        The reference states with the reference wrenches and ``λ = 0`` (the team in its
        nominal formation around the reference pose) are checked against the stage rows
        (tension, separation and quadrotor-obstacle bounds of stages ``0 .. H-1``) and the
        payload's obstacle clearance (``X_1 .. X_H``), the rows :meth:`solve` imposes.
        The ET-NMPC's horizon rule uses it: a terminal region around a reference that
        leaves the constraint set (a reference through an obstacle) is not admissible, so
        the horizon must not shrink there (:func:`~drake_etnmpc.nmpc.trigger.next_horizon`).

        Args:
            t: start time (s).
            horizon: stages to look ahead (default ``max_horizon``).

        Returns:
            True when every row holds (within 1e-9).
        """
        H = self.max_horizon if horizon is None else int(horizon)
        m = self.model
        Xref, Uref = self.references(t, H)
        U = np.concatenate([Uref, np.zeros((H, m.nu - Uref.shape[1]))], axis=1)
        g = m.stage(Xref[:-1, P_SLICE], Xref[:-1, Q_SLICE], U, jac=False)
        tol = 1e-9
        if np.any(g < m.stage_lb - tol) or np.any(g > m.stage_ub + tol):
            return False
        if m.n_obs and np.any(m.payload_clearance(Xref[1:, P_SLICE], jac=False) < m.obs_rho - tol):
            return False
        return True

    def warm_start(self, t: float, x0: np.ndarray, horizon: int, Xref: np.ndarray, Uref: np.ndarray):
        """Initial guess ``(X (H+1, 13), U (H, nu), cold)``: the last *successful* plan shifted
        to ``t`` (up to and including its end), else (``cold``) the reference wrench rolled
        out from ``x0``.

        A failed plan is never a warm start: the iterate of a real-time iteration that did
        not reach feasibility can be far from any solution, and starting the next solve
        there made failures cascade in the closed loop.
        """
        H = horizon
        nu = self.n_inputs
        X = np.empty((H + 1, NX))
        U = np.empty((H, nu))
        plan = self._warm_plan
        dt = self.dt
        # A plan that has just run out (t at its end: the ET-NMPC's forced trigger under the lag
        # model) still gives the predicted state now; beyond it the rollout is the same as cold,
        # but the solve stays a real-time iteration (1 QP instead of a converged SQP).
        usable = plan is not None and -1e-9 <= t - plan.t0 <= plan.horizon * dt + 1e-9
        if not usable:
            X[:] = Xref
            U[:, :6] = Uref
            U[:, 6:] = 0.0
            X[0] = x0
            for k in range(H):  # roll the reference wrench out from x0
                X[k + 1] = self.model.step(X[k], U[k])[0]
            return X, U, True
        # The previous plan, sampled at t + k dt (exact for whole-step shifts), then the
        # reference wrench (and the last λ) rolled out beyond its end.
        t_end = plan.t0 + plan.horizon * dt
        n_keep = min(H, int(math.floor((t_end - t) / dt + 1e-9)))
        ks = np.arange(n_keep + 1)
        X[: n_keep + 1] = plan.states_at(t + ks * dt)
        U[:n_keep] = plan.inputs_at(t + ks[:-1] * dt)
        lam = plan.inputs[-1, 6:]
        if np.dot(X[0, Q_SLICE], x0[Q_SLICE]) < 0:
            X[: n_keep + 1, Q_SLICE] *= -1.0
        for k in range(n_keep, H):
            U[k, :6] = Uref[k]
            U[k, 6:] = lam
            X[k + 1] = self.model.step(X[k], U[k])[0]
        X[0] = x0
        return X, U, False

    def _roll_translation(self, X: np.ndarray, U: np.ndarray, y0: np.ndarray | None = None) -> None:
        """Make the warm start satisfy the (linear, exact) translational dynamics from ``X[0]``
        under ``U`` (and the cable lag from ``y0``), in place, so that every point on a step
        from it does too."""
        h = self.dt
        m = self.model
        a = (U[:, :3] + m.force_offset if m.has_offset else U[:, :3]) / m.mass - np.array([0.0, 0.0, m.g])
        v = X[0, V_SLICE] + h * np.cumsum(a, axis=0)
        X[1:, V_SLICE] = v
        vk = np.vstack([X[0, V_SLICE], v[:-1]])
        X[1:, P_SLICE] = X[0, P_SLICE] + np.cumsum(h * vk + 0.5 * h * h * a, axis=0)
        if self.cable_lag is not None and y0 is not None:
            pv0 = np.stack([X[0, :2], X[0, 7:9]], axis=1)  # (axis, [p, v])
            pv, _ = self.cable_lag.roll(pv0, y0, U[:, :2], h)
            X[1:, 0:2] = pv[1:, :, 0]
            X[1:, 7:9] = pv[1:, :, 1]
            if m.has_offset:  # the disturbance force acts directly (superposed on the lag's response)
                tk = h * np.arange(1, U.shape[0] + 1)[:, None]
                X[1:, 0:2] += 0.5 * tk * tk * m.force_offset[:2] / m.mass
                X[1:, 7:9] += tk * m.force_offset[:2] / m.mass

    def lag_state(self, y0=None, u_prev=None) -> np.ndarray | None:
        """The lag state ``y0`` (``cable_lag.size``,) a solve starts from: ``y0`` when given, else the rest
        state under ``u_prev``'s F_x, F_y (None without a lag model)."""
        if self.cable_lag is None:
            return None
        if y0 is not None:
            y0 = np.asarray(y0, dtype=float).ravel()
            if y0.shape != (self.cable_lag.size,) or not np.all(np.isfinite(y0)):
                raise ValueError(f"lag_state: {y0.size} values, {self.cable_lag.size} finite expected "
                                 "(see CableLag)")
            return y0
        return self.cable_lag.steady(np.zeros(2) if u_prev is None else np.asarray(u_prev, dtype=float)[:2])

    def applied_input(self, t: float, Uref: np.ndarray | None = None) -> np.ndarray:
        """The input (nu,) assumed applied just before ``t`` when ``solve`` gets no ``u_prev``:
        the last returned plan's input at ``t - dt/2`` when that plan started before ``t``,
        else the reference wrench at ``t`` with ``λ = 0``."""
        plan = self.last_plan
        if plan is not None and plan.t0 < t - 1e-9:
            return np.asarray(plan.input_at(t - 0.5 * self.dt), dtype=float)
        if Uref is None:
            Uref = self.references(t, 1)[1]
        return np.concatenate([Uref[0], np.zeros(self.n_lambda)])

    def solve(self, t: float, x0, horizon: int | None = None, *, converge: bool = False,
              u_prev=None, u_committed=None, lag_state=None, sqp_iterations: int | None = None,
              disturbance=None) -> Plan:
        """Solve the OCP from state ``x0`` at time ``t``.

        Args:
            t: current time (s); the reference is sampled at ``t + k dt``.
            x0: measured payload state (13,).
            horizon: steps, ``1 ≤ horizon ≤ max_horizon`` (default the maximum).
            converge: SQP only: iterate QPs until the step is below
                ``sqp_tolerance`` (up to ``max_iterations``) instead of
                ``sqp_iterations`` QPs.
            sqp_iterations: SQP only: the real-time iteration's QPs for this
                solve (default ``NmpcParams.sqp_iterations``); SNOPT and IPOPT
                ignore it.
            u_prev: the input ``[F, M, λ]`` (nu, or 6 with ``λ = 0``) applied just
                before ``t``, the reference of the rate term of ``U_0``; default
                :meth:`applied_input`.
            u_committed: inputs (at least ``d``, nu or 6 columns) already sent to
                the lower layer, which it realises over the first ``d =
                min(committed_stages, horizon - 1)`` stages: the delayed channels of
                ``U_0 .. U_(d-1)`` (every channel of the first ``arrival_stages``) are fixed
                to them. Default None: those stages are free (the plain OCP).
            lag_state: with a cable-lag model (``cable_lag_wn > 0``), the lag state
                (:class:`CableLag`, ``[f_x, f_y, f'_x, f'_y, ...]``) of the horizontal force
                the payload receives at ``t``; default: at rest under ``u_prev``.
            disturbance: the estimated disturbance wrench ``[F_d world, M_d body]`` (6,), held
                over the horizon (offset-free prediction, docs/robust.md): the model's input is
                the cable wrench plus it, and the input cost pulls towards the reference wrench
                minus it. Default None: none (the paper's model).

        Returns:
            A :class:`Plan`; ``success`` is False (and ``status`` says why)
            when the solver failed, hit a limit or left a constraint violated.
        """
        t_start = time.perf_counter()
        H = self.max_horizon if horizon is None else int(horizon)
        if not 1 <= H <= self.max_horizon:
            raise ValueError(f"horizon {horizon}: must be in 1..{self.max_horizon}")
        if sqp_iterations is not None and int(sqp_iterations) < 1:
            raise ValueError(f"sqp_iterations = {sqp_iterations}: must be at least 1")
        x0 = np.asarray(x0, dtype=float).copy()
        Xref, Uref = self.references(t, H)
        d = np.zeros(6)
        if disturbance is not None:
            d = np.asarray(disturbance, dtype=float).ravel()
            if d.shape != (6,) or not np.all(np.isfinite(d)):
                raise ValueError(f"disturbance: {d.size} values, 6 finite expected ([F_d, M_d])")
            Uref = Uref - d
        self.model.set_disturbance(d)
        if u_prev is None:
            u_prev = self.applied_input(t, Uref)
        u_prev = np.asarray(u_prev, dtype=float).ravel()
        if u_prev.size == 6:
            u_prev = np.concatenate([u_prev, np.zeros(self.n_lambda)])
        if u_prev.size != self.n_inputs or not np.all(np.isfinite(u_prev)):
            raise ValueError(f"u_prev: {u_prev.size} finite values needed, {self.n_inputs} expected")
        if x0.shape != (NX,) or not np.all(np.isfinite(x0)):
            X = np.repeat(Xref[:1], H + 1, axis=0)
            U = np.zeros((H, self.n_inputs))
            return self._plan(t, X, U, H, float("nan"), False, "invalid initial state", 0, t_start, float("nan"),
                              u_prev)
        x0[Q_SLICE] = quat_normalize(x0[Q_SLICE])
        Xg, Ug, cold = self.warm_start(t, x0, H, Xref, Uref)
        prog = self.program(H)
        committed = None
        if u_committed is not None and prog.d > 0:
            committed = np.atleast_2d(np.asarray(u_committed, dtype=float))
            if committed.shape[1] == 6:
                committed = np.concatenate([committed, np.zeros((committed.shape[0], self.n_lambda))], axis=1)
            if committed.shape[0] < prog.d or committed.shape[1] != self.n_inputs or not np.all(np.isfinite(committed)):
                raise ValueError(f"u_committed: shape {committed.shape}, ({prog.d}, {self.n_inputs}) finite expected")
            committed = committed[: prog.d]
            Ug[: prog.d][prog.fix_mask] = committed[prog.fix_mask]
        y0 = self.lag_state(lag_state, u_prev)
        self._roll_translation(Xg, Ug, y0)
        try:
            prog.set_x0(x0)
            prog.set_lag(y0)
            prog.set_force_offset(d[:3])
            prog.set_committed(committed)
            prog.set_relaxed(0 if committed is None else prog.d)
            prog.update_costs(Xref, Uref, u_prev)
            z0 = np.concatenate([Xg.ravel(), Ug.ravel()])
            tol = self.feasibility_tolerance
            if self.solver == "osqp":
                p = self.params
                if converge or cold:  # a cold start has nothing to iterate in real time from
                    z, ok, status, n_it, viol = prog.solve(z0, 1, p.max_iterations, True, self.sqp_tolerance,
                                                           self.feasibility_tolerance)
                else:
                    tol = self.rti_tolerance
                    n_qp = int(sqp_iterations) if sqp_iterations is not None else p.sqp_iterations
                    z, ok, status, n_it, viol = prog.solve(z0, n_qp, n_qp + self.sqp_extra_qps, False,
                                                           self.sqp_tolerance, self.rti_tolerance)
                    if not ok or viol is None or not np.isfinite(viol) or viol > tol:
                        # The full-step iterations did not reach a feasible point (x0 far from
                        # the warm start, active bounds): the globalised SQP (merit line
                        # search, constraint curvature) from the better of the two points.
                        v0 = prog.violation(z0)
                        start = z if (ok and viol is not None and np.isfinite(viol) and viol < v0) else z0
                        z, ok, status2, n2, viol = prog.solve(start, 1, self.sqp_fallback_qps, True,
                                                              self.sqp_fallback_step, self.rti_tolerance)
                        status = f"{status}; globalised: {status2}"
                        n_it += n2
            else:
                z, ok, status, n_it, viol = prog.solve(z0, self.params.max_iterations)
            if not np.all(np.isfinite(z)):
                z, ok, status, viol = z0, False, status + "; non-finite solution, warm start returned", None
            if viol is None:
                viol = prog.violation(z)
            if ok and viol > tol:
                ok = False
                status += f"; constraint violation {viol:.2e} > {tol:.0e}"
            cost = prog.cost(z)
        except Exception as e:  # never let solver trouble reach the simulation
            z, ok, status, n_it = np.concatenate([Xg.ravel(), Ug.ravel()]), False, f"error: {e}", 0
            viol, cost = float("nan"), float("nan")
            prog = None
        nx = (H + 1) * NX
        X = z[:nx].reshape(H + 1, NX)
        U = z[nx:].reshape(H, self.n_inputs)
        return self._plan(t, X, U, H, cost, ok, status, n_it, t_start, viol, u_prev)

    def solve_request(self, request: SolveRequest) -> Plan:
        """:meth:`solve` for a request of the event-triggered system."""
        return self.solve(request.t, request.x0, request.horizon, u_prev=request.u_prev,
                          u_committed=request.u_committed, lag_state=request.lag_state,
                          sqp_iterations=request.sqp_iterations, disturbance=request.disturbance)

    #: Largest constraint violation of a successful NLP / converged SQP solution.
    feasibility_tolerance = 1e-4
    #: Largest nonlinear-constraint violation accepted after the real-time iterations.
    rti_tolerance = 1e-4
    #: SQP convergence: largest step (max-norm) of the last QP.
    sqp_tolerance = 1e-6
    #: Real-time iteration: extra QPs allowed when the violation exceeds ``rti_tolerance``.
    sqp_extra_qps = 4
    #: Real-time iteration that stays infeasible: QP budget and step tolerance of the
    #: globalised SQP it falls back to.
    sqp_fallback_qps = 30
    sqp_fallback_step = 1e-4

    def _plan(self, t, X, U, H, cost, ok, status, n_it, t_start, viol, u_prev=None) -> Plan:
        plan = Plan(t0=float(t), dt=self.dt, states=X.copy(), inputs=U.copy(), horizon=H, cost=cost,
                    success=bool(ok), status=status, iterations=int(n_it),
                    solve_time_s=time.perf_counter() - t_start, solver=self.solver, max_violation=viol,
                    u_prev=None if u_prev is None else np.array(u_prev, dtype=float))
        if np.all(np.isfinite(plan.states)) and np.all(np.isfinite(plan.inputs)):
            self.last_plan = plan
            if plan.success:
                self._warm_plan = plan
        return plan

    def reset(self) -> None:
        """Forget the last plan (the next solve starts from the reference)."""
        self.last_plan = None
        self._warm_plan = None
