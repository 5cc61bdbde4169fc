"""The payload NMPC (paper section III-B) and its event-triggered system (III-A, III-C)."""
from drake_etnmpc.config.params import SOLVERS  # noqa: F401
from drake_etnmpc.nmpc.payload_nmpc import (  # noqa: F401
    Plan,
    PayloadNmpc,
    wrench_reference,
    CableLag,
)

__all__ = ["Plan", "PayloadNmpc", "SOLVERS", "wrench_reference", "CableLag"]
