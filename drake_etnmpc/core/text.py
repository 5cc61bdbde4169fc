"""The one-line messages of the command line: one prefix format for every notice, warning and
error, and the first line of an exception's text."""
from __future__ import annotations

import sys
from typing import Callable

__all__ = ["PROGRAM", "first_line", "message", "notifier"]

#: The command's name, the prefix of every message.
PROGRAM = "drake-etnmpc"


def first_line(exc: BaseException, if_empty: str | None = None) -> str:
    """The first line of ``str(exc)``, stripped; for an empty message ``if_empty``, by default the
    exception's type name."""
    lines = str(exc).strip().splitlines()
    if lines:
        return lines[0]
    return type(exc).__name__ if if_empty is None else if_empty


def message(command: str | None, text: str) -> str:
    """``"drake-etnmpc <command>: <text>"`` (``"drake-etnmpc: <text>"`` without a command)."""
    return f"{PROGRAM} {command}: {text}" if command else f"{PROGRAM}: {text}"


def notifier(command: str | None) -> Callable[[str], None]:
    """A ``say(text)`` that prints :func:`message` ``(command, text)`` on stderr at once, on a
    line of its own above a progress bar that is showing (``tqdm.write``)."""
    def say(text: str) -> None:
        from tqdm import tqdm

        tqdm.write(message(command, text), file=sys.stderr)
        sys.stderr.flush()

    return say
