"""Argument checks shared by the co-pass config, the env constructors and the humans.

Each returns the value as a plain Python ``int`` / ``float`` / ``bool`` or raises a
``ValueError`` naming the parameter and its valid range. Booleans are never counts or numbers
here (``True`` is an ``int`` to Python, not to co-pass), and strings are never booleans.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np


def check_int(name: str, value: Any, lo: int, hi: int | None = None) -> int:
    """An integer (``int`` or numpy integer, not a bool) in ``lo..hi`` (``hi=None``: >= lo)."""
    ok = isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)
    if ok and value >= lo and (hi is None or value <= hi):
        return int(value)
    rng = f"in {lo}..{hi}" if hi is not None else f">= {lo}"
    raise ValueError(f"{name} must be an integer {rng}, got {value!r}")


def check_bool(name: str, value: Any) -> bool:
    """``True`` or ``False`` (a Python or numpy bool; not 0/1, not "no")."""
    if isinstance(value, bool | np.bool_):
        return bool(value)
    hint = " (a string: on the command line write true or false)" if isinstance(value, str) else ""
    raise ValueError(f"{name} must be True or False, got {value!r}{hint}")


def is_real(value: Any) -> bool:
    """A finite real number that is not a bool."""
    return (
        isinstance(value, numbers.Real)
        and not isinstance(value, bool | np.bool_)
        and math.isfinite(value)
    )
