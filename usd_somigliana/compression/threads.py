"""The threads of a local compression and of the compressed product, and BLAS held to one."""

from __future__ import annotations

import os

from ..kernels import thread_count

#: Compressed bindings at least this large multiply on one thread per core.
PARALLEL_PRODUCT_BYTES = 8 << 20


_POOL: list = []


def product_pool():
    """The threads of compressed products (made once per process, as many as the cores
    numba uses; a forked child makes its own, its parent's threads do not exist there)."""
    if not _POOL or _POOL[0][0] != os.getpid():
        from concurrent.futures import ThreadPoolExecutor

        _POOL[:] = [(os.getpid(), ThreadPoolExecutor(thread_count(),
                                                     thread_name_prefix="somigliana-product"))]
    return _POOL[0][1]


_BLAS: list = []


def one_blas_thread():
    """A context holding BLAS to one thread (threadpoolctl; its controller made once)."""
    if not _BLAS:
        from threadpoolctl import ThreadpoolController

        _BLAS.append(ThreadpoolController())
    return _BLAS[0].limit(limits=1, user_api="blas")
