"""Input validation at the package's boundary.

Helpers that turn user input into float arrays of a known shape, or raise one of the
package's errors naming the argument, the expected and the actual value.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import numpy as np

from .errors import InputError, NonFiniteError, RangeError, ShapeError

__all__ = ["FOLDER_NAME_MAX", "as_float", "as_matrix", "as_vector", "check_folder_name", "readonly", "safe_file_stem"]

#: the longest name that becomes a folder or file name (a run folder adds a backend suffix)
FOLDER_NAME_MAX = 100
_FOLDER_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*")
FOLDER_NAME_RULE = (
    f"1-{FOLDER_NAME_MAX} characters of letters, digits, '.', '_', '-' or '+', starting with a letter or "
    "a digit (no path separator, no absolute path, no '..')"
)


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


def check_folder_name(name: Any, what: str, parent: str) -> str:
    """Return ``name`` if it can name a folder or file directly under ``parent``, else raise.

    A name with a path separator, an absolute path or ``..`` would put the folder outside
    ``parent``; such names are refused (not rewritten), so that the folder is where the
    user looks for it.
    """
    if not isinstance(name, str):
        raise InputError(f"{what} must be a string, got {name!r} ({type(name).__name__})")
    if len(name) > FOLDER_NAME_MAX or _FOLDER_NAME.fullmatch(name) is None or ".." in name:
        raise InputError(f"{what} {name!r} cannot name a folder in {parent}: use {FOLDER_NAME_RULE}")
    return name


def safe_file_stem(name: str) -> str:
    """``name`` with every character but letters, digits, '.', '_', '-' and '+' replaced by
    '_' (a leading '.' too): a file name that stays in its folder, for names (tasks...) that
    may hold any character."""
    stem = re.sub(r"[^A-Za-z0-9._+-]", "_", name)[:FOLDER_NAME_MAX]
    return "_" + stem[1:] if stem.startswith(".") or not stem else stem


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
