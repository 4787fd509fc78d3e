"""The arrays a controller's ``solve``, ``estimate`` and ``sensing`` take, checked at the boundary.

The reference and the C controllers accept numpy arrays, nested lists and tuples alike; an array
of the wrong size, or entries that are not numbers, raise a ``SpecError`` (a ``ValueError`` and a
``PacgenError``) naming the argument and its expected shape before any solver sees it. NaN and Inf
are not refused here: they are the solver's input status (``NONFINITE_INPUT``), as in C.
"""

from __future__ import annotations

import numpy as np

from pacgen.errors import SpecError


def _numbers(value, name: str, dtype) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError, OverflowError):
        raise SpecError(name, f"must be an array of numbers, got {type(value).__name__}") from None
    return a


def vector(value, n: int, name: str, dim: str, dtype=float) -> np.ndarray:
    """``value`` as a contiguous 1-D array of ``n`` entries (shape (n,), (n, 1) or (1, n)).

    Parameters
    ----------
    value : array-like
    n : int
        The expected length.
    name, dim : str
        The argument's name (``x``) and the name of its length (``nx``), for the message.

    Raises
    ------
    SpecError
        Naming ``name``, the expected and the given shape.
    """
    a = _numbers(value, name, dtype)
    if a.shape not in ((n,), (n, 1), (1, n)):
        raise SpecError(name, f"must have shape ({n},) ({dim} = {n}), got shape {a.shape}")
    return np.ascontiguousarray(a.reshape(n))


def square(value, n: int, name: str, dim: str, dtype=float) -> np.ndarray:
    """``value`` as a contiguous n x n array (given as n x n, or row-major as n*n entries).

    Raises
    ------
    SpecError
        Naming ``name``, the expected and the given shape.
    """
    a = _numbers(value, name, dtype)
    if a.shape not in ((n, n), (n * n,)):
        raise SpecError(name, f"must have shape ({n}, {n}) ({dim} = {n}), got shape {a.shape}")
    return np.ascontiguousarray(a.reshape(n, n))
