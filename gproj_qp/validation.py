"""Input validation at the package's boundary.

Helpers that turn user input into float arrays of a known shape, or raise one of the
package's errors naming the argument, the expected and the actual value.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .errors import InputError, NonFiniteError, RangeError, ShapeError

__all__ = ["as_float", "as_matrix", "as_vector", "readonly"]


def _to_float_array(value: Any, name: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float, copy=True)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be numeric, got {value!r}") from exc
    return arr


def as_vector(
    value: Any,
    size: int | None,
    name: str,
    *,
    finite: bool = True,
    allow_scalar: bool = False,
) -> np.ndarray:
    """Return ``value`` as a new 1-D float array of length ``size`` (any size if None)."""
    arr = _to_float_array(value, name)
    if allow_scalar and arr.ndim == 0 and size is not None:
        arr = np.full(size, float(arr))
    if arr.ndim != 1 or (size is not None and arr.shape[0] != size):
        expected = f"({size},)" if size is not None else "(n,)"
        raise ShapeError(f"{name} must have shape {expected}, got shape {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        bad = np.flatnonzero(~np.isfinite(arr)).tolist()
        raise NonFiniteError(f"{name} must be finite; entries {bad} are {arr[bad].tolist()}")
    return arr


def as_matrix(
    value: Any,
    shape: tuple[int | None, int | None],
    name: str,
    *,
    finite: bool = True,
) -> np.ndarray:
    """Return ``value`` as a new 2-D float array; ``None`` in ``shape`` means any size."""
    arr = _to_float_array(value, name)
    ok = arr.ndim == 2 and all(e is None or e == a for e, a in zip(shape, arr.shape))
    if not ok:
        expected = "(" + ", ".join("*" if e is None else str(e) for e in shape) + ")"
        raise ShapeError(f"{name} must have shape {expected}, got shape {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise NonFiniteError(f"{name} must be finite; it contains NaN or inf")
    return arr


def as_float(
    value: Any,
    name: str,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
) -> float:
    """Return ``value`` as a finite float inside ``[low, high]`` (``(low, high]`` if open)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(f"{name} must be a number, got {value!r} ({type(value).__name__})")
    x = float(value)
    if not np.isfinite(x):
        raise NonFiniteError(f"{name} must be finite, got {x}")
    if low is not None and (x < low or (low_open and x == low)):
        bound = f"> {low}" if low_open else f">= {low}"
        raise RangeError(f"{name} must be {bound}, got {x}")
    if high is not None and x > high:
        raise RangeError(f"{name} must be <= {high}, got {x}")
    return x


def readonly(arr: np.ndarray) -> np.ndarray:
    """Mark an array we keep as read-only and return it."""
    arr.setflags(write=False)
    return arr


def check_names(names: Sequence[str], what: str) -> tuple[str, ...]:
    """Validate a sequence of unique, non-empty string names."""
    from .errors import DuplicateNameError

    out = []
    for n in names:
        if not isinstance(n, str) or not n:
            raise InputError(f"{what} names must be non-empty strings, got {n!r}")
        if n in out:
            raise DuplicateNameError(f"duplicate {what} name {n!r}; names must be unique")
        out.append(n)
    return tuple(out)
