"""The compiler settings of the core's compiled code, and a disk cache that knows its sources.

Every compiled function of the core is ``numba.njit(nogil=True)`` with numba's disk cache, and
without numba's runtime unless it allocates (:func:`jit`). Numba keys a cached function on its
own file and bytecode only: a function that calls (and inlines)
functions of another module keeps loading its old machine code after that module changes. The
simulator's loop inlines the control law's steps, so an edit of ``law.py`` alone would leave the
bench running the old law while the live loops run the new one. Here the cache key of every
compiled function also holds a hash of all the modules with compiled code
(:data:`COMPILED_MODULES`): any change to any of them recompiles them all.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, overload

import numba
from numba.core.caching import FunctionCache

COMPILED_MODULES = (
    "law.py",
    "link.py",
    "sim.py",
    "seen.py",
    "world.py",
    "operators.py",
    "predictors.py",
    "camera.py",
    "jit.py",
)
"""The core's modules that define compiled functions (they call each other's)."""

F = TypeVar("F", bound=Callable[..., Any])

NO_RUNTIME: dict[str, Any] = {"_nrt": False}
"""numba's options for a function compiled without its runtime (see :func:`jit`)."""


def _sources_hash() -> str:
    here = Path(__file__).parent
    h = hashlib.sha256()
    for name in COMPILED_MODULES:
        h.update(name.encode())
        h.update((here / name).read_bytes())
    return h.hexdigest()


SOURCES_HASH = _sources_hash()


class _SourcesCache(FunctionCache):
    """Numba's per-function disk cache, keyed on the core's compiled sources as well."""

    def _index_key(self, sig: Any, codegen: Any) -> tuple[Any, ...]:
        key: tuple[Any, ...] = super()._index_key(sig, codegen)  # type: ignore[no-untyped-call]
        return (*key, SOURCES_HASH)


@overload
def jit(fn: F) -> F: ...
@overload
def jit(fn: None = None, *, allocates: bool = False, **options: Any) -> Callable[[F], F]: ...
def jit(fn: F | None = None, *, allocates: bool = False, **options: Any) -> F | Callable[[F], F]:
    """``numba.njit(nogil=True, **options)`` with the sources-aware disk cache; use as
    ``@jit`` or ``@jit(allocates=True)``.

    Without ``allocates`` the function runs without numba's runtime: it cannot create arrays
    (numba refuses to compile one that does), and in exchange no reference is counted when it
    reads an array out of a tuple or passes one on. Each count is an atomic operation, and the
    law's steps reach dozens of arrays through their state tuples at every step
    (docs/performance.md). Array arguments from Python, views and slices work as usual."""

    def wrap(f: F) -> F:
        runtime = {} if allocates else NO_RUNTIME
        dispatcher = numba.njit(nogil=True, **runtime, **options)(f)
        dispatcher._cache = _SourcesCache(dispatcher.py_func)  # type: ignore[no-untyped-call]
        out: F = dispatcher
        return out

    return wrap(fn) if fn is not None else wrap
