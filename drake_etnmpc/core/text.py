"""One-line descriptions of exceptions, for the one-line error messages of the CLI and the results."""
from __future__ import annotations

__all__ = ["first_line"]


def first_line(exc: BaseException, if_empty: str | None = None) -> str:
    """The first line of ``str(exc)``, stripped; for an empty message ``if_empty``, by default the
    exception's type name."""
    lines = str(exc).strip().splitlines()
    if lines:
        return lines[0]
    return type(exc).__name__ if if_empty is None else if_empty
