"""Validators of scalar settings, with the one wording of their errors.

Each returns the value as a float or raises a ValueError that names the setting,
says what it must be and what it got.
"""

from __future__ import annotations

import math
from typing import Any


def real(name: str, value: Any) -> float:
    """``value`` as a finite float (booleans are refused)."""
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r}.")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}.") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}.")
    return v


def positive(name: str, value: Any) -> float:
    """``value`` as a finite float > 0."""
    v = real(name, value)
    if v <= 0.0:
        raise ValueError(f"{name} must be > 0, got {v}.")
    return v


def nonnegative(name: str, value: Any) -> float:
    """``value`` as a finite float >= 0."""
    v = real(name, value)
    if v < 0.0:
        raise ValueError(f"{name} must be >= 0, got {v}.")
    return v


def share(name: str, value: Any) -> float:
    """``value`` as a finite float in [0, 1] (a share or a probability)."""
    v = real(name, value)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{name} must lie in [0, 1], got {v}.")
    return v


def one_of(name: str, value: Any, options: tuple[str, ...]) -> str:
    """``value`` if it is one of ``options``."""
    if value not in options:
        choices = ", ".join(repr(o) for o in options)
        raise ValueError(f"{name} must be one of {choices}, got {value!r}.")
    return value


def is_positive(value: Any) -> bool:
    """Whether ``value`` is a finite number > 0 (not a boolean)."""
    try:
        return positive("", value) > 0.0
    except ValueError:
        return False
