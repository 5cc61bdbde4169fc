"""The cable-lag model of the horizontal force the cable layer realises (docs/nmpc.md, "Cable lag").

An alternative to the pure input delay: the payload receives a linear lag of the commanded
horizontal force, identified from closed-loop runs on the cable plant.
"""
from __future__ import annotations

import numpy as np

__all__ = ["CableLag"]


class CableLag:
    """Linear lag model of the horizontal force realised by the cable layer.

    Per horizontal axis the force the payload receives, ``f``, follows the
    commanded ``u`` (zero-order hold) through
    ``f = ω² / ((s² + 2 ζ ω s + ω²)(τ s + 1)) u``: the cable-direction loop
    (``NmpcParams.cable_lag_wn``, ``cable_lag_zeta``) behind a first-order
    lag (``cable_lag_tau``; none when 0). The lag state per axis is
    ``[f, f', g]`` (``g`` the first-order stage, omitted when ``τ = 0``) and the
    lag state of both axes is stored state-major, ``y = [f_x, f_y, f'_x, f'_y,
    (g_x, g_y)]``. Everything here is exact for piecewise constant ``u``
    (matrix exponentials).

    Per axis the payload's ``(p, v)`` and the lag form the linear system
    ``s = (p, v, lag)``, ``ṗ = v``, ``v̇ = f / m``; over a step ``h``
    ``s⁺ = Φ s + Γ u`` (:meth:`matrices`).
    """

    def __init__(self, wn: float, zeta: float, mass: float, tau: float = 0.0):
        self.wn, self.zeta, self.mass, self.tau = float(wn), float(zeta), float(mass), float(tau)
        self.n = n = 3 if self.tau > 0.0 else 2  # lag states per axis
        w2 = self.wn * self.wn
        A = np.zeros((3 + n, 3 + n))  # [p, v, f, f', (g), u]
        A[0, 1] = 1.0
        A[1, 2] = 1.0 / self.mass
        A[2, 3] = 1.0
        A[3, 2], A[3, 3] = -w2, -2.0 * self.zeta * self.wn
        A[3, 4] = w2  # driven by g (n = 3) or directly by u (n = 2)
        if n == 3:
            A[4, 4], A[4, 5] = -1.0 / self.tau, 1.0 / self.tau
        self._A = A
        self._cache: dict[float, tuple] = {}

    @property
    def size(self) -> int:
        """Length of the lag state of both axes."""
        return 2 * self.n

    @property
    def group_delay(self) -> float:
        """Low-frequency group delay (s) of the lag: ``2 ζ / ω + τ``."""
        return 2.0 * self.zeta / self.wn + self.tau

    def matrices(self, h: float):
        """``(Φ (2+n, 2+n), Γ (2+n,))`` of one step ``h`` of ``s = (p, v, lag)``."""
        key = round(float(h), 12)
        out = self._cache.get(key)
        if out is None:
            from scipy.linalg import expm

            E = expm(self._A * h)
            k = 2 + self.n
            out = (E[:k, :k].copy(), E[:k, k].copy())
            self._cache[key] = out
        return out

    def steady(self, u_xy) -> np.ndarray:
        """The lag state at rest under the command ``u_xy`` (2,): ``f = g = u``, ``f' = 0``."""
        u = np.asarray(u_xy, dtype=float)
        Y = np.zeros((self.n, 2))
        Y[0] = u
        if self.n == 3:
            Y[2] = u
        return Y.ravel()

    def propagate(self, y: np.ndarray, u_xy, h: float) -> np.ndarray:
        """The lag state after ``h`` seconds of the constant command ``u_xy`` (2,)."""
        Phi, Gam = self.matrices(h)
        Y = np.asarray(y, dtype=float).reshape(self.n, 2)
        return (Phi[2:, 2:] @ Y + np.outer(Gam[2:], np.asarray(u_xy, dtype=float))).ravel()

    def roll(self, pv0: np.ndarray, y0: np.ndarray, u: np.ndarray, h: float):
        """``(pv (K+1, 2, 2), y (K+1, 2n))``: per axis ``(p, v)`` and the lag state over
        ``K`` steps of the commands ``u`` (K, 2) from ``pv0`` (2 axes, 2) and ``y0``."""
        Phi, Gam = self.matrices(h)
        K = u.shape[0]
        S = np.empty((K + 1, 2 + self.n, 2))
        S[0, :2] = np.asarray(pv0, dtype=float).T
        S[0, 2:] = np.asarray(y0, dtype=float).reshape(self.n, 2)
        for k in range(K):
            S[k + 1] = Phi @ S[k] + np.outer(Gam, u[k])
        return S[:, :2].transpose(0, 2, 1), S[:, 2:].reshape(K + 1, -1)

