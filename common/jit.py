"""numba's compiler, as this project uses it: for loops whose cost in numpy or torch would be the
per-operation overhead of many small array operations, not their arithmetic."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

_Fn = TypeVar("_Fn", bound=Callable[..., Any])


def jit(fn: _Fn) -> _Fn:
    """Compiled on first call and cached on disk; typed as the Python function it compiles."""
    return cast(_Fn, numba.njit(cache=True, nogil=True, error_model="numpy")(fn))
