"""The cluster side of farm runs: Dask distributed found or refused, local clusters and
connections to running schedulers, waiting on tasks while signals are seen."""

from __future__ import annotations

import logging
import os
import signal
import threading
from contextlib import contextmanager

import numpy as np

from ..util.checks import ParameterError
from ..util.signals import check_terminated

#: Seconds to wait for a scheduler given by address before giving up.
CONNECT_TIMEOUT = 10.0


INSTALL = "pip install 'usd_somigliana[farm]'"


class FarmError(RuntimeError):
    """A farm run could not go on: no Dask, an unreachable scheduler, a chunk that failed."""


def distributed_module():
    try:
        import distributed
    except ImportError:
        raise FarmError(f"farm runs need Dask distributed, which is not installed: "
                        f"{INSTALL}") from None
    return distributed


@contextmanager
def cluster(workers: int | None = None, scheduler: str | None = None):
    """A Dask ``Client``: of a local cluster of ``workers`` processes (default: the cores),
    or of the running scheduler at ``scheduler``; closed (and a local cluster shut down) on
    exit."""
    distributed = distributed_module()
    if workers is not None and scheduler is not None:
        raise ParameterError("workers", "and scheduler exclude each other: start a local "
                                        "cluster or connect to a running one")
    if scheduler is not None:
        if not isinstance(scheduler, str) or not scheduler.strip():
            raise ParameterError("scheduler", f"must be an address such as "
                                              f"tcp://host:8786; got {scheduler!r}")
        try:
            client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as exc:
            raise FarmError(f"cannot reach the Dask scheduler at {scheduler} within "
                            f"{CONNECT_TIMEOUT:g} s ({type(exc).__name__}: {exc})") from None
        try:
            yield client
        finally:
            client.close()
        return
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ParameterError("workers", f"must be an integer >= 1; got {workers!r}")
    cores = os.cpu_count() or 1
    threads = str(max(1, cores // int(workers)))
    # one task thread per worker; the kernels' threads share the cores among the workers
    env = {"NUMBA_NUM_THREADS": threads, "OMP_NUM_THREADS": threads,
           "OPENBLAS_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}
    import dask

    # BLAS reads its thread count when numpy loads: it must be in the environment the
    # worker process is spawned with (Dask's own default there is 1 thread)
    spawn = dict(dask.config.get("distributed.nanny.pre-spawn-environ", default={}), **env)
    # The worker processes ignore SIGINT (a disposition they inherit from the process that
    # spawns them): a Ctrl-C reaches the whole process group, and the client alone should
    # handle it, and stop them, rather than every worker printing its traceback. So the
    # client ignores it too while the cluster starts (about a second).
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        with dask.config.set({"distributed.nanny.pre-spawn-environ": spawn}):
            local = distributed.LocalCluster(n_workers=int(workers), threads_per_worker=1,
                                             processes=True, dashboard_address=None,
                                             silence_logs=logging.CRITICAL)
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)
    try:
        client = distributed.Client(local)
        try:
            yield client
        finally:
            client.close()
    finally:
        local.close()


def as_done(distributed, futures, timeout: float = 0.5):
    """Yield the futures as they finish, seeing termination signals between waits of at
    most ``timeout`` s; the ones not yet yielded are cancelled when the generator is closed
    early (the callers close it after an error or a signal)."""
    pending = set(futures)
    try:
        while pending:
            check_terminated()
            try:
                distributed.wait(list(pending), timeout=timeout, return_when="FIRST_COMPLETED")
            except TimeoutError:
                pass
            finished = {f for f in pending if f.done()}
            pending -= finished
            yield from finished
    finally:
        for future in pending:
            future.cancel()


def task_results(distributed, futures: dict):
    """Yield (futures[future], its result) as the tasks finish, releasing each; what is left
    is cancelled when the caller stops early (after an error or a signal)."""
    finishing = as_done(distributed, futures)
    try:
        for future in finishing:
            yield futures.pop(future), future.result()
            future.release()
    finally:
        finishing.close()
