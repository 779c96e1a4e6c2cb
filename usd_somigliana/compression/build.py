"""Compress a binding leaf by leaf: here on one thread per core, or batch by batch elsewhere."""

from __future__ import annotations

import threading

import numpy as np

from ..geometry.cage import validate_cage
from ..kinds import kind
from ..util.progress import make_progress
from ..util.signals import check_terminated
from .layout import CompressedBinding, pack_leaf, packed_bytes
from .leaves import MIN_POINTS, column_groups, kd_leaves, leaf_points, samples_kind
from .low_rank import REFINEMENTS, checked_blocks, low_rank
from .probes import probe_coefficients
from .sampled import SampledLeaves
from .threads import one_blas_thread, thread_count

#: Singular values kept: above TRUNCATION x tolerance x the leaf's largest |entry|
#: (measured: 0.1 keeps the deformed points within a third to a half of the tolerance).
TRUNCATION = 0.1


#: The share of the tolerance the a-posteriori check allows on the probe motions, leaving
#: the rest for motions between them.
CHECK_SHARE = 0.5


#: The least saving (dense size over compressed size) a ``min_ratio`` bind asks for by
#: default (``usdsomigliana bind --tolerance``): below it the binding is stored dense.
MIN_RATIO = 2.0


#: Leaves one batch compresses (one task of a cluster; the ranks of a leaf's blocks are
#: the first guesses of the next leaf's in the batch).
LEAF_BATCH = 8


#: The speed check stores dense only where the timed leaves say compression would take
#: more than this many times the dense bind: its two sides are models (the first leaves
#: extrapolated, the dense kernel plus a cost per stored byte). Measured through
#: ``usdsomigliana bind``: 100,000 points on a bumpy surface in a 1,000-face cage read
#: 1.3-1.6x and bound compressed in 0.66x the dense time (21 s against 32 s); the beast of
#: the shared assets (113,546 points, 416 faces) read 3.8-4.0x and bound 3.1-3.9x slower;
#: the armadillo (60,002 points, 864 faces) read 2.4-2.6x.
SAMPLE_SLACK = 2.0


#: Points the speed check times the dense kernel on (a spread subset of the leaves it
#: compressed first): enough for the kernels' parallel loop, few against a bind.
SPEED_POINTS = 512


#: Leaves compressed first, spread over the points, to estimate the saving before the rest
#: (a ``min_ratio`` compression gives up early when the estimate falls short of it).
SAMPLE_LEAVES = 4


