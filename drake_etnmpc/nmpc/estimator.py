"""PayloadEstimator: the robust variant's payload state and disturbance estimator (docs/robust.md).

An extended Kalman filter (:mod:`~drake_etnmpc.nmpc.ekf`) on the payload rigid body with a force
and moment disturbance, updated periodically, whose disturbance is what its input wrench misses.
The diagram runs two: ``estimator`` at the measurement rate, fed the wrench the NMPC's model
expects the payload to receive (``EventTriggeredNmpc``'s ``expected_wrench``), so that its
disturbance is the offset the NMPC then predicts with; and ``external_estimator``, fed the
cables' measured wrench and impulse, whose disturbance is the external wrench on the payload.
"""
from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from drake_etnmpc.config.params import EstimatorParams, NoiseParams, SystemParams
from drake_etnmpc.core.state import RIGID_BODY_STATE_SIZE, WRENCH_SIZE
from drake_etnmpc.nmpc.cable_lag import CableLag
from drake_etnmpc.nmpc.ekf import DISTURBANCE_SIZE, ERROR_SIZE, ESTIMATE_SIZE, PayloadEkf

__all__ = ["PayloadEstimator"]

# The discrete state: [estimate (19), P (18 x 18), held wrench (6), time of the estimate, initialised,
# commanded wrench of the last update (6), the cable-lag state (CableLag.size, none without a lag),
# the impulse input at the last update (6, none without it)].
_X = slice(0, ESTIMATE_SIZE)
_P = slice(_X.stop, _X.stop + ERROR_SIZE * ERROR_SIZE)
_U = slice(_P.stop, _P.stop + WRENCH_SIZE)
_T, _INIT = _U.stop, _U.stop + 1
_C = slice(_INIT + 1, _INIT + 1 + WRENCH_SIZE)
_Y0 = _C.stop
_GIVEN = 0.5  # the _INIT flag of an initial estimate given to the constructor (no update yet)


