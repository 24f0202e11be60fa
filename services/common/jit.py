"""Compiled numeric kernels: numba's ``njit`` with the project's settings, for the few loops that run every
substep of the cabin (issues 11 and 12: the CPU of ``make run`` and the speed of ``minisim cosim``).

* Eager: each kernel is compiled for its one signature when its module is imported (from the cache in
  ``__pycache__`` after the first time), never inside a real-time loop's first tick.
* IEEE arithmetic as CPython's: no ``fastmath`` (no reassociation, no fused multiply-add), so a kernel gives the
  numbers of its own Python source (``kernel.py_func``; the tests compare the two).
* ``nogil``: a kernel releases the GIL, so a service's other threads (Zenoh callbacks, the CAN receiver) run
  meanwhile.
* ``NUMBA_DISABLE_JIT=1`` runs the same functions as plain Python (for a debugger).

A core stays a pure function of floats and float64 arrays; the typed Python wrapper beside it is what the rest
of the code calls.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., Any])


def kernel(signature: str) -> Callable[[F], F]:
    """Compile the decorated function for ``signature`` (numba's type string) at import, cached on disk."""

    def wrap(fn: F) -> F:
        return cast(F, numba.njit(signature, cache=True, nogil=True, fastmath=False)(fn))

    return wrap


def python_of(fn: Callable[..., Any]) -> Callable[..., Any]:
    """The plain-Python function a kernel was compiled from (itself when JIT is disabled)."""
    return cast(Callable[..., Any], getattr(fn, "py_func", fn))


__all__ = ["kernel", "python_of"]