def compress(entry, prepared, tolerance: float, *, dtype=np.float64, progress=None,
             label: str = "compressed bind", min_ratio: float | None = None,
             map_batches=None, speed_check: float | None = None,
             why: list | None = None) -> CompressedBinding | None:
    """Compute and compress the rows of prepared points, one leaf at a time.

    What is bounded: for every checked point and every probe motion of the cage (a
    90-degree bend, a 90-degree twist, a 2x stretch along the cage's longest axis, all three
    at once, and a similarity), with every variant the kind has (Somigliana: nu 0 and 0.45,
    global and local, bulge 0 and 2), the displacement the stored numbers' errors make,
    bounded from the product's error (the local variant's 3x3 system error times the
    extent, times 2 for ||M^-1||), is at most ``CHECK_SHARE x tolerance x`` the largest
    extent of the cage's bounding box. How: after a leaf is compressed, the exact rows of
    its checked points and the compressed ones are multiplied by the probe coefficients; a
    leaf over the share is compressed again with a ten times smaller truncation.

    The checked points: a leaf of the Somigliana or Green kind that is small against the
    cage (at most 30% of the faces near it) is built from samples (:mod:`.sampled`: only the
    near faces and one far face per cell of 64 are computed for all its points, and every
    face for its fit points) and is checked on its fit points (where its far basis is best
    determined, and half as many more at random) and on a disjoint sample (one point of
    every other 16-point kd cell and its outermost points along 13 directions): about one
    point in seven. Measured on 20 such leaves, the largest error over all their points
    was the samples' (at a fit point; docs/theory.md section 9), and within 1.18x of it for
    Green, inside the factor 2 that ``CHECK_SHARE`` leaves. A sampled leaf that still fails
    after :data:`REFINEMENTS` tries, and every other leaf, is computed whole and checked on
    every point, and stored dense after :data:`REFINEMENTS` tries. Motions between the
    probes (other bends, blends and bulges) are not checked; the tests measure them within
    the tolerance.

    Parameters
    ----------
    entry : CoordinateKind
    prepared : PreparedPoints
        From :func:`usd_somigliana.coordinates.prepare_points`.
    tolerance : float in (0, MAX_TOLERANCE)
    dtype : {numpy.float64, numpy.float32}
        Storage of the blocks.
    progress : bool or callable(done, total), optional
    min_ratio : float >= 1, optional
        Give up (return None) unless the compressed binding is at least this many times
        smaller than the dense one: judged first on :data:`SAMPLE_LEAVES` leaves spread
        over the points (compressed first; a binding whose estimate falls short stops
        there) and then on the whole binding.
    map_batches : callable(jobs), optional
        Compresses batches of leaves elsewhere (a cluster: see
        :func:`usd_somigliana.farm.bind_distributed`). ``jobs`` is a list of (leaf indices,
        list of their (m, 3) points the kernels evaluate); it yields (leaf indices, packed
        leaves of :func:`compress_batch` for them and ``seeds=`` the indices) in any
        order until every batch is given. Default: here, the batches side by side on one
        thread per core; either way the batches (:data:`LEAF_BATCH` leaves) and seeds are
        the same, and so are the blocks.
    speed_check : float, optional
        Give up (return None) when compressing would take longer than the dense bind:
        after the first sample leaves (one per thread, so that both sides use every
        core), their time (and the compressor's set up) is set against the dense kernel's
        on the same points, both extrapolated to every point, with ``speed_check`` seconds
        per stored byte added to each (writing the arrays). None: no such check.
    why : list, optional
        Receives, when the compression gives up, why (a clause after "its coordinates").

    Returns
    -------
    CompressedBinding, or None when ``min_ratio`` or ``speed_check`` is not met
    """
    import time

    started = time.perf_counter()
    cage, pts = prepared.cage, prepared.evaluated
    compressor = _Compressor(entry, cage, tolerance, dtype, prepared.geometry)
    leaves = kd_leaves(pts, leaf_points(compressor.width)) if len(pts) else []
    row_order = np.concatenate(leaves) if leaves else np.zeros(0, dtype=np.int64)
    leaf_starts = np.cumsum([0] + [len(leaf) for leaf in leaves]).astype(np.int64)
    sample = sorted(set(np.linspace(0, len(leaves) - 1, min(len(leaves), SAMPLE_LEAVES))
                        .round().astype(int).tolist())) if leaves else []
    sampled = set(sample)
    rest = [i for i in range(len(leaves)) if i not in sampled]
    # the sample leaves first, each its own batch: with a speed check, one per thread
    # first (what the check times), then the others; the blocks are the same either way
    first = min(thread_count(), len(sample)) if speed_check is not None else len(sample)
    phases = [[[i] for i in sample[:first]], [[i] for i in sample[first:]],
              [rest[a:a + LEAF_BATCH] for a in range(0, len(rest), LEAF_BATCH)]]
    if map_batches is None:
        def map_batches(jobs):
            return _local_batches(compressor, jobs)
    blocks: list = [None] * len(leaves)
    itemsize = np.dtype(dtype).itemsize
    report = make_progress(progress, len(pts), label)
    done = 0
    if speed_check is not None and sample:
        # load the kernels and libraries a leaf uses (once a process) before the first
        # leaves are timed: a part of the first sample leaf, large enough to be built from
        # samples as the leaves are (not kept)
        part = pts[leaves[sample[0]][:MIN_POINTS]]
        compressor.leaves([part], [0])
    set_up = time.perf_counter() - started         # the compressor's (probe coefficients)
    try:
        for phase, batches in enumerate(phases):
            if phase == 1 and speed_check is not None and (batches or phases[2]):
                timed = sample[:first]
                slower = _slower_than_dense(compressor, pts, [leaves[i] for i in timed],
                                            [blocks[i] for i in timed], len(pts), set_up,
                                            time.perf_counter() - started - set_up,
                                            speed_check)
                if slower:
                    if why is not None:
                        why.append(slower)
                    return None
            if phase == 2 and min_ratio is not None and sample and batches:
                dense = sum(len(leaves[i]) for i in sample) * compressor.width * itemsize
                if dense < min_ratio * sum(packed_bytes(blocks[i]) for i in sample):
                    if why is not None:
                        why.append(f"would not be {min_ratio:g}x smaller than dense")
                    return None
            jobs = [(batch, [pts[leaves[i]] for i in batch]) for batch in batches]
            for indices, packed in map_batches(jobs):
                check_terminated()
                for i, leaf in zip(indices, packed, strict=True):
                    if blocks[i] is not None or leaf[0].shape[0] != len(leaves[i]):
                        raise ValueError(f"map_batches gave leaf {i} twice or with "
                                         f"{leaf[0].shape[0]} rows for {len(leaves[i])}")
                    blocks[i] = leaf
                    done += len(leaves[i])
                report(done)
    finally:
        report.close()
    if any(b is None for b in blocks):
        raise ValueError(f"map_batches left {sum(b is None for b in blocks)} leaves out")
    binding = CompressedBinding(entry.name, cage, prepared.points, tolerance, dtype,
                                row_order, leaf_starts, compressor.groups, blocks,
                                prepared.extension)
    del blocks
    if min_ratio is not None and binding.ratio < min_ratio:
        if why is not None:
            why.append(f"would not be {min_ratio:g}x smaller than dense")
        return None
    return binding


