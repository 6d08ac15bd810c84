"""Strict JSON from the app's results: one cleaner for every command that prints or writes JSON."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any


def json_clean(o: Any, ndigits: int | None = None) -> Any:
    """``o`` with every non-finite float as ``None`` (so ``json.dumps(..., allow_nan=False)``
    holds), mapping keys as strings, tuples as lists and numpy scalars and arrays as Python
    numbers and lists; floats rounded to ``ndigits`` when given."""
    if o is None or isinstance(o, bool | int | str):
        return o
    if isinstance(o, float):
        if not math.isfinite(o):
            return None
        return round(o, ndigits) if ndigits is not None else o
    if isinstance(o, Mapping):
        return {str(k): json_clean(v, ndigits) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [json_clean(v, ndigits) for v in o]
    tolist = getattr(o, "tolist", None)  # numpy scalars and arrays, without importing numpy
    if callable(tolist) and type(o).__module__.startswith("numpy"):
        return json_clean(tolist(), ndigits)
    return o
