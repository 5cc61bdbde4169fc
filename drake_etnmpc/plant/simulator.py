"""Simulator settings for the cable plant: Drake's ``SimulatorConfig`` plus the context accuracy
that the plant's witness functions need."""
from __future__ import annotations

from pydrake.systems.analysis import ApplySimulatorConfig, SimulatorConfig

__all__ = ["configure_simulator"]


def configure_simulator(simulator, *, accuracy: float = 1e-4, fixed_step: float | None = None,
                        integrator: str = "runge_kutta3", isolation_window: float = 1e-5,
                        max_step: float = 0.05):
    """Apply integrator settings suited to the cable plant; returns the integrator.

    Drake uses two accuracies for different things:

    * the integrator's target accuracy (``accuracy``; error-controlled
      schemes only), part of Drake's ``SimulatorConfig``;
    * the context's accuracy, which drake 1.51 uses only for witness
      isolation: a cable event is located to within ``0.01 a`` seconds
      (error-controlled) or ``0.01 a h`` (fixed step h), with ``a`` the
      context accuracy. This function sets ``a`` so that the window is
      ``isolation_window`` (default 1e-5 s: a cable overshoots its length by
      at most ``ṡ × 1e-5 s`` before its jerk, 2e-5 m at 2 m/s; smaller
      windows cost more steps per event). Without a context accuracy Drake
      throws at the first slack-to-taut event (error-controlled) or applies
      it at the end of the step (fixed step).

    Args:
        simulator: a ``Simulator`` whose root context holds the plant.
        accuracy: integrator target accuracy (error-controlled only).
        fixed_step: when given, fixed-step integration with this step (s).
        integrator: a ``SimulatorConfig.integration_scheme`` name
            (``runge_kutta2``, ``runge_kutta3``, ``runge_kutta5``, ...).
        isolation_window: witness isolation window (s), see above.
        max_step: largest step (s) of error-controlled integration; 0.05 s
            keeps ``ω h ≤ 1`` for the Baumgarte modes (an exact equilibrium
            gives the error control nothing to react to).

    Returns:
        The simulator's integrator.
    """
    context = simulator.get_mutable_context()
    context.SetAccuracy(isolation_window / (0.01 * (fixed_step if fixed_step is not None else 1.0)))
    ApplySimulatorConfig(SimulatorConfig(
        integration_scheme=integrator, max_step_size=fixed_step if fixed_step is not None else max_step,
        accuracy=accuracy, use_error_control=fixed_step is None, start_time=context.get_time()), simulator)
    integ = simulator.get_mutable_integrator()
    if fixed_step is None and integ.get_fixed_step_mode():
        raise ValueError(f"configure_simulator: {integrator} has no error control; give fixed_step")
    return integ