def _slower_than_dense(compressor, pts, sample: list, packed: list, n: int, set_up: float,
                       elapsed: float, byte_seconds: float) -> str | None:
    """Why compressing ``n`` points would take longer than binding them dense, judged on
    the sample leaves already compressed (in ``elapsed`` seconds, after ``set_up``), or
    None when it would not: the dense kernel is timed on the same points."""
    import time

    index = np.concatenate(sample)
    m = len(index)
    # the dense kernel on a spread subset of those points (its time per point is even)
    timed = index[np.linspace(0, m - 1, min(m, SPEED_POINTS)).astype(np.int64)]
    rows = np.empty((len(timed), compressor.width))
    start = time.perf_counter()
    with _KERNEL_LOCK:
        compressor.entry.rows(compressor.cage, compressor.geometry, pts[timed], rows)
    rows.astype(np.float32)                 # a dense bind stores them as float32: timed too
    dense_rate = (time.perf_counter() - start) / len(timed)
    stored = sum(packed_bytes(leaf) for leaf in packed) / m
    dense = n * (dense_rate + byte_seconds * 4 * compressor.width)
    compressed = set_up + elapsed / m * n + byte_seconds * stored * n
    if compressed <= SAMPLE_SLACK * dense:
        return None
    return (f"would bind about {compressed / dense:.1f}x slower than dense (timed on its "
            f"first {len(sample)} leaves, {m} points, against the dense kernel on them)")


def _local_batches(compressor, jobs):
    """Yield (leaf indices, packed leaves) of the jobs' batches, compressed by one thread per
    core. The small QR and SVD factorizations of the blocks run much faster on one BLAS
    thread each than on all of them (``benchmarks/bench_bind.py``), so BLAS is held to one thread meanwhile and the batches run side by side; the
    compiled kernels take turns (they use every core themselves). The blocks do not depend
    on the threads: each batch is computed as it would be alone."""
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    threads = min(len(jobs), thread_count())
    if threads <= 1:
        for indices, points in jobs:
            yield indices, compressor.leaves(points, indices)
        return
    stop = threading.Event()
    pool = ThreadPoolExecutor(threads, thread_name_prefix="somigliana-compress")
    pending = {}
    try:
        with one_blas_thread():
            for indices, points in jobs:
                future = pool.submit(compressor.leaves, points, indices, stop)
                pending[future] = indices
            while pending:
                done, _ = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                check_terminated()
                for future in done:
                    yield pending.pop(future), future.result()
    finally:
        stop.set()                  # running batches stop at their next leaf
        pool.shutdown(wait=True, cancel_futures=True)


#: The compiled kernels are parallel themselves: the compression threads take turns.
_KERNEL_LOCK = threading.Lock()


class _Stopped(Exception):
    """A batch was told to stop (its compression was interrupted or failed elsewhere)."""


