"""A 1 % error in the controllers' model, the plant keeping the true parameters (issue #17).

Loaded as a pytest plugin by benchmarks/model_error_sweep.py only (``pytest -p tests.model_error``
with ``ETNMPC_MODEL_ERROR=<parameter>:<factor>:<component>[,<component>...]``): every controller of
the named components built in the session is built from the team with ``parameter`` scaled by
``factor``, whatever system the caller passes, while the plant (``CableSuspendedPayloadPlant``)
keeps what it is given. The suite run this way must fail at least one test for every parameter.

Components (which code reads the model): ``nmpc`` (the NMPC's prediction model ``PayloadModel``,
its reference wrench and the ET system's hover wrench and ancillary feedback), ``allocator``
(``TensionAllocator``), ``cable`` (``QuadrotorCableController``), ``geometric``
(``GeometricPayloadController``).
"""
from __future__ import annotations

import dataclasses
import functools
import os

import numpy as np

#: Parameter -> how to scale it in a ``SystemParams``.
PARAMETERS = ("payload_mass", "payload_inertia_x", "payload_inertia_y", "payload_inertia_z", "gravity",
              "attachments", "cable_lengths", "quad_mass", "quad_inertia_x", "quad_inertia_y", "quad_inertia_z")
COMPONENTS = ("nmpc", "allocator", "cable", "geometric")
ENV = "ETNMPC_MODEL_ERROR"


def perturbed_system(system, parameter: str, factor: float):
    """``system`` with ``parameter`` (one of :data:`PARAMETERS`) multiplied by ``factor``.

    ``attachments``: every point scaled about the payload's centre of mass; ``*_inertia_<axis>``:
    one principal moment.
    """
    if parameter.startswith(("payload_inertia_", "quad_inertia_")):
        name, axis = parameter[:-2], "xyz".index(parameter[-1])
        J = np.array(getattr(system, name), dtype=float)
        J[axis, axis] *= factor
        return dataclasses.replace(system, **{name: J})
    if parameter not in PARAMETERS:
        raise ValueError(f"parameter {parameter!r}: one of {', '.join(PARAMETERS)}")
    value = getattr(system, parameter)
    scaled = float(value) * factor if np.isscalar(value) else np.asarray(value, dtype=float) * factor
    return dataclasses.replace(system, **{parameter: scaled})


def _wrap_init(cls, name: str, perturb):
    """Replace the first argument of ``cls.__init__`` (after self; keyword ``name``) by ``perturb(arg)``."""
    init = cls.__init__

    @functools.wraps(init)
    def __init__(self, *args, **kwargs):
        if args:
            args = (perturb(args[0]),) + args[1:]
        else:
            kwargs[name] = perturb(kwargs[name])
        init(self, *args, **kwargs)

    cls.__init__ = __init__


def install(parameter: str, factor: float, components) -> None:
    """Make every controller of ``components`` built from now on use the perturbed model."""
    bad = set(components) - set(COMPONENTS)
    if bad:
        raise ValueError(f"components {sorted(bad)}: from {', '.join(COMPONENTS)}")

    def system(s):
        return perturbed_system(s, parameter, factor)

    if "allocator" in components:
        from drake_etnmpc.control.allocation import TensionAllocator
        _wrap_init(TensionAllocator, "system", system)
    if "cable" in components:
        from drake_etnmpc.control.cable_controller import QuadrotorCableController
        _wrap_init(QuadrotorCableController, "system", system)
    if "geometric" in components:
        from drake_etnmpc.control.payload_controller import GeometricPayloadController
        _wrap_init(GeometricPayloadController, "system", system)
    if "nmpc" in components:
        from drake_etnmpc.nmpc import payload_nmpc
        from drake_etnmpc.nmpc.et_nmpc import EtNmpcParams
        from drake_etnmpc.nmpc.model import PayloadModel

        _wrap_init(PayloadModel, "system", system)
        reference = payload_nmpc.wrench_reference
        payload_nmpc.wrench_reference = lambda s, ref: reference(system(s), ref)
        original = EtNmpcParams.from_scenario.__func__
        EtNmpcParams.from_scenario = classmethod(lambda cls, sc: original(cls, sc.replace(system=system(sc.system))))


def parse(value: str):
    """``parameter:factor:component[,component...]`` -> (parameter, factor, components)."""
    parameter, factor, components = value.split(":")
    return parameter, float(factor), tuple(components.split(","))


def pytest_configure(config):
    value = os.environ.get(ENV)
    if value:
        install(*parse(value))
