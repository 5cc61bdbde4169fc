"""Tension allocation (paper eqs. 35-36, DESIGN.md section 3.3).

The cable forces on the payload, written in the payload frame and stacked as
``m = [R_Lᵀ μ_1; ...; R_Lᵀ μ_N]`` (3N), produce the payload wrench
``[R_Lᵀ F; M] = P m`` with ``P = [I ... I; hat(r_1) ... hat(r_N)]`` (6 × 3N).
Every ``m`` that produces a wrench is ``m = P⁺ [R_Lᵀ F; M] + N_p λ``, with
``P⁺ = Pᵀ (P Pᵀ)⁻¹`` and ``N_p`` an orthonormal basis (3N × (3N − 6)) of the
null space of ``P``; ``λ`` are the null-space coefficients (internal forces
that pull the cables apart without moving the payload).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rotations import hat

__all__ = ["AllocationMatrices", "allocation_matrices", "cable_forces_body", "cable_forces_world"]


@dataclass(frozen=True, eq=False)
class AllocationMatrices:
    """``P`` (6, 3N), ``P_pinv`` (3N, 6) and ``null`` (3N, 3N − 6) for one payload."""

    P: np.ndarray
    P_pinv: np.ndarray
    null: np.ndarray

    @property
    def n_quads(self) -> int:
        return self.P.shape[1] // 3

    @property
    def n_lambda(self) -> int:
        return self.null.shape[1]


def allocation_matrices(attachments: np.ndarray) -> AllocationMatrices:
    """The grasp matrix of the attachment points ``r_i`` (N, 3), its pseudo-inverse and null space."""
    r = np.asarray(attachments, dtype=float)
    n = r.shape[0]
    P = np.zeros((6, 3 * n))
    P[:3] = np.tile(np.eye(3), n)
    P[3:] = np.concatenate(list(hat(r)), axis=1)
    P_pinv = P.T @ np.linalg.inv(P @ P.T)
    _, s, Vt = np.linalg.svd(P)
    rank = int(np.sum(s > 1e-9 * s[0]))
    if rank < 6:
        raise ValueError("attachment points are collinear: the cables cannot produce every payload wrench")
    null = Vt[rank:].T
    return AllocationMatrices(P=P, P_pinv=P_pinv, null=null)


def cable_forces_body(mats: AllocationMatrices, wrench_body: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Cable forces in the payload frame, (..., N, 3), from ``[R_Lᵀ F; M]`` (..., 6) and λ (..., 3N − 6)."""
    m = np.asarray(wrench_body) @ mats.P_pinv.T + np.asarray(lam) @ mats.null.T
    return m.reshape(m.shape[:-1] + (mats.n_quads, 3))


def cable_forces_world(mats: AllocationMatrices, R_L: np.ndarray, F_world: np.ndarray, M_body: np.ndarray,
                       lam: np.ndarray) -> np.ndarray:
    """World-frame cable forces μ_i (N, 3) on the payload for one payload attitude ``R_L``."""
    wb = np.concatenate([R_L.T @ F_world, M_body])
    return cable_forces_body(mats, wb, lam) @ R_L.T
