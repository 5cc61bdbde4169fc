"""Cable geometry, the tension LCP, the team's momentum and energy, and hover (DESIGN.md section 2).

Functions of a team state ``[payload, quad_0, ..., quad_{N-1}]`` (each ``[p, q, v, Ω]``,
:mod:`drake_etnmpc.core.state`) and of the team's :class:`~drake_etnmpc.config.params.SystemParams`;
:class:`~drake_etnmpc.plant.cable_plant.CableSuspendedPayloadPlant` and the tests use them.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from drake_etnmpc.config.params import SystemParams
from drake_etnmpc.core.rotations import cross, quat_to_rot
from drake_etnmpc.core.state import P_SLICE, Q_SLICE, V_SLICE, W_SLICE, plant_state_size, split_state

__all__ = ["CableGeometry", "cable_geometry", "solve_lcp", "team_momentum", "team_energy", "hover_commands",
           "hover_state"]


class CableGeometry(NamedTuple):
    """Cable kinematics of one team state (world frame, SI units).

    Attributes:
        R_L: (3, 3) payload attitude.
        r_world: (N, 3) lever arms ``R_L r_i`` (m).
        a: (N, 3) attachment points ``a_i = x_L + R_L r_i`` (m).
        d: (N, 3) ``d_i = x_i − a_i`` (m).
        n: (N, 3) unit ``n_i = d_i/|d_i|`` (attachment up to quadrotor).
        length: (N,) ``|d_i|`` (m).
        a_dot: (N, 3) attachment point velocities (m/s).
        d_dot: (N, 3) ``ḋ_i`` (m/s).
        stretch_rate: (N,) ``d|d_i|/dt = n_iᵀ ḋ_i`` (m/s).
        length_error: (N,) ``|d_i| − l_i`` (m); > 0 over-stretched, < 0 slack.
    """

    R_L: np.ndarray
    r_world: np.ndarray
    a: np.ndarray
    d: np.ndarray
    n: np.ndarray
    length: np.ndarray
    a_dot: np.ndarray
    d_dot: np.ndarray
    stretch_rate: np.ndarray
    length_error: np.ndarray


def cable_geometry(system: SystemParams, x: np.ndarray) -> CableGeometry:
    """Attachment points, cable vectors, directions, lengths and stretch rates.

    Args:
        system: the team's parameters (attachments ``r_i``, lengths ``l_i``).
        x: team state ``[payload, quad_0, ...]`` (13 (1 + N)).

    Returns:
        A :class:`CableGeometry`.
    """
    pay, quads = split_state(np.asarray(x, dtype=float))
    R_L = quat_to_rot(pay[Q_SLICE])
    r_w = system.attachments @ R_L.T
    a = pay[P_SLICE] + r_w
    d = quads[:, P_SLICE] - a
    length = np.sqrt(np.einsum("ij,ij->i", d, d))
    n = d / length[:, None]
    a_dot = pay[V_SLICE] + cross(R_L @ pay[W_SLICE], r_w)
    d_dot = quads[:, V_SLICE] - a_dot
    s_dot = np.einsum("ij,ij->i", n, d_dot)
    return CableGeometry(R_L, r_w, a, d, n, length, a_dot, d_dot, s_dot, length - system.cable_lengths)


def solve_lcp(G: np.ndarray, b: np.ndarray, *, max_pivots: int | None = None) -> np.ndarray:
    """Exact solution of the LCP ``t ≥ 0, w = G t − b ≥ 0, tᵀ w = 0``.

    ``G`` must be a P-matrix (here symmetric positive definite), for which the
    LCP has exactly one solution. Fast path: the unconstrained solve
    ``G t = b``; when every entry is non-negative that is the answer (the
    common case of all cables pulling). Otherwise Murty's least-index
    principal pivoting method, started from the positive set of the fast
    path; it terminates finitely for every P-matrix and each pivot costs one
    small dense solve. A pivot count above ``max_pivots`` (default ``4 + 2^N``
    capped at 1000) raises ``RuntimeError`` (not seen in practice).

    Used instead of Drake's ``MobyLcpSolver`` (reachable only through a
    ``MathematicalProgram`` in pydrake 1.51) because it is 3-7x faster in the
    common case of a derivative evaluation, every cable pulling (figures in
    ``docs/tuning.md``).

    Args:
        G: (k, k) symmetric positive definite.
        b: (k,).

    Returns:
        t (k,), with exact zeros where the complementary ``w_i > 0``.
    """
    t = np.linalg.solve(G, b)
    if t.min() >= 0.0:
        return t
    k = b.shape[0]
    tol = 1e-12 * (np.abs(b).max() + 1e-300)
    active = t > 0.0
    limit = max_pivots if max_pivots is not None else min(1000, 4 + 2**k)
    for _ in range(limit):
        t = np.zeros(k)
        if active.any():
            t[active] = np.linalg.solve(G[np.ix_(active, active)], b[active])
        w = G @ t - b
        bad = np.flatnonzero((active & (t < -tol)) | (~active & (w < -tol)))
        if bad.size == 0:
            t[~active] = 0.0
            return np.maximum(t, 0.0)
        j = bad[0]
        active[j] = not active[j]
    raise RuntimeError(f"solve_lcp: no solution after {limit} pivots (G not a P-matrix?)")


def team_momentum(system: SystemParams, x: np.ndarray) -> np.ndarray:
    """Total linear momentum (3,) of payload and quadrotors (kg m/s)."""
    pay, quads = split_state(np.asarray(x, dtype=float))
    return system.payload_mass * pay[V_SLICE] + system.quad_mass * quads[:, V_SLICE].sum(axis=0)


def team_energy(system: SystemParams, x: np.ndarray) -> float:
    """Kinetic plus gravitational potential energy of the team (J)."""
    pay, quads = split_state(np.asarray(x, dtype=float))
    g = system.gravity
    vL, wL = pay[V_SLICE], pay[W_SLICE]
    Vq, Wq = quads[:, V_SLICE], quads[:, W_SLICE]
    kin = 0.5 * system.payload_mass * vL @ vL + 0.5 * wL @ system.payload_inertia @ wL
    kin += 0.5 * system.quad_mass * np.sum(Vq * Vq) + 0.5 * np.einsum("ij,jk,ik->", Wq, system.quad_inertia, Wq)
    pot = g * (system.payload_mass * pay[2] + system.quad_mass * quads[:, 2].sum())
    return float(kin + pot)


def hover_commands(system: SystemParams) -> np.ndarray:
    """Exact hover commands of the team, (N, 4) rows ``[f_i, 0, 0, 0]``.

    ``f_i = m_i g + t_i`` with ``t_i = system.hover_tensions()``: with level
    quadrotors, vertical cables and a level payload at rest this is an
    equilibrium of :class:`CableSuspendedPayloadPlant`.

    Args:
        system: the team's physical parameters.

    Returns:
        (N, 4) commands, thrust in N and body moments in N m.
    """
    out = np.zeros((system.n_quads, 4))
    out[:, 0] = system.quad_mass * system.gravity + system.hover_tensions()
    return out


def hover_state(system: SystemParams, position=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Team state at rest: payload level at ``position``, cables vertical, taut.

    Quadrotors level at ``a_i + l_i e3``. With :func:`hover_commands` this is
    an equilibrium of :class:`CableSuspendedPayloadPlant`.
    """
    n = system.n_quads
    x = np.zeros(plant_state_size(n))
    pay, quads = split_state(x)
    pay[P_SLICE] = position
    pay[3] = 1.0
    quads[:, P_SLICE] = np.asarray(position, dtype=float) + system.attachments
    quads[:, 2] += system.cable_lengths
    quads[:, 3] = 1.0
    return x
