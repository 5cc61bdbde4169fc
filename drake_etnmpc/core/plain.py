"""Plain Python values (dict, list, float, int, bool, str) from numpy arrays, numpy scalars and
tuples, for the TOML and JSON writers, which take only the plain types."""
from __future__ import annotations

import math

import numpy as np

__all__ = ["plain", "jsonable"]


def plain(value):
    """``value`` with dicts walked, tuples and arrays as lists and numpy scalars as Python
    numbers; non-finite floats stay (TOML writes ``inf`` and ``nan``)."""
    return _convert(value, finite_only=False)


def jsonable(value):
    """:func:`plain`, with every non-finite float as ``None`` (JSON has no ``inf`` or ``nan``)."""
    return _convert(value, finite_only=True)


def _convert(v, finite_only: bool):
    if isinstance(v, dict):
        return {k: _convert(x, finite_only) for k, x in v.items()}
    if isinstance(v, np.ndarray):
        return _convert(v.tolist(), finite_only)
    if isinstance(v, (list, tuple)):
        return [_convert(x, finite_only) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return None if finite_only and not math.isfinite(v) else v
    return v
