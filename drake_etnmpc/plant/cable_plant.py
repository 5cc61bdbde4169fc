"""The cable-suspended payload plant: N quadrotors carrying one rigid payload (DESIGN.md section 2).

Cable tensions are constraint forces, solved from a small linear complementarity problem
(LCP, :func:`~drake_etnmpc.plant.geometry.solve_lcp`) at every derivative evaluation; a slack
cable that becomes taut jerks (an inelastic impulse: a witness function and an unrestricted
update). State layout: :mod:`drake_etnmpc.core.state`. Simulator settings:
:func:`~drake_etnmpc.plant.simulator.configure_simulator`.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    LeafSystem,
    UnrestrictedUpdateEvent,
    ValueProducer,
    WitnessFunctionDirection,
)

from drake_etnmpc.config.params import SystemParams
from drake_etnmpc.core.rotations import hat
from drake_etnmpc.core.state import Q_SLICE, QUAD_COMMAND_SIZE, RIGID_BODY_STATE_SIZE, WRENCH_SIZE, plant_state_size
from drake_etnmpc.plant import kernel
from drake_etnmpc.plant.batched import HAT, cross_rows, einsum, quat_rates, rotations
from drake_etnmpc.plant.geometry import cable_geometry, hover_commands, hover_state, solve_lcp

if TYPE_CHECKING:
    from drake_etnmpc.config.params import MassChangeParams

__all__ = ["CableSuspendedPayloadPlant"]


class CableSuspendedPayloadPlant(LeafSystem):
    """N quadrotors carrying a rigid payload through N taut-or-slack cables.

    Dynamics of DESIGN.md section 2. Per derivative evaluation the plant

    1. saturates each thrust to ``[thrust_min, thrust_max]``;
    2. computes the free (tension-less) accelerations of every body;
    3. solves the tension LCP ``t ≥ 0, w = G t − b ≥ 0, tᵀw = 0`` over the
       taut cables (slack cables carry zero tension), where ``b_i`` makes the
       length error ``e_i = |d_i| − l_i`` obey ``ë_i + 2ζω ė_i + ω² e_i = 0``
       whenever the cable pulls (Baumgarte stabilisation on the length error
       and on the stretch rate ``ė_i = n_iᵀ ḋ_i``);
    4. applies ``+t_i n_i`` at ``a_i`` on the payload and ``−t_i n_i`` on
       quadrotor i.

    ``G`` is the symmetric positive definite matrix of DESIGN.md section 2;
    the plant divides ``C̈ = b − A t`` by ``|d_i|`` and works with ``e_i``
    directly, which is the same LCP. :func:`solve_lcp` solves it (fast path:
    the unconstrained solve when every tension comes out non-negative;
    otherwise exact principal pivoting).

    Taut and slack (hysteresis, one mode flag per cable in discrete state):

    * a *slack* cable becomes taut where ``|d_i| − l_i`` crosses 0 from
      below (negative then non-negative; the plant's one witness, ``cable_mode_change``,
      is the smallest of every cable's margin to its next mode change). Its unrestricted update applies the inelastic jerk
      (:meth:`apply_cable_impulse`: the velocity-level LCP on ``G`` over the
      taut cables, so that afterwards none stretches and total linear
      momentum is unchanged) and marks the cable taut;
    * a *taut* cable becomes slack where ``|d_i| − l_i`` falls below
      ``−slack_tolerance`` (default 1e-5 m; an
      update that only changes the flag). While its tension is zero (LCP
      ``w_i > 0``) it may shorten inside that band without an event;
    * inside a derivative evaluation a taut cable stays in the LCP down to
      ``|d_i| − l_i ≥ −1e-3 m`` (so the stage states of an explicit
      Runge-Kutta step, which leave the constraint manifold by ~h² v²/l, do
      not switch its tension off), and a slack cable stretched beyond
      1e-4 m (an event missed by an integrator without witness isolation)
      is treated as taut.

    The flags are set from the state by an initialisation event (taut when
    ``|d_i| − l_i ≥ −slack_tolerance``), which also applies the jerk so that
    the initial velocities stretch no taut cable; it runs in
    ``Simulator.Initialize()``, from the default state (``initial_state``) or from
    one set before. Witness isolation needs ``context.SetAccuracy(...)`` unless
    the integrator runs in fixed-step mode; :func:`~drake_etnmpc.plant.simulator.configure_simulator`
    sets it.

    Quaternions: normalised inside the derivative, plus a term
    ``−k (|q|² − 1) q`` (k = 1 /s) that pulls the state's norm back to one;
    renormalised at every cable event; output ports carry unit quaternions.

    Choices (defaults, constructor keywords): Baumgarte ``ω = 20 rad/s``,
    ``ζ = 1`` (critically damped; fast against the 3-6 rad/s pendulum modes,
    the eigenvalues −ω of the stabilised constraint stay well inside the
    stability region of RK2/RK3 up to steps of 0.05 s); slack tolerance
    ``1e-5 m``; ``initial_state`` (13 (1 + N)), the default continuous state, so that a
    diagram's default context starts the run (default: hover at the origin).

    Speed: unless a taut cable's tension would come out negative (the LCP's pivoting), the
    derivative is :func:`~drake_etnmpc.plant.kernel.taut_dynamics`, the same equations
    compiled (about 20 times faster at N = 4), slack cables included; the pivoting case
    takes the numpy code, which stays the reference. ``compiled=False``: numpy only.

    .. pydrake_system::

        name: CableSuspendedPayloadPlant
        input_ports:
        - quad_0_command
        - ...
        - quad_{N-1}_command
        - payload_disturbance
        output_ports:
        - payload_state
        - quad_0_state
        - ...
        - quad_{N-1}_state
        - cable_tensions
        - applied_commands
        - cable_impulse

    Ports:
        quad_i_command (4): ``[f (N), Mx, My, Mz (N m, body)]``; the thrust
            is saturated inside the plant. Must be connected.
        payload_disturbance (6): ``[F world (N), M body (N m)]`` on the
            payload; zero when not connected.
        payload_state (13), quad_i_state (13): ``[p (m), q wxyz, v world
            (m/s), Ω body (rad/s)]``; state only, no direct feedthrough.
        cable_tensions (N): tensions (N) at the current state and inputs.
        applied_commands (4N): the commands after thrust saturation,
            ``[quad_0 (4), quad_1 (4), ...]``.
        cable_impulse (6): the cables' impulse on the payload of the jerks so far,
            ``[Σ Λ_i n_i (world, N s), Σ r_i × R_Lᵀ Λ_i n_i (body, N m s)]``: what a tension
            sensor integrates over a jerk, which ``cable_tensions`` (the force between jerks)
            does not carry.

    State: continuous ``[payload (13), quad_0 (13), ..., quad_{N-1} (13)]``
    (default ``initial_state``, else :func:`~drake_etnmpc.plant.geometry.hover_state`
    at the origin); discrete ``[taut flags (N),
    slack-to-taut event count, taut-to-slack event count, cable impulse (6)]`` (read with
    :meth:`cable_taut_flags`, :meth:`impulse_count`, :meth:`slack_count`, the ``cable_impulse`` port).

    Fault hook: ``mass_change`` (a
    :class:`~drake_etnmpc.config.params.MassChangeParams`) scales the payload's mass
    and inertia from ``mass_change.time`` on. It is a scheduled parameter, a
    function of the context time (no state, no event): both parameter sets are
    precomputed and the derivative picks one, velocities stay continuous (the
    added mass moves with the payload). With the project's fixed steps at the
    controller period a change time on that grid falls on a step boundary.
    Without ``mass_change`` the derivative path is the one without the hook.
    """

    QUAT_NORM_GAIN = 1.0
    #: A taut cable stays in the tension LCP down to this length error (m).
    TAUT_BAND = 1e-3
    #: A slack cable stretched beyond this (m) is treated as taut.
    MISSED_EVENT_STRETCH = 1e-4
    #: At a cable event, slack cables this close to taut (m) turn taut too.
    JOIN_BAND = 1e-6

    def __init__(self, system: SystemParams, *, baumgarte_omega: float = 20.0, baumgarte_zeta: float = 1.0,
                 slack_tolerance: float = 1e-5, mass_change: "MassChangeParams | None" = None,
                 compiled: bool = True, initial_state: np.ndarray | None = None):
        super().__init__()
        self.system = system
        n = system.n_quads
        self._n = n
        self._mL = float(system.payload_mass)
        self._JL = np.asarray(system.payload_inertia, dtype=float).copy()
        self._JL_inv = np.linalg.inv(self._JL)
        self._mq = float(system.quad_mass)
        self._Jq = np.asarray(system.quad_inertia, dtype=float).copy()
        self._r = np.asarray(system.attachments, dtype=float).copy()
        self._l = np.asarray(system.cable_lengths, dtype=float).copy()
        self._g_vec = np.array([0.0, 0.0, -float(system.gravity)])
        self._f_min = float(system.thrust_min)
        self._f_max = float(system.thrust_max)
        self._G_diag = np.eye(n) / self._mq
        self._J_all = np.concatenate((self._JL[None], np.repeat(self._Jq[None], n, axis=0)))
        self._Jinv_all = np.linalg.inv(self._J_all)
        self._Minv6 = np.zeros((6, 6))
        self._Minv6[:3, :3] = np.eye(3) / self._mL
        self._Minv6[3:, 3:] = self._JL_inv
        # Payload parameter sets (mass, J_all, J_all⁻¹, 6x6 inverse mass): [0] nominal,
        # [1] after the scheduled mass change, if any.
        self._payload_sets = [(self._mL, self._J_all, self._Jinv_all, self._Minv6)]
        self.mass_change = mass_change if (mass_change is not None and mass_change.active) else None
        if self.mass_change is not None:
            mL1 = self._mL * float(self.mass_change.mass_factor)
            J1 = np.concatenate((self._JL[None] * float(self.mass_change.inertia_factor), self._J_all[1:]))
            Minv1 = np.zeros((6, 6))
            Minv1[:3, :3] = np.eye(3) / mL1
            Minv1[3:, 3:] = np.linalg.inv(J1[0])
            self._payload_sets.append((mL1, J1, np.linalg.inv(J1), Minv1))
        self._hat_r = hat(self._r)
        self._kp = float(baumgarte_omega) ** 2
        self._kd = 2.0 * float(baumgarte_zeta) * float(baumgarte_omega)
        self.slack_tolerance = float(slack_tolerance)
        self._zero6 = np.zeros(WRENCH_SIZE)
        # The compiled fast path of the derivative (all cables pulling), compiled or loaded
        # from numba's cache here, not inside the first simulation step.
        self._kernel = None
        if compiled:
            self._kernel = kernel.taut_dynamics
            # Its arguments after the payload set (see kernel.taut_dynamics).
            self._kernel_params = (self._r, self._l, self._g_vec, self._mq, self._f_min, self._f_max, self._kd,
                                   self._kp, self.QUAT_NORM_GAIN, self.TAUT_BAND,
                                   self.MISSED_EVENT_STRETCH)
            self._dynamics(hover_state(system), hover_commands(system), self._zero6, np.ones(n, dtype=bool))
            self._length_errors(hover_state(system))
            kernel.normalise_quaternions(hover_state(system).reshape(-1, RIGID_BODY_STATE_SIZE))
            flags = np.ones(n + 2)
            flags.flags.writeable = False  # as the discrete state's value() arrives
            kernel.state_mode_margin(hover_state(system), self._r, self._l, flags, 1e-5)

        x0 = hover_state(system) if initial_state is None else np.array(initial_state, dtype=float)
        if x0.shape != (plant_state_size(n),):
            raise ValueError(f"initial_state has shape {x0.shape}: the team's state has {plant_state_size(n)} entries")
        self.DeclareContinuousState(BasicVector(x0))
        self.DeclareDiscreteState(np.concatenate((np.ones(n), np.zeros(2 + WRENCH_SIZE))))
        self._impulse = slice(n + 2, n + 2 + WRENCH_SIZE)

        self.command_ports = [self.DeclareVectorInputPort(f"quad_{i}_command", QUAD_COMMAND_SIZE) for i in range(n)]
        self.disturbance_port = self.DeclareVectorInputPort("payload_disturbance", WRENCH_SIZE)

        xc = {self.xc_ticket()}
        # Cached per context (continuous state only): every body's state with a
        # unit quaternion, (1 + N, 13); the state output ports read rows of it.
        self._body_states_cache = self.DeclareCacheEntry(
            "normalised_body_states", ValueProducer(
                allocate=lambda: AbstractValue.Make(np.zeros((1 + n, RIGID_BODY_STATE_SIZE))),
                calc=lambda context, value: value.set_value(self._normalised_bodies(context))),
            xc)
        self.payload_state_port = self.DeclareVectorOutputPort(
            "payload_state", RIGID_BODY_STATE_SIZE, self.CalcPayloadState,
            prerequisites_of_calc={self._body_states_cache.ticket()})
        self.quad_state_ports = [
            self.DeclareVectorOutputPort(
                f"quad_{i}_state", RIGID_BODY_STATE_SIZE,
                lambda context, output, i=i: self.CalcQuadState(context, output, i),
                prerequisites_of_calc={self._body_states_cache.ticket()})
            for i in range(n)
        ]
        self.cable_tensions_port = self.DeclareVectorOutputPort("cable_tensions", n, self.CalcCableTensions)
        self.applied_commands_port = self.DeclareVectorOutputPort(
            "applied_commands", QUAD_COMMAND_SIZE * n, self.CalcAppliedCommands,
            prerequisites_of_calc={self.all_input_ports_ticket()})
        self.cable_impulse_port = self.DeclareVectorOutputPort(
            "cable_impulse", WRENCH_SIZE,
            lambda context, output: output.SetFromVector(context.get_discrete_state_vector().value()[self._impulse]),
            prerequisites_of_calc={self.xd_ticket()})

        # Cached per context (inputs and the plant's discrete state): the commands (N, 4), the
        # disturbance (6) and the taut flags (N), read once per step for the RK2 step's two
        # derivative evaluations and the loggers' outputs (they change only at discrete updates).
        self._inputs_cache = self.DeclareCacheEntry(
            "inputs", ValueProducer(allocate=lambda: AbstractValue.Make((None, None, None)),
                                    calc=lambda context, value: value.set_value(self._read_inputs(context))),
            {self.all_input_ports_ticket(), self.xd_ticket()})
        # The derivative and the cable_tensions output compute the dynamics each: in a
        # simulation they are never evaluated in the same context (the loggers read the
        # tensions at a step's end, before the commands of the next step's start), and Drake
        # caches the derivative itself, so a cache entry of our own only cost a callback.
        # One witness for every cable: the smallest margin to a mode change, per cable
        # -(|d_i| - l_i) while slack (taut at 0) and |d_i| - l_i + slack_tolerance while taut,
        # falling through 0. Its crossings and their isolation are the per-cable witnesses'
        # (each cable's margin crosses where its own witness would), for one Python call per
        # evaluation instead of N (docs/speed.md).
        self._margin_cache = self.DeclareCacheEntry(
            "cable_mode_margin", ValueProducer(
                allocate=lambda: AbstractValue.Make(0.0),
                calc=lambda context, value: value.set_value(self._mode_margin(context))),
            {self.xc_ticket(), self.xd_ticket()})
        self._witness = self.MakeWitnessFunction(
            "cable_mode_change", WitnessFunctionDirection.kPositiveThenNonPositive,
            lambda context: self._margin_cache.Eval(context), UnrestrictedUpdateEvent(self._on_cable_event))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._on_initialize)

    # ------------------------------------------------------------------ outputs

    def _normalised_bodies(self, context) -> np.ndarray:
        S = context.get_continuous_state_vector().CopyToVector().reshape(-1, RIGID_BODY_STATE_SIZE)
        if self._kernel is not None:
            kernel.normalise_quaternions(S)
            return S
        q = S[:, Q_SLICE]
        # The sum of squares written out left to right, as the kernel sums it: a BLAS dot product
        # (q @ q) sums in an order of its own on some processors (AVX-512), so not bit for bit.
        q /= np.sqrt(((q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1]) + q[:, 2] * q[:, 2]) + q[:, 3] * q[:, 3])[:, None]
        return S

    def CalcPayloadState(self, context, output):
        output.SetFromVector(self._body_states_cache.Eval(context)[0])

    def CalcQuadState(self, context, output, i: int):
        output.SetFromVector(self._body_states_cache.Eval(context)[1 + i])

    def CalcCableTensions(self, context, output):
        output.SetFromVector(self._context_dynamics(context)[1])

    def CalcAppliedCommands(self, context, output):
        U = self._inputs_cache.Eval(context)[0].copy()
        U[:, 0] = np.minimum(np.maximum(U[:, 0], self._f_min), self._f_max)  # np.clip's values, cheaper
        output.SetFromVector(U.ravel())

    # ------------------------------------------------------------------ discrete state

    def cable_taut_flags(self, context) -> np.ndarray:
        """The cables' taut flags (N,) bool in this plant's context."""
        return context.get_discrete_state_vector().CopyToVector()[: self._n] > 0.5

    def impulse_count(self, context) -> int:
        """Number of slack-to-taut events (cable jerks) so far."""
        return int(context.get_discrete_state_vector().GetAtIndex(self._n))

    def slack_count(self, context) -> int:
        """Number of taut-to-slack events so far."""
        return int(context.get_discrete_state_vector().GetAtIndex(self._n + 1))

    def payload_phase(self, context) -> int:
        """0 before the scheduled payload mass change, 1 from its time on (always 0 without one)."""
        if self.mass_change is None:
            return 0
        return int(context.get_time() >= self.mass_change.time)

    def payload_mass(self, context) -> float:
        """The payload mass (kg) the plant simulates at the context's time."""
        return self._payload_sets[self.payload_phase(context)][0]

    # ------------------------------------------------------------------ dynamics

    def _read_inputs(self, context):
        """The commands (N, 4), the disturbance (6) and the taut flags (N,) bool of the context."""
        U = np.array([p.Eval(context) for p in self.command_ports])
        if self.disturbance_port.HasValue(context):
            w = self.disturbance_port.Eval(context)
        else:
            w = self._zero6
        flags = context.get_discrete_state_vector().CopyToVector()[: self._n] > 0.5
        return U, w, flags

    def _read(self, context):
        """The state, commands, disturbance and taut flags of the context (the arrays of the
        inputs cache: not to be modified)."""
        return (context.get_continuous_state_vector().CopyToVector(), *self._inputs_cache.Eval(context))

    def _context_dynamics(self, context):
        """:meth:`_dynamics` of the context's state, inputs, flags and payload phase."""
        if self.mass_change is None:
            return self._dynamics(*self._read(context))
        return self._dynamics(*self._read(context), self.payload_phase(context))

    def DoCalcTimeDerivatives(self, context, derivatives):
        derivatives.SetFromVector(self._context_dynamics(context)[0])

    def _dynamics(self, x: np.ndarray, U: np.ndarray, wrench: np.ndarray, flags: np.ndarray, phase: int = 0):
        """``(ẋ, tensions, saturated thrusts)`` of state x, commands U (N,4), disturbance (6), taut flags (N).

        ``phase`` selects the payload parameters (see :meth:`payload_phase`). The compiled
        :func:`~drake_etnmpc.plant.kernel.taut_dynamics` (unless the plant was built with
        ``compiled=False``) wherever no taut cable's tension comes out negative; otherwise,
        and as the reference, :meth:`_dynamics_numpy` (the exact LCP).
        """
        if self._kernel is not None:
            x = np.ascontiguousarray(x, dtype=float)
            xdot, t, f = np.empty(x.shape[0]), np.empty(self._n), np.empty(self._n)
            if self._kernel(x, np.ascontiguousarray(U, dtype=float), np.ascontiguousarray(wrench, dtype=float),
                            *self._payload_sets[phase], *self._kernel_params,
                            np.ascontiguousarray(flags, dtype=np.bool_), xdot, t, f):
                return xdot, t, f
        return self._dynamics_numpy(x, U, wrench, flags, phase)

    def _dynamics_numpy(self, x: np.ndarray, U: np.ndarray, wrench: np.ndarray, flags: np.ndarray, phase: int = 0):
        """:meth:`_dynamics` in numpy, every case (slack cables: the exact LCP).

        Written as a fixed, short sequence of batched numpy calls (no loop over
        cables; DESIGN.md section 6): rotations, quaternion rates and cross
        products are matrix products with constant tensors.
        """
        mL, J_all, Jinv_all, Minv6 = self._payload_sets[phase]
        S = x.reshape(-1, RIGID_BODY_STATE_SIZE)
        quats = S[:, 3:7]
        nq2 = einsum("ij,ij->i", quats, quats)
        qn = quats / np.sqrt(nq2)[:, None]
        R = rotations(qn)
        RL = R[0]
        V = S[:, 7:10]
        W = S[:, 10:13]
        # Free angular accelerations of every body: J α = M − Ω × J Ω.
        M = np.empty_like(W)
        M[0] = wrench[3:]
        M[1:] = U[:, 1:]
        alpha0 = einsum("kij,kj->ki", Jinv_all, M - cross_rows(W, einsum("kij,kj->ki", J_all, W)))
        # hat(ω_L) and hat(α_L,free) in world coordinates.
        H = (np.array((W[0], alpha0[0])) @ RL.T) @ HAT
        Oh = H[0].reshape(3, 3)
        Ah = H[1].reshape(3, 3)
        # Cable kinematics (as in cable_geometry).
        rW = self._r @ RL.T
        d = S[1:, 0:3] - S[0, 0:3] - rW
        dist = np.sqrt(einsum("ij,ij->i", d, d))
        n = d / dist[:, None]
        ddot = V[1:] - V[0] - rW @ Oh.T
        sdot = einsum("ij,ij->i", n, ddot)
        err = dist - self._l
        # Free linear accelerations: payload, quadrotors, attachment points.
        f = np.minimum(np.maximum(U[:, 0], self._f_min), self._f_max)
        aL0 = wrench[:3] / mL + self._g_vec
        aq0 = (f / self._mq)[:, None] * R[1:, :, 2] + self._g_vec
        acc_a0 = aL0 + rW @ (Ah + Oh @ Oh).T
        # Tension LCP on the taut cables: G t − b ≥ 0 with b making ë + kd ė + kp e = 0.
        b = (einsum("ij,ij->i", n, aq0 - acc_a0)
             + (einsum("ij,ij->i", ddot, ddot) - sdot * sdot) / dist + self._kd * sdot + self._kp * err)
        Jc = np.concatenate((n, einsum("nij,nj->ni", self._hat_r, n @ RL)), axis=1)  # rows [n_i, ρ_i]
        JM = Jc @ Minv6
        G = JM @ Jc.T + self._G_diag
        taut = (flags & (err >= -self.TAUT_BAND)) | (err > self.MISSED_EVENT_STRETCH)
        if taut.all():
            t = solve_lcp(G, b)
        else:
            t = np.zeros(self._n)
            if taut.any():
                t[taut] = solve_lcp(G[np.ix_(taut, taut)], b[taut])
        gen = t @ JM  # [payload linear acc. (world), angular acc. (body)] from the cables
        xdot = np.empty_like(S)
        xdot[:, 0:3] = V
        xdot[:, 3:7] = quat_rates(qn, W) - (self.QUAT_NORM_GAIN * (nq2 - 1.0))[:, None] * qn
        xdot[0, 7:10] = aL0 + gen[:3]
        xdot[1:, 7:10] = aq0 - (t / self._mq)[:, None] * n
        xdot[0, 10:13] = alpha0[0] + gen[3:]
        xdot[1:, 10:13] = alpha0[1:]
        return xdot.ravel(), t, f

    def _length_errors(self, x: np.ndarray) -> np.ndarray:
        if self._kernel is not None:
            out = np.empty(self._n)
            kernel.length_errors(np.ascontiguousarray(x, dtype=float), self._r, self._l, out)
            return out
        return self._length_errors_numpy(x)

    def _length_errors_numpy(self, x: np.ndarray) -> np.ndarray:
        RL = rotations(x[None, Q_SLICE] / np.sqrt(x[Q_SLICE] @ x[Q_SLICE]))[0]
        d = x[RIGID_BODY_STATE_SIZE:].reshape(-1, RIGID_BODY_STATE_SIZE)[:, 0:3] - x[0:3] - self._r @ RL.T
        return np.sqrt(einsum("ij,ij->i", d, d)) - self._l

    # ------------------------------------------------------------------ taut <-> slack

    def DoGetWitnessFunctions(self, context):
        return [self._witness]

    def _mode_margin(self, context) -> float:
        """The witness value: the smallest of the cables' margins (see ``__init__``)."""
        x = context.get_continuous_state_vector().CopyToVector()
        flags = context.get_discrete_state_vector().value()
        if self._kernel is not None:
            return kernel.state_mode_margin(x, self._r, self._l, flags, self.slack_tolerance)
        err = self._length_errors_numpy(x)
        taut = flags[: self._n] > 0.5
        return float(np.min(np.where(taut, err + self.slack_tolerance, -err)))

    def _on_initialize(self, context, state):
        x = context.get_continuous_state_vector().CopyToVector()
        disc = context.get_discrete_state_vector().CopyToVector()
        flags = self._length_errors(x) >= -self.slack_tolerance
        disc[: self._n] = flags
        x, disc[self._impulse] = self._jerk(x, flags, self.payload_phase(context))
        state.get_mutable_continuous_state().SetFromVector(x)
        state.get_mutable_discrete_state().get_mutable_vector(0).SetFromVector(disc)

    def _on_cable_event(self, context, event, state):
        # Several witnesses may trigger together; Drake then calls this once per
        # event with the same context, and every call writes the same result.
        x = context.get_continuous_state_vector().CopyToVector()
        disc = context.get_discrete_state_vector().CopyToVector()
        old = disc[: self._n] > 0.5
        err = self._length_errors(x)
        new = np.where(old, err > -self.slack_tolerance, err >= -self.JOIN_BAND)
        if (new & ~old).any():
            x, impulse = self._jerk(x, new, self.payload_phase(context))
            disc[self._impulse] += impulse
            disc[self._n] += 1.0
        if (old & ~new).any():
            disc[self._n + 1] += 1.0
        disc[: self._n] = new
        state.get_mutable_continuous_state().SetFromVector(x)
        state.get_mutable_discrete_state().get_mutable_vector(0).SetFromVector(disc)

    def apply_cable_impulse(self, x: np.ndarray, taut: np.ndarray | None = None, *, phase: int = 0) -> np.ndarray:
        """The team state after the inelastic cable jerk (only velocities change).

        The ``taut`` cables (default: those with ``|d_i| − l_i ≥ −1e-6`` m)
        take impulses ``Λ ≥ 0`` from the velocity-level LCP on ``G`` so that
        afterwards none stretches: ``ṡ⁺ = ṡ − GΛ ≤ 0``, ``Λᵀ ṡ⁺ = 0``. The
        impulses act in pairs (``+Λ_i n_i`` on the payload at ``a_i``,
        ``−Λ_i n_i`` on quadrotor i), so total linear momentum is unchanged.
        Quaternions are renormalised.

        Args:
            x: team state (13 (1 + N)).
            taut: (N,) bool, the cables that take part.
            phase: payload parameter set (:meth:`payload_phase`).

        Returns:
            The new team state.
        """
        return self._jerk(x, taut, phase)[0]

    def _jerk(self, x: np.ndarray, taut: np.ndarray | None, phase: int) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`apply_cable_impulse`'s state and the cables' impulse on the payload (6, the
        ``cable_impulse`` port's frames)."""
        x = np.array(x, dtype=float)
        S = x.reshape(-1, RIGID_BODY_STATE_SIZE)
        S[:, 3:7] /= np.sqrt(np.einsum("ij,ij->i", S[:, 3:7], S[:, 3:7]))[:, None]
        geo = cable_geometry(self.system, x)
        if taut is None:
            taut = geo.length_error >= -self.JOIN_BAND
        taut = np.asarray(taut, dtype=bool)
        if not taut.any():
            return x, np.zeros(WRENCH_SIZE)
        n = geo.n[taut]
        Jc = np.concatenate((n, np.einsum("nij,nj->ni", self._hat_r[taut], n @ geo.R_L)), axis=1)
        JM = Jc @ self._payload_sets[phase][3]
        lam = solve_lcp(JM @ Jc.T + np.eye(n.shape[0]) / self._mq, geo.stretch_rate[taut])
        gen = lam @ JM
        S[0, 7:10] += gen[:3]
        S[0, 10:13] += gen[3:]
        S[1:, 7:10][taut] -= (lam / self._mq)[:, None] * n
        return x, lam @ Jc
