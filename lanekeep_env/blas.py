"""Small dense linear algebra on one BLAS thread.

lanekeep's matrices are tiny (the plant has 7 states; an audit loop a few dozen): a matrix
exponential, an eigenvalue problem or a frequency response of such a system costs
microseconds of arithmetic. A threaded BLAS (OpenBLAS, as numpy and scipy ship it) may hand
such calls to its worker threads and pay their start-up (a reset was reported to take
~4 ms so on one machine; OpenBLAS 0.3.30 and 0.3.31 on an AMD EPYC keep these sizes on one
thread by themselves). :func:`one_blas_thread` limits every BLAS library loaded in the
process to one thread for the duration of a call (threadpoolctl, the library numpy and
scikit-learn use for this) and restores the caller's setting after it, so that a user's
plain script runs as fast as one started with ``OPENBLAS_NUM_THREADS=1``.

The limit is process-wide while it holds (BLAS thread counts are global): another thread of
the caller doing large BLAS work at the same moment runs on one thread meanwhile.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import ParamSpec, TypeVar

__all__ = ["blas_controller", "one_blas_thread"]

P = ParamSpec("P")
R = TypeVar("R")


@functools.cache
def blas_controller():
    """The process's :class:`threadpoolctl.ThreadpoolController`, made once, after numpy's,
    scipy's and python-control's (slycot's) BLAS are loaded: a controller sees the libraries
    loaded when it is made."""
    import control  # noqa: F401  (python-control loads slycot's BLAS, if installed)
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


@functools.cache
def _blas_libraries() -> tuple:
    return tuple(lib for lib in blas_controller().lib_controllers if lib.user_api == "blas")


def one_blas_thread(fn: Callable[P, R]) -> Callable[P, R]:
    """Decorator: run ``fn`` with every BLAS library limited to one thread (module
    docstring), and restore each library's thread count after it. Reading the counts costs
    about 4 us (three OpenBLAS copies: numpy's, scipy's, slycot's), setting and restoring
    them 10 us more when they are not 1 already (threadpoolctl's ``limit()`` context, which
    queries each library's version and kernel, about 40 us)."""

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        libs = _blas_libraries()
        old = [lib.get_num_threads() for lib in libs]
        if all(n == 1 for n in old):
            return fn(*args, **kwargs)
        for lib in libs:
            lib.set_num_threads(1)
        try:
            return fn(*args, **kwargs)
        finally:
            for lib, n in zip(libs, old, strict=True):
                lib.set_num_threads(n)

    return wrapper
