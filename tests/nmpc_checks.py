"""Checks of payload NMPC plans that do not use the NMPC's own code (DESIGN.md section 3.1).

The dynamics are re-integrated with a plain 13-state RK4, cable forces come from
``allocation.cable_forces_world`` and rotations from ``rotations.quat_to_rot``. Used by
tests/unit/test_payload_nmpc.py and tests/integration/test_payload_nmpc.py.
"""
from __future__ import annotations

import numpy as np

from drake_etnmpc.control.allocation import allocation_matrices, cable_forces_world
from drake_etnmpc.core.rotations import quat_derivative, quat_to_rot


def rk4_payload(system, x, u, dt):
    """One RK4 step of the payload driven by ``u = [F world, M body, ...]``."""
    m, J = system.payload_mass, system.payload_inertia
    Jinv = np.linalg.inv(J)
    F, M = u[:3], u[3:6]

    def f(x):
        q, w = x[3:7], x[10:13]
        return np.concatenate([x[7:10], quat_derivative(q, w), F / m - [0.0, 0.0, system.gravity],
                               Jinv @ (M - np.cross(w, J @ w))])

    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def quad_positions(system, mats, x, u):
    """Cable forces μ_i (N, 3) and the implied quadrotor positions (N, 3)."""
    R = quat_to_rot(x[3:7])
    mu = cable_forces_world(mats, R, u[:3], u[3:6], u[6:])
    n = mu / np.linalg.norm(mu, axis=1, keepdims=True)
    a = x[:3] + system.attachments @ R.T
    return mu, a + system.cable_lengths[:, None] * n


def clearance(obstacle, p):
    d = np.asarray(p, dtype=float) - np.asarray(obstacle.center)
    if obstacle.kind == "cylinder":
        d = d[..., :2]
    return np.linalg.norm(d, axis=-1)


def plan_violations(scenario, plan, x0):
    """Largest violation of every constraint of ``plan``, computed independently."""
    sysp, nm = scenario.system, scenario.nmpc
    mats = allocation_matrices(sysp.attachments)
    X, U = plan.states, plan.inputs
    out = {"initial_state": float(np.abs(X[0] - x0).max())}
    out["dynamics"] = max(float(np.abs(X[k + 1] - rk4_payload(sysp, X[k], U[k], plan.dt)).max())
                          for k in range(plan.horizon))
    alloc, tension, sep, obst = 0.0, 0.0, 0.0, 0.0
    iu = np.triu_indices(sysp.n_quads, 1)
    for k in range(plan.horizon):
        mu, xq = quad_positions(sysp, mats, X[k], U[k])
        R = quat_to_rot(X[k, 3:7])
        wrench = mats.P @ (mu @ R).ravel()  # Σ RLᵀμ_i and Σ r_i × RLᵀμ_i
        alloc = max(alloc, float(np.abs(wrench - np.concatenate([R.T @ U[k, :3], U[k, 3:6]])).max()))
        t = np.linalg.norm(mu, axis=1)
        tension = max(tension, float(np.max(np.maximum(nm.tension_min - t, t - nm.tension_max))))
        d = np.linalg.norm(xq[:, None] - xq[None], axis=2)[iu]
        sep = max(sep, float(np.max(np.maximum(nm.separation_min - d, d - nm.separation_max))))
        for o in scenario.obstacles:
            rho = o.radius + max(o.margin, nm.obstacle_margin)
            obst = max(obst, float(np.max(rho - clearance(o, xq))))
            obst = max(obst, float(rho - clearance(o, X[k + 1, :3])))
    out.update(allocation=alloc, tension=max(tension, 0.0), separation=max(sep, 0.0), obstacle=max(obst, 0.0))
    return out
