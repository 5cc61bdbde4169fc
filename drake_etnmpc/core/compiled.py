"""How the package compiles its numerical kernels: numba, the one place that says so.

numba is a hard dependency (pyproject), so nothing is guarded. A kernel is plain Python of
scalar loops (numba's nopython subset); compiled, its machine code is cached on disk next to
its module (``cache=True``), so a new process loads it instead of compiling again. The
systems that use a kernel call it once when they are built (compiled or loaded there, not in
the first simulation step) and take ``compiled=False`` to run the Python source instead, the
reference the compiled form is tested against.

Kernels: the cable plant's derivative, cable length errors and the cables' wrench on the payload
(:mod:`drake_etnmpc.plant.kernel`),
the allocator's outputs (:mod:`drake_etnmpc.control.allocation`), the cable controllers'
law (:mod:`drake_etnmpc.control.cable_controller`) and the NMPC model's rotational step and
stage rows (:mod:`drake_etnmpc.nmpc.kernels`, whose reference is the model's numpy form).

Compiling them takes about 10 s for the geometric controller's run, 17 s with the NMPC and
35 s with the robust variant's estimator (unloaded; several times that on a busy machine),
once per cache: inside
:func:`compilation_notice` the first compilation of a process (numba's ``numba:compile`` event,
which fires only when no cached machine code was found) says so in one line.
"""
from __future__ import annotations

import contextlib
from typing import Callable

import numba.core.event  # binds numba too: one import of numba in the package

__all__ = ["compile_kernel", "compile_inline", "compilation_notice", "COMPILING_NOTICE"]

COMPILING_NOTICE = "compiling the numerical kernels (first run only, 10-35 s) ..."


def compile_kernel(fn):
    """``fn`` compiled in nopython mode, cached on disk."""
    return numba.njit(cache=True)(fn)


def compile_inline(fn):
    """A helper of kernels: compiled, cached, and inlined into every kernel that calls it."""
    return numba.njit(cache=True, inline="always")(fn)


class _FirstCompile(numba.core.event.Listener):
    """Calls ``say(COMPILING_NOTICE)`` at the start of the first compilation it hears of."""

    def __init__(self, say: Callable[[str], None]):
        self.say, self.heard = say, False

    def on_start(self, ev):
        if not self.heard:
            self.heard = True
            self.say(COMPILING_NOTICE)

    def on_end(self, ev):
        pass


@contextlib.contextmanager
def compilation_notice(say: Callable[[str], None]):
    """Within the block, the first kernel that numba compiles (not loads from its cache) calls
    ``say(COMPILING_NOTICE)``, once; a warm cache says nothing."""
    with numba.core.event.install_listener("numba:compile", _FirstCompile(say)):
        yield
