"""Payload reference trajectories: circle, smoothed rectangle, hover.

Every reference gives, at time ``t``, the payload's desired position and its
first three derivatives (velocity, acceleration, jerk), attitude (level, fixed
yaw, so the body rates and accelerations are zero) and a 13-vector
``[p, q, v, Ω]`` in the plant's state layout. ``evaluate_many`` is the batched
form used by the NMPC over a horizon.

* ``circle``: ``c + r (cos ωt, sin ωt)`` at constant height, ``ω = 2π / period``;
  it starts at ``c + (r, 0)``.
* ``rectangle``: the paper's rectangle (``size = [a, b]``, default 2 m × 1 m)
  traversed at constant speed once per period, its corners smoothed by keeping
  the first 12 harmonics of the path's Fourier series with Lanczos σ-factors.
  The result is smooth (all derivatives analytic), passes within a few cm of
  the sides and rounds each corner with a radius of about 0.1 m. It starts near
  the middle of the side ``x = c_x + a/2``.
* ``hover``: constant at ``(c, height)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rotations import quat_from_yaw
from .scenario import ReferenceParams

__all__ = ["RefSample", "Reference", "make_reference"]


@dataclass
class RefSample:
    """Reference values at one time or (with leading axis) at many."""

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    quaternion: np.ndarray
    omega: np.ndarray  # body rates
    alpha: np.ndarray  # body angular accelerations

    def state(self) -> np.ndarray:
        """``[p, q, v, Ω]`` (13,) or (T, 13)."""
        return np.concatenate([self.position, self.quaternion, self.velocity, self.omega], axis=-1)


class Reference:
    """A payload reference; ``evaluate(t)`` or ``evaluate_many(ts)``."""

    def __init__(self, params: ReferenceParams):
        self.params = params
        self._q = quat_from_yaw(params.yaw)
        self._c = np.array([params.center[0], params.center[1], params.height], dtype=float)
        if params.kind == "rectangle":
            self._setup_rectangle()

    # The derivative of order k of the translational path, batched over t (T,).
    def _derivatives(self, t: np.ndarray) -> list[np.ndarray]:
        p = self.params
        T = t.shape[0]
        zero = np.zeros((T, 3))
        if p.kind == "hover":
            return [np.broadcast_to(self._c, (T, 3)).copy(), zero, zero.copy(), zero.copy()]
        w = 2.0 * np.pi / p.period
        if p.kind == "circle":
            c, s = np.cos(w * t), np.sin(w * t)
            r = p.radius
            out = []
            for k in range(4):
                # d^k/dt^k (cos, sin) = w^k (cos, sin) rotated by k*90 degrees.
                ck, sk = [(c, s), (-s, c), (-c, -s), (s, -c)][k]
                v = np.zeros((T, 3))
                v[:, 0] = r * w**k * ck
                v[:, 1] = r * w**k * sk
                out.append(v)
            out[0] += self._c
            return out
        # rectangle: truncated Fourier series, coefficients a_h, b_h (H, 2).
        h = self._harm  # (H,)
        ph = np.outer(t, w * h)  # (T, H)
        cs, sn = np.cos(ph), np.sin(ph)
        out = []
        for k in range(4):
            f = (w * h) ** k  # (H,)
            # d^k/dt^k of a cos + b sin
            basis = [(cs, sn), (-sn, cs), (-cs, -sn), (sn, -cs)][k]
            xy = (basis[0] * f) @ self._a + (basis[1] * f) @ self._b  # (T, 2)
            v = np.zeros((T, 3))
            v[:, :2] = xy
            out.append(v)
        out[0][:, :2] += self._mean
        out[0][:, 2] = self._c[2]
        return out

    def _setup_rectangle(self, n_samples: int = 2048, n_harmonics: int = 12) -> None:
        p = self.params
        a, b = p.size
        cx, cy = p.center
        # Constant-speed traversal, counter-clockwise, starting mid right side.
        corners = np.array([[a / 2, 0], [a / 2, b / 2], [-a / 2, b / 2], [-a / 2, -b / 2], [a / 2, -b / 2], [a / 2, 0]])
        seg = np.linalg.norm(np.diff(corners, axis=0), axis=1)
        s_knots = np.concatenate([[0], np.cumsum(seg)]) / seg.sum()
        s = np.arange(n_samples) / n_samples
        path = np.stack([np.interp(s, s_knots, corners[:, 0]), np.interp(s, s_knots, corners[:, 1])], axis=1)
        F = np.fft.rfft(path, axis=0) / n_samples
        h = np.arange(1, n_harmonics + 1)
        sigma = np.sinc(h / (n_harmonics + 1))  # Lanczos factors damp Gibbs ringing
        self._harm = h.astype(float)
        self._a = (2.0 * F[1 : n_harmonics + 1].real) * sigma[:, None]
        self._b = (-2.0 * F[1 : n_harmonics + 1].imag) * sigma[:, None]
        self._mean = F[0].real + np.array([cx, cy])

    def evaluate_many(self, ts) -> RefSample:
        t = np.atleast_1d(np.asarray(ts, dtype=float))
        p, v, a, j = self._derivatives(t)
        T = t.shape[0]
        zero = np.zeros((T, 3))
        return RefSample(t, p, v, a, j, np.broadcast_to(self._q, (T, 4)).copy(), zero, zero.copy())

    def evaluate(self, t: float) -> RefSample:
        s = self.evaluate_many([t])
        return RefSample(*(getattr(s, f)[0] for f in ("t", "position", "velocity", "acceleration", "jerk",
                                                        "quaternion", "omega", "alpha")))

    def state(self, t: float) -> np.ndarray:
        return self.evaluate(t).state()


def make_reference(params: ReferenceParams) -> Reference:
    """The reference trajectory described by a scenario's ``[reference]``."""
    return Reference(params)
