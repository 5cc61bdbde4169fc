"""The payload NMPC (paper section III-B) and its event-triggered system (III-A, III-C).

Modules: ``plan`` (Plan, wrench_reference), ``cable_lag``, ``model`` (the prediction model),
``transcription`` / ``nlp`` / ``sqp`` (the programs), ``payload_nmpc`` (the front end),
``interface`` (what the event-triggered system needs of an NMPC), ``trigger``, ``ancillary``,
``broadcast`` and ``et_nmpc`` (the system). docs/nmpc.md explains the method.
"""
from drake_etnmpc.nmpc.cable_lag import CableLag
from drake_etnmpc.config.params import SOLVERS
from drake_etnmpc.nmpc.payload_nmpc import PayloadNmpc
from drake_etnmpc.nmpc.plan import Plan, wrench_reference

__all__ = ["Plan", "PayloadNmpc", "SOLVERS", "wrench_reference", "CableLag"]
