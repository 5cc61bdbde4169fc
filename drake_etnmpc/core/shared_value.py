"""Abstract-state values that a Drake context's copies share instead of deep-copying."""
from __future__ import annotations

__all__ = ["SharedWhenCopied"]


class SharedWhenCopied:
    """Mixin: ``copy.copy`` and ``copy.deepcopy`` return the object itself.

    Drake copies a context's abstract state by deepcopy on every unrestricted update
    and every ``Clone``. A value that is never mutated once built (an update builds a
    new one; the arrays inside are read-only private copies) can be shared by all those
    copies, which keeps each copy O(1) however large the value (a plan, its history).
    A subclass promises that immutability; frozen dataclasses and classes with
    ``__slots__`` and no setters are the ones here.
    """

    __slots__ = ()

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self