class PayloadEstimator(LeafSystem):
    """EKF of the payload state and of a force and moment disturbance on it.

    .. pydrake_system::

        name: PayloadEstimator
        input_ports:
        - measurement
        - wrench
        - impulse (with impulse_input)
        output_ports:
        - payload_estimate
        - estimate_std
        - disturbance_estimate

    Ports:
        measurement (13): the measured ``[p, q, v, Ω]``; with ``[noise] measurement = "pose"``
            only ``p`` and ``q`` are used.
        wrench (6): the wrench ``[F world (N), M body (N m)]`` the payload is expected to receive
            (the NMPC's ``expected_wrench``; with ``input_lag``, the command whose horizontal force
            the lag model turns into that), sampled at each update. The prediction to an update
            takes the mean of the samples at its ends; the outputs between updates hold the last.
        impulse (6, with ``impulse_input``): an impulse accumulated since the start, in the
            wrench's frames (N s, N m s; the plant's ``cable_impulse``, its cable jerks, which a
            sampled force misses): the prediction to an update adds its increase over the
            interval divided by the interval to the mean wrench.
        payload_estimate (13): the estimate ``[p, q, v, Ω]`` at the context time.
        estimate_std (18): standard deviations of ``[δp, δθ, δv, δΩ, δF_d, δM_d]`` (m, rad, m/s,
            rad/s, N, N m; ``δθ`` body frame) of the last update (the prediction to the context
            time, less than one period, is not added: its white acceleration noise is a tuning
            device for the slower real mismatch, and would swamp the velocity's).
        disturbance_estimate (6): ``[F_d world (N), M_d body (N m)]``.

    State: one discrete vector (estimate, covariance, held wrench, time of the estimate, a flag),
    updated every ``period`` seconds (offset 0): prediction from the last update under the held
    wrench, then the correction with the measurement. The first update initialises the estimate
    from the measurement (zero disturbance; pose only: zero velocities). The outputs are the last
    update's estimate predicted to the context time (no input feedthrough, except before the
    first update, when they are the measurement itself).

    Args:
        system: the controllers' model of the team (payload mass and inertia, gravity).
        estimator: the ``[estimator]`` section (noise densities, initial disturbance std, floors).
        noise: the ``[noise]`` section (measurement standard deviations and kind).
        period: the update period (s): the measurement's, or a multiple of it.
        initial_estimate: (19,) ``[p, q, v, Ω, F_d, M_d]`` to start from instead of the first
            measurement (its covariance the initial one).
        input_lag: a cable-lag model (:class:`~drake_etnmpc.nmpc.cable_lag.CableLag`) when the
            ``wrench`` input is the command to the cable layer (under ``[comm]``): the filter's
            horizontal force is that lag of the command held since the last update, from rest
            (zero) at the first update. None: the input is the wrench the payload receives.
        impulse_input: declare the ``impulse`` input.
    """

    def __init__(self, system: SystemParams, estimator: EstimatorParams, noise: NoiseParams, *, period: float,
                 initial_estimate=None, input_lag: CableLag | None = None, impulse_input: bool = False):
        super().__init__()
        if not period > 0.0:
            raise ValueError(f"period = {period}: must be > 0")
        self._period = float(period)
        self._pose_only = noise.measurement == "pose"
        e = estimator
        self._lag = input_lag
        self._Y = slice(_Y0, _Y0 + (self._lag.size if self._lag is not None else 0))
        self._I = slice(self._Y.stop, self._Y.stop + (WRENCH_SIZE if impulse_input else 0))
        self._ekf = PayloadEkf(system.payload_mass, system.payload_inertia, system.gravity, np.concatenate([
            np.full(3, e.acceleration_noise), np.full(3, e.angular_acceleration_noise),
            np.asarray(e.force_rate_noise, dtype=float), np.full(3, e.moment_rate_noise)]))
        self._R_std = np.maximum(noise.std, np.repeat(np.asarray(e.measurement_std_floor, dtype=float), 3))
        p0 = np.concatenate([self._R_std, np.full(3, e.initial_force_std), np.full(3, e.initial_moment_std)])
        if self._pose_only:
            p0[6:12] = np.repeat(np.asarray(e.initial_rate_std, dtype=float), 3)
        self._P0 = np.diag(p0**2)
        x0 = np.zeros(self._I.stop)
        if initial_estimate is not None:
            xe = np.asarray(initial_estimate, dtype=float).ravel()
            if xe.shape != (ESTIMATE_SIZE,) or not np.all(np.isfinite(xe)):
                raise ValueError(f"initial_estimate: {xe.size} values, {ESTIMATE_SIZE} finite expected")
            x0[_X] = xe
            x0[3:7] /= np.linalg.norm(xe[3:7])
            x0[_P] = self._P0.ravel()
            x0[_INIT] = _GIVEN
        self._state_index = self.DeclareDiscreteState(x0)
        self._measurement_port = self.DeclareVectorInputPort("measurement", RIGID_BODY_STATE_SIZE)
        self._wrench_port = self.DeclareVectorInputPort("wrench", WRENCH_SIZE)
        self._impulse_port = self.DeclareVectorInputPort("impulse", WRENCH_SIZE) if impulse_input else None
        prereqs = {self.time_ticket(), self.discrete_state_ticket(self._state_index),
                   self._measurement_port.ticket()}
        self._now = self.DeclareCacheEntry(
            "estimate_now", ValueProducer(allocate=lambda: AbstractValue.Make((np.zeros(ESTIMATE_SIZE),
                                                                               np.zeros(ERROR_SIZE))),
                                          calc=self._calc_now), prereqs)
        self._estimate_port = self.DeclareVectorOutputPort(
            "payload_estimate", RIGID_BODY_STATE_SIZE, self.CalcPayloadEstimate, prerequisites_of_calc=prereqs)
        self._std_port = self.DeclareVectorOutputPort(
            "estimate_std", ERROR_SIZE, self.CalcEstimateStd, prerequisites_of_calc=prereqs)
        self._disturbance_port = self.DeclareVectorOutputPort(
            "disturbance_estimate", DISTURBANCE_SIZE, self.CalcDisturbanceEstimate, prerequisites_of_calc=prereqs)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)

    @property
    def period(self) -> float:
        return self._period

    @property
    def pose_only(self) -> bool:
        return self._pose_only

    @property
    def ekf(self) -> PayloadEkf:
        return self._ekf

    @property
    def measurement_std(self) -> np.ndarray:
        """The measurement noise standard deviations (12,) the filter assumes."""
        return self._R_std.copy()

    def _from_measurement(self, z: np.ndarray) -> np.ndarray:
        x = np.zeros(ESTIMATE_SIZE)
        x[:RIGID_BODY_STATE_SIZE] = z
        x[3:7] /= np.linalg.norm(z[3:7])
        if self._pose_only:
            x[7:13] = 0.0
        return x

    # ------------------------------------------------------------------ outputs

    def _calc_now(self, context, value):
        s = context.get_discrete_state(self._state_index).value()
        if s[_INIT] == 0.0:
            x = self._from_measurement(np.asarray(self._measurement_port.Eval(context), dtype=float))
            value.set_value((x, np.sqrt(np.diag(self._P0))))
            return
        x = self._ekf.propagate(s[_X], s[_U], context.get_time() - s[_T])
        value.set_value((x, np.sqrt(np.maximum(np.diag(s[_P].reshape(ERROR_SIZE, ERROR_SIZE)), 0.0))))

    def CalcPayloadEstimate(self, context, output: BasicVector):
        output.SetFromVector(self._now.Eval(context)[0][:RIGID_BODY_STATE_SIZE])

    def CalcEstimateStd(self, context, output: BasicVector):
        output.SetFromVector(self._now.Eval(context)[1])

    def CalcDisturbanceEstimate(self, context, output: BasicVector):
        output.SetFromVector(self._now.Eval(context)[0][RIGID_BODY_STATE_SIZE:])

    # ------------------------------------------------------------------ update

    def _update(self, context, discrete_state):
        s = np.array(context.get_discrete_state(self._state_index).value())
        t = context.get_time()
        z = np.asarray(self._measurement_port.Eval(context), dtype=float)
        u = np.array(self._wrench_port.Eval(context), dtype=float)
        c = u.copy()  # the command; u becomes the wrench the payload receives by the filter's model
        if self._lag is not None:
            if s[_INIT] == 1.0:  # the lag of the horizontal command held since the last update
                s[self._Y] = self._lag.propagate(s[self._Y], s[_C][:2], t - s[_T])
            else:  # the team starts at rest: no horizontal cable force yet
                s[self._Y] = self._lag.steady(np.zeros(2))
            u[:2] = s[self._Y][:2]
        jump = np.zeros(WRENCH_SIZE)  # the impulse since the last update, as a mean wrench over it
        if self._impulse_port is not None:
            impulse = np.asarray(self._impulse_port.Eval(context), dtype=float)
            if s[_INIT] == 1.0 and t > s[_T]:
                jump = (impulse - s[self._I]) / (t - s[_T])
            s[self._I] = impulse
        if s[_INIT] == 0.0:
            x, P = self._from_measurement(z), self._P0
        else:
            x, P = s[_X], s[_P].reshape(ERROR_SIZE, ERROR_SIZE)
            if s[_INIT] != _GIVEN:  # a given initial estimate is of now: no prediction
                x, P = self._ekf.predict(x, P, 0.5 * (s[_U] + u) + jump, t - s[_T])
            x, P, _ = self._ekf.correct(x, P, z, self._R_std, self._pose_only)
        s[_X], s[_P], s[_U], s[_C] = x, P.ravel(), u, c
        s[_T], s[_INIT] = t, 1.0
        discrete_state.get_mutable_vector(self._state_index).SetFromVector(s)

    def get_covariance(self, context) -> np.ndarray:
        """The covariance (18, 18) of the last update in ``context`` (this system's)."""
        s = context.get_discrete_state(self._state_index).value()
        return np.array(s[_P]).reshape(ERROR_SIZE, ERROR_SIZE)
