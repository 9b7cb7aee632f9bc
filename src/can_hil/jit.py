"""Compiled scalar kernels for the 1 kHz loops: numba when installed, plain Python otherwise.

`njit(f)` compiles `f` with numba (``nopython``, ``cache=True``: the machine code
is kept in ``__pycache__`` beside the source, or in NUMBA_CACHE_DIR, so a node
process loads it instead of compiling it at start-up).  No ``fastmath``: the
kernels do the same IEEE double operations, in the same order, as the numpy
code they replace (model/vehicle.py derivative/rk4_step, DiscreteDofc.blend).
Without numba (CAN_HIL_NO_JIT=1, or a platform without its wheels) `njit`
returns `f` itself: the same numbers, at interpreter speed.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar, cast

F = TypeVar("F", bound=Callable[..., Any])

numba: Any = None
if os.environ.get("CAN_HIL_NO_JIT", "0") != "1":
    try:
        import numba
    except ImportError:  # pragma: no cover - exercised only without numba
        numba = None
ENABLED = numba is not None


def njit(f: F) -> F:
    """f compiled by numba (nopython, cached), or f unchanged without numba."""
    if numba is None:
        return f
    return cast(F, numba.njit(cache=True, nogil=True)(f))


__all__ = ["ENABLED", "njit"]
