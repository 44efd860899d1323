"""Argument checks shared by the pure cores (and the simulator's world).

Each check returns the value as a float (or a read-only view), or raises ``error`` (a ValueError
subclass of the caller's module, so its users keep catching the error they know) with a message
that names the argument. Booleans are not numbers here: ``True`` as a radius is a bug.
"""

from __future__ import annotations

import math

import numpy as np

from navd.errors import NavdValueError

ErrorType = type[ValueError]


def number(name: str, value: object, error: ErrorType = NavdValueError) -> float:
    """``value`` as a float, or ``error`` ("must be a number")."""
    if isinstance(value, bool):
        raise error(f"{name} must be a number, got {value!r}")
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise error(f"{name} must be a number, got {value!r}") from None


def finite(name: str, value: object, error: ErrorType = NavdValueError) -> float:
    """A finite float, or ``error`` ("must be a number" / "must be finite")."""
    f = number(name, value, error)
    if not math.isfinite(f):
        raise error(f"{name} must be finite, got {value!r}")
    return f


def positive(name: str, value: object, error: ErrorType = NavdValueError) -> float:
    """A finite float > 0, or ``error``."""
    f = finite(name, value, error)
    if f <= 0.0:
        raise error(f"{name} must be a positive finite number (> 0), got {value!r}")
    return f


def non_negative(name: str, value: object, error: ErrorType = NavdValueError) -> float:
    """A finite float >= 0, or ``error``."""
    f = finite(name, value, error)
    if f < 0.0:
        raise error(f"{name} must be a finite number >= 0, got {value!r}")
    return f


def readonly(a: np.ndarray) -> np.ndarray:
    """A view of ``a`` that cannot be written (the owner keeps the writable array)."""
    v = a.view()
    v.flags.writeable = False
    return v
