"""Strict JSON for every file recon writes: a non-finite float (NaN, inf) becomes ``null`` with its reason
kept beside it, so the files parse with any JSON reader (Python's ``json`` writes the non-standard ``NaN``)."""

from __future__ import annotations

import json
import math

import numpy as np


def clean(obj):
    """A copy of ``obj`` with numpy scalars and arrays as plain Python values and non-finite floats as None.

    Parameters
    ----------
    obj : any JSON-like value (dict, list, tuple, str, number, bool, None, numpy values, Path).

    Returns
    -------
    The same structure, strict-JSON serialisable. A dict key ``k`` whose value was non-finite gets a sibling
    ``k + "_note"`` (``"not finite (nan)"``) unless one exists.
    """
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            c = clean(v)
            out[str(k)] = c
            if c is None and isinstance(v, float | np.floating) and not math.isfinite(float(v)):
                out.setdefault(f"{k}_note", f"not finite ({float(v)})")
        return out
    if isinstance(obj, list | tuple):
        return [clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return clean(obj.tolist())
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        f = float(obj)
        return f if math.isfinite(f) else None
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


def dumps(obj, indent: int = 1) -> str:
    """Strict JSON text of ``obj`` (see :func:`clean`)."""
    return json.dumps(clean(obj), indent=indent, allow_nan=False)
