"""Spread binds: the coordinate rows (or compressed leaves) of every bound prim computed
block by block on a cluster, the one bind layer written on the client."""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import closing

import numpy as np

from ..compression import build_subtree, compress_batch
from ..coordinates import block_rows
from ..util.text import plural
from .cluster import cluster, distributed_module, task_results

#: Upper bound on the coordinate rows of one bind task (float32): bounds each worker's
#: working set and each transfer to the client.
BIND_BLOCK_BYTES = 32 * 2 ** 20


def _bind_rows(kind_name: str, cage_points: np.ndarray, cage_faces: np.ndarray,
               points: np.ndarray) -> np.ndarray:
    """The float32 coordinate rows of points the kernels evaluate (a bind task)."""

    return block_rows(kind_name, cage_points, cage_faces, points)


def _scattered_cage(client, cache: dict, cage_points: np.ndarray, cage_faces: np.ndarray):
    """The rest cage's points and triangles sent once to every worker (cached by value)."""
    key = (cage_points.tobytes(), cage_faces.tobytes())
    if key not in cache:
        cache[key] = (client.scatter(cage_points, broadcast=True),
                      client.scatter(cage_faces, broadcast=True))
    return cache[key]


def _own_leaf(leaf):
    """A packed leaf received from a worker, in arrays of its own (the received ones view
    the message's buffers, in a buffer format USD's arrays cannot read)."""
    U, groups = leaf
    return np.array(U), [(g, None if vt is None else np.array(vt), offset)
                         for g, vt, offset in groups]


def bind_distributed(input_path, output_path, cage, meshes, *, workers: int | None = None,
                     scheduler: str | None = None, log: Callable[[str], None] | None = None,
                     force: bool = False, **options):
    """:func:`usd_somigliana.usd.bind_file` with the coordinate rows computed on a cluster.

    The points of every prim are cut into blocks of at most :data:`BIND_BLOCK_BYTES` of
    rows; each block is a task, and the client writes the rows into the one bind layer as
    they arrive, so it holds the binding once (as a local bind does) plus the blocks in
    flight. The result equals the single-process bind: each row depends on its point
    only. With ``tolerance`` (compressed bindings), each task compresses one batch of
    :data:`usd_somigliana.compression.LEAF_BATCH` leaves
    (:func:`usd_somigliana.compression.compress_batch`), the same batches and seeds as a
    single-process bind, and the client keeps the compressed leaves; prims stored dense
    get their rows as above. With ``layout="nested"`` each task builds one subtree of the
    nested layout (:func:`usd_somigliana.compression.build_subtree`, 16 of them below
    depth :data:`usd_somigliana.compression.nested_build.SUBTREE_DEPTH`), the levels above
    built on the client: the same layout as a local bind. The default layout does not
    try the nested one on a cluster (its build's budget judges a build made here).

    Parameters
    ----------
    workers, scheduler
        As in :func:`deform_chunked`.
    log : callable(str), optional
        Receives one line when the rows are done.
    force : bool, default False
        As in :func:`usd_somigliana.usd.bind_file`: bind even where the estimated peak
        memory of this process (the client, which holds the binding) exceeds its free
        memory; otherwise such a bind is refused before any row is computed.
    **options
        The keywords of :func:`usd_somigliana.usd.bind_file` (``time``, ``coordinates``,
        ``poisson_ratio``, ``bulge``, ``blend``, ``progress``, ``outside``, ``tolerance``,
        ``min_ratio``).

    Returns
    -------
    usd_somigliana.usd.BoundPrims
    """
    from ..usd.files import bind_file

    distributed = distributed_module()
    log = log or (lambda line: None)
    with cluster(workers, scheduler) as client:
        cages: dict = {}

        def rows_map(jobs, width):
            """Yield (job, start, stop, rows) of every block of every job, as they come."""
            futures = {}
            for j, (kind_name, cage_points, cage_faces, points) in enumerate(jobs):
                remote_points, remote_faces = _scattered_cage(client, cages, cage_points,
                                                              cage_faces)
                step = max(1, BIND_BLOCK_BYTES // (4 * max(1, width[j])))
                for a in range(0, len(points), step):
                    b = min(len(points), a + step)
                    future = client.submit(_bind_rows, kind_name, remote_points, remote_faces,
                                           points[a:b], pure=False)
                    futures[future] = (j, a, b)
            with closing(task_results(distributed, futures)) as results:
                for (j, a, b), rows in results:
                    yield j, a, b, rows

        def batches_map(kind_name, cage_points, cage_faces, tolerance, dtype, jobs):
            """Yield (leaf indices, packed leaves) of every batch, as they come."""
            remote_points, remote_faces = _scattered_cage(client, cages, cage_points,
                                                          cage_faces)
            futures = {client.submit(compress_batch, kind_name, remote_points, remote_faces,
                                     tolerance, dtype, points, indices, pure=False): indices
                       for indices, points in jobs}
            with closing(task_results(distributed, futures)) as results:
                for indices, packed in results:
                    yield indices, [_own_leaf(leaf) for leaf in packed]

        def subtrees_map(jobs):
            """Yield the built subtrees of a nested layout, as they come."""
            if not jobs:
                return
            kind_name, cage_points, cage_faces, points, *_ = jobs[0]
            remote_points, remote_faces = _scattered_cage(client, cages, cage_points,
                                                          cage_faces)
            remote_x = client.scatter(points, broadcast=True)
            futures = {client.submit(build_subtree, kind_name, remote_points, remote_faces,
                                     remote_x, *job[4:], pure=False): job[8] for job in jobs}
            with closing(task_results(distributed, futures)) as results:
                for _root, built in results:
                    yield built

        start = time.perf_counter()
        bound = bind_file(input_path, output_path, cage, meshes, rows_map=rows_map,
                          batches_map=batches_map, subtrees_map=subtrees_map, force=force,
                          **options)
        n = len(client.scheduler_info(n_workers=-1)["workers"])
        log(f"bound {plural(len(bound), 'prim')} on {plural(n, 'worker')} in "
            f"{time.perf_counter() - start:.2f} s")
    return bound