class _Compressor:
    """What compressing leaves of points in one cage needs (column groups, probe
    coefficients, the check's allowance), made once per cage: on the client or on a worker."""

    def __init__(self, entry, cage, tolerance: float, dtype, geometry=None):
        from ..kernels import rows3d as k3

        self.entry, self.cage, self.tolerance = entry, cage, tolerance
        self.dtype = np.dtype(dtype)
        self.geometry = k3.face_geometry(cage) if geometry is None else geometry
        nv, nf = entry.field_counts(3)
        self.groups = column_groups(cage, nv, nf)
        self.width = nv * cage.n_vertices + nf * cage.n_faces
        self.group_probes = probe_coefficients(entry.name, cage, self.groups)
        extent = float(np.ptp(cage.points, axis=0).max())
        self.allowed = CHECK_SHARE * tolerance * extent
        self.sampled = None
        if samples_kind(entry):
            self.sampled = SampledLeaves(entry, cage, self.geometry, self.groups, nv, nf,
                                         _KERNEL_LOCK)

    def leaves(self, points: list, seeds: list, stop=None) -> list:
        """The packed leaves (see :func:`pack_leaf`) of point sets of at most LEAF_POINTS each,
        one batch: each leaf's range finder is seeded by its seed (its leaf index), and
        each block's first rank guess is the group's rank in the batch's previous leaf.
        ``stop`` (a threading.Event) ends the batch before its next leaf when set."""
        ranks, guesses = [48] * len(self.groups), {}
        buffer = np.empty((max([len(x) for x in points] + [1]), self.width))
        out = []
        for x, seed in zip(points, seeds, strict=True):
            if stop is not None and stop.is_set():
                raise _Stopped()
            if threading.current_thread() is threading.main_thread():
                check_terminated()
            out.append(self._leaf(x, np.random.default_rng([0, int(seed)]), ranks,
                                  buffer[: len(x)], guesses))
        return out

    def _leaf(self, x, rng, ranks, rows, guesses) -> tuple:
        if self.sampled is not None:
            stored = self.sampled.leaf(x, rng, TRUNCATION * self.tolerance, self.group_probes,
                                       self.allowed, self.dtype, guesses, REFINEMENTS)
            if stored is not None:
                return pack_leaf(stored, self.dtype)
        groups = self.groups
        with _KERNEL_LOCK:
            self.entry.rows(self.cage, self.geometry, x, rows)
        # the largest |entry| without an |rows| copy (a leaf's rows again)
        scale = max(float(rows.max(initial=0.0)), -float(rows.min(initial=0.0))) or 1.0
        cache: dict = {}

        def block(g, threshold):
            dense = rows[:, groups[g]]
            low = low_rank(dense, threshold, rng, ranks[g], cache, g)
            return (dense, None) if low is None else low

        target = sum(rows[:, cols] @ p for cols, p in zip(groups, self.group_probes,
                                                           strict=True))
        stored = checked_blocks(block, len(groups), TRUNCATION * self.tolerance * scale,
                                 self.group_probes, slice(None), target, self.allowed,
                                 self.dtype, ranks)
        if stored is None:
            stored = [(g, rows[:, cols].astype(self.dtype), None)
                      for g, cols in enumerate(groups)]
        return pack_leaf(stored, self.dtype)


_WORKER_COMPRESSOR: list = []      # the last cage's compressor, kept by a worker process


def compress_batch(kind_name: str, cage_points: np.ndarray, cage_faces: np.ndarray,
                   tolerance: float, dtype, points: list, seeds: list) -> list:
    """Compress leaves of points elsewhere (a task on a cluster): the packed leaves that
    :func:`compress` with ``map_batches`` expects, equal to the ones it computes itself for
    the same batch. The points are the ones the kernels evaluate (strictly inside the cage);
    the last cage's column groups and probe coefficients are kept between calls."""
    key = (kind_name, cage_points.tobytes(), cage_faces.tobytes(), float(tolerance),
           np.dtype(dtype).str)
    if not _WORKER_COMPRESSOR or _WORKER_COMPRESSOR[0][0] != key:
        cage = validate_cage(cage_points, cage_faces)
        _WORKER_COMPRESSOR[:] = [(key, _Compressor(kind(kind_name), cage, tolerance, dtype))]
    return _WORKER_COMPRESSOR[0][1].leaves(points, seeds)
