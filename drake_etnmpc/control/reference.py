"""Payload reference trajectories (circle, smoothed rectangle, hover) and their source system.

Every reference gives, at time ``t``, the payload's desired position and its
first three derivatives (velocity, acceleration, jerk), attitude (level, fixed
yaw, so the body rates and accelerations are zero) and a 13-vector
``[p, q, v, Ω]`` in the plant's state layout. ``evaluate_many`` is the batched
form used by the NMPC over a horizon; ``evaluate``/``state``/``sample`` are the
one-time forms used by the systems at every controller update (plain floats for
the circle and hover, one short numpy sequence for the rectangle: ≈ 3-10 µs
instead of ≈ 20 µs through ``evaluate_many`` on a 1-element array).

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

import math
from dataclasses import dataclass

import numpy as np

from drake_etnmpc.config.params import ReferenceParams
from drake_etnmpc.core.rotations import quat_from_yaw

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
        # Constants of the one-time fast path (``sample``).
        self._qt = tuple(self._q.tolist())
        self._ct = tuple(self._c.tolist())
        if params.kind != "hover":
            w = 2.0 * math.pi / params.period
            self._w = w
            if params.kind == "circle":
                self._rw = tuple(params.radius * w**k for k in range(4))  # r ω^k, as in _derivatives
            else:
                # d^k/dt^k (a cos + b sin) at phases ωh t = (ωh)^k (C_k cos + S_k sin) with
                # (C_k, S_k) = (a, b), (b, −a), (−a, −b), (−b, a) for k = 0 … 3; stacked so that
                # [cos(ωh t), sin(ωh t)] @ _m8 = [x_0, y_0, x_1, y_1, …, y_3] in one product.
                wh = w * self._harm
                a, b = self._a, self._b
                CS = [(a, b), (b, -a), (-a, -b), (-b, a)]
                self._wh = wh
                self._m8 = np.concatenate([
                    np.concatenate([(wh**k)[:, None] * CS[k][0] for k in range(4)], axis=1),
                    np.concatenate([(wh**k)[:, None] * CS[k][1] for k in range(4)], axis=1),
                ])  # (2H, 8)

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

    def sample(self, t: float) -> tuple:
        """The reference at one time ``t`` as plain-float 3-tuples (the systems' fast path).

        Returns:
            ``(position, velocity, acceleration, jerk, quaternion, omega, alpha)``, the
            fields of :class:`RefSample` (``quaternion`` a 4-tuple), same values as
            ``evaluate_many([t])`` up to rounding.
        """
        kind = self.params.kind
        if kind == "circle":
            ph = self._w * t
            c, s = math.cos(ph), math.sin(ph)
            r0, r1, r2, r3 = self._rw
            cx, cy, cz = self._ct
            pos = (r0 * c + cx, r0 * s + cy, cz)
            vel, acc, jerk = (r1 * -s, r1 * c, 0.0), (r2 * -c, r2 * -s, 0.0), (r3 * s, r3 * -c, 0.0)
        elif kind == "hover":
            pos, vel, acc, jerk = self._ct, _ZERO3, _ZERO3, _ZERO3
        else:
            pos, vel, acc, jerk = self._sample_rectangle(t)
        return pos, vel, acc, jerk, self._qt, _ZERO3, _ZERO3

    def _sample_rectangle(self, t: float) -> tuple:
        ph = self._wh * t
        x0, y0, x1, y1, x2, y2, x3, y3 = (np.concatenate([np.cos(ph), np.sin(ph)]) @ self._m8).tolist()
        mx, my = self._mean.tolist()
        return (x0 + mx, y0 + my, self._ct[2]), (x1, y1, 0.0), (x2, y2, 0.0), (x3, y3, 0.0)

    def evaluate(self, t: float) -> RefSample:
        """The reference at one time ``t`` (arrays of shape (3,) and (4,); see :meth:`sample`)."""
        p, v, a, j, q, w, al = self.sample(t)
        return RefSample(np.array(t, dtype=float), np.array(p), np.array(v), np.array(a), np.array(j),
                         np.array(q), np.array(w), np.array(al))

    def state(self, t: float) -> np.ndarray:
        """``[p, q, v, Ω]`` (13,) at one time ``t``."""
        p, v, _, _, q, w, _ = self.sample(t)
        return np.array(p + q + v + w)


_ZERO3 = (0.0, 0.0, 0.0)


def make_reference(params: ReferenceParams) -> Reference:
    """The reference trajectory described by a scenario's ``[reference]``."""
    return Reference(params)

