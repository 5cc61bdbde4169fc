"""State layouts: the rigid body's ``[p, q, v, Ω]`` and the team's ``[payload, quad_0, ...]``;
the sizes of a quadrotor command and a payload wrench.

DESIGN.md section 1: ``p`` (3, world, m), ``q`` (4, unit quaternion ``[w, x, y, z]``, body to
world), ``v`` (3, world, m/s), ``Ω`` (3, body, rad/s). The one home of these sizes and slices.
"""
from __future__ import annotations

import numpy as np

__all__ = ["RIGID_BODY_STATE_SIZE", "P_SLICE", "Q_SLICE", "V_SLICE", "W_SLICE", "PAYLOAD_SLICE",
           "body_slice", "quad_slice", "plant_state_size", "split_state", "QUAD_COMMAND_SIZE", "WRENCH_SIZE"]

#: Size of one rigid-body state block.
RIGID_BODY_STATE_SIZE = 13
#: Slices of the blocks inside one rigid-body state ``[p, q, v, Ω]``.
P_SLICE = slice(0, 3)
Q_SLICE = slice(3, 7)
V_SLICE = slice(7, 10)
W_SLICE = slice(10, 13)
#: The payload block of the team's state.
PAYLOAD_SLICE = slice(0, 13)


def body_slice(k: int) -> slice:
    """Slice of rigid body ``k`` in the team state (0 = payload, 1 + i = quad i)."""
    return slice(RIGID_BODY_STATE_SIZE * k, RIGID_BODY_STATE_SIZE * (k + 1))


def quad_slice(i: int) -> slice:
    """Slice of quadrotor ``i``'s 13-vector in the team state."""
    return body_slice(1 + i)


def plant_state_size(n_quads: int) -> int:
    """Length of the team state, ``13 (1 + N)``."""
    return RIGID_BODY_STATE_SIZE * (1 + n_quads)


def split_state(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Views ``(payload (13,), quads (N, 13))`` of a team state (no copy)."""
    x = np.asarray(x)
    return x[:RIGID_BODY_STATE_SIZE], x[RIGID_BODY_STATE_SIZE:].reshape(-1, RIGID_BODY_STATE_SIZE)

#: Size of a quadrotor command ``[f (N), Mx, My, Mz (N m, body)]``.
QUAD_COMMAND_SIZE = 4
#: Size of a payload wrench ``[F (N, world), M (N m, payload body)]``.
WRENCH_SIZE = 6
