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

import importlib
import sys
import time
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., Any])
T = TypeVar("T")


def kernel(signature: str) -> Callable[[F], F]:
    """Compile the decorated function for ``signature`` (numba's type string) at import, cached on disk."""

    def wrap(fn: F) -> F:
        return cast(F, numba.njit(signature, cache=True, nogil=True, fastmath=False)(fn))

    return wrap


_BUILT: dict[tuple[int, Callable[..., Any]], tuple[object, object]] = {}


def per_object(obj: object, build: Callable[[Any], T]) -> T:
    """``build(obj)`` computed once per object (frozen parameters; by identity, the object kept so its id is not
    reused): the float64 constants a kernel reads, built from a parameters dataclass."""
    key = (id(obj), build)
    hit = _BUILT.get(key)
    if hit is not None and hit[0] is obj:
        return cast(T, hit[1])
    value = build(obj)
    if len(_BUILT) > 64:
        _BUILT.clear()
    _BUILT[key] = (obj, value)
    return value


def python_of(fn: Callable[..., Any]) -> Callable[..., Any]:
    """The plain-Python function a kernel was compiled from (itself when JIT is disabled)."""
    return cast(Callable[..., Any], getattr(fn, "py_func", fn))


KERNEL_MODULES = ("services.platform.plant", "services.drives.emulator", "services.vehicle.model",
                  "services.haptics.controller")
"""The modules with kernels: importing them compiles (or loads) every kernel."""


def warm() -> float:
    """Import every kernel module (compiling what the cache lacks: ~8 s on a fresh checkout, ~1 s after); the
    seconds it took. ``make run`` and the image's build call it, so no service compiles at its start."""
    t0 = time.perf_counter()
    for name in KERNEL_MODULES:
        importlib.import_module(name)
    return time.perf_counter() - t0


def main() -> int:
    s = warm()
    print(f"compiled kernels ready ({len(KERNEL_MODULES)} modules, {s:.1f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

__all__ = ["KERNEL_MODULES", "kernel", "per_object", "python_of", "warm"]
