"""How the package compiles its numerical kernels: numba, the one place that says so.

numba is a hard dependency (pyproject), so nothing is guarded. A kernel is plain Python of
scalar loops (numba's nopython subset); compiled, its machine code is cached on disk next to
its module (``cache=True``), so a new process loads it instead of compiling again. The
systems that use a kernel call it once when they are built (compiled or loaded there, not in
the first simulation step) and take ``compiled=False`` to run the Python source instead, the
reference the compiled form is tested against.

Kernels: the cable plant's derivative and cable length errors (:mod:`drake_etnmpc.plant.kernel`),
the allocator's outputs (:mod:`drake_etnmpc.control.allocation`), the cable controllers'
law (:mod:`drake_etnmpc.control.cable_controller`) and the NMPC model's rotational step and
stage rows (:mod:`drake_etnmpc.nmpc.kernels`, whose reference is the model's numpy form).
"""
from __future__ import annotations

from numba import njit

__all__ = ["compile_kernel", "compile_inline"]


def compile_kernel(fn):
    """``fn`` compiled in nopython mode, cached on disk."""
    return njit(cache=True)(fn)


def compile_inline(fn):
    """A helper of kernels: compiled, cached, and inlined into every kernel that calls it."""
    return njit(cache=True, inline="always")(fn)
