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

import functools
from typing import ContextManager

from threadpoolctl import ThreadpoolController


@functools.lru_cache(maxsize=1)
def _controller() -> ThreadpoolController:
    return ThreadpoolController()  # inspecting the loaded libraries costs ms: once per process


def one_blas_thread() -> ContextManager[object]:
    """A context in which every loaded BLAS library runs one thread (about 0.1 ms to enter)."""
    return _controller().limit(limits=1, user_api="blas")


def one_thread_each() -> ContextManager[object]:
    """A context in which every loaded BLAS and OpenMP library runs one thread."""
    return _controller().limit(limits=1)
