"""BLAS thread limits for the toolkit's small matrices (here, at the bottom of the layers, for
the engines and the rest of the toolkit alike).

The toolkit's linear algebra is on matrices of a few dozen rows: a threaded BLAS only adds
contention, and on a busy 2-core machine its threads waiting for one another made some
stages a thousand times slower (scipy's ``LinearNDInterpolator`` on a few thousand points:
7 s instead of 4 ms with another process on the other core). :func:`one_blas_thread` is the
limit the command line runs under and the library takes where that was seen;
:func:`one_thread_each` also limits the OpenMP pools (the inline engine, like the local
workers' environment).
"""

from __future__ import annotations

import os
import sys
from typing import ContextManager

from threadpoolctl import ThreadpoolController

#: Environment variables a BLAS library reads when it loads (OpenBLAS, MKL): set before numpy
#: is imported, they bound every BLAS the process loads later.
BLAS_ENV = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

_cached: tuple[int, ThreadpoolController] | None = None


def _controller() -> ThreadpoolController:
    """A controller of the libraries loaded now. Inspecting them costs milliseconds, so it is
    kept, and made again only once modules were imported since (a library loaded after a
    controller was made is not in it: a limit through it would leave that library threaded)."""
    global _cached
    if _cached is None or _cached[0] != len(sys.modules):
        _cached = (len(sys.modules), ThreadpoolController())
    return _cached[1]


def blas_threads_from_the_start() -> None:
    """One BLAS thread for every BLAS library this process loads from now on, unless the
    environment already says how many (:data:`BLAS_ENV`); the command line calls it first,
    before numpy is imported, when no limit through a controller could reach a library yet."""
    for var in BLAS_ENV:
        os.environ.setdefault(var, "1")


def one_blas_thread() -> ContextManager[object]:
    """A context in which every loaded BLAS library runs one thread (about 0.1 ms to enter)."""
    return _controller().limit(limits=1, user_api="blas")


def one_thread_each() -> ContextManager[object]:
    """A context in which every loaded BLAS and OpenMP library runs one thread."""
    return _controller().limit(limits=1)
