"""What a bind will cost before it starts: its time, its peak memory and what it stores.

:func:`estimate_bind` predicts, from the sizes of a bind (points, cage vertices and faces),
its kind and its tolerance, the seconds a bind takes, the memory it adds to the process at
its peak and the bytes it stores, dense or compressed, and says which of the two a
``min_ratio`` bind stores. ``usd_somigliana.usd.bind`` refuses a bind whose estimated peak
exceeds the free memory (:func:`free_memory`, :func:`check_free_memory`) before it computes
anything, and stores dense where compression would be slower and hardly smaller.

The model (docs/theory.md, "What a bind costs"), each constant measured on this project's
machine (2 cores, 24 GiB) through ``usd_somigliana.usd.bind_file`` in a warm process
(``python benchmarks/bench_estimate.py`` prints estimate against measurement):

- dense: the kernels take a time per (point, face) pair of the kind; storing and saving
  the float32 arrays a time per byte; the memory is the arrays plus one chunk of float64
  rows (``coordinates.CHUNK_BYTES``, at least 64 points) and the kernels' scratch;
- compressed: the check's probe coefficients a time per binding column; each leaf
  (:func:`usd_somigliana.compression.leaf_points` points) computed whole pays the dense
  kernels' time, its blocks' randomized SVDs (a time per rows x columns x rank) and its
  check (a time per entry and probe column), and a leaf built from samples a time per
  entry and its recompressions; a block stores the smaller of dense and its rank times
  (rows + columns), the rank growing with how close the block's leaf and column group are
  against their sizes and with how round the leaf is (:data:`RANKS`); the memory is what
  is stored, the probe coefficients, and each thread's leaf working set.

- nested (Somigliana coordinates, at least :data:`NESTED_MIN_POINTS` points): a set up per
  point, the leaf level's time per point (more where the faces are many against the
  points) times :func:`usd_somigliana.compression.level_factor`, the probe coefficients and
  the file's write; within :data:`NESTED_SLACK` of the dense bind, the bind tries it first
  (``BindEstimate.nested``), racing the dense bind, which it times on a sample of the
  points in the same run; its size and peak taken as the flat blocks'.

Where the points lie against the cage decides most of the compressed figures, and the
sizes alone do not tell it: a bind passes the geometry of its leaves
(:func:`usd_somigliana.compression.leaf_plan`, ``leaves=``); without it the points are
assumed on a sphere well inside a round cage (:data:`ASSUMED_DEPTH`), a rough guide.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from .compression import (
    GROUP_ELEMENTS,
    MIN_RATIO,
    LeafPlan,
    builds_from_samples,
    check_tolerance,
    leaf_points,
    level_factor,
)
from .coordinates import CHUNK_BYTES, DEFAULT_CHUNK
from .kernels import thread_count
from .kinds import kind as kind_entry
from .util.checks import ParameterError
from .util.memory import free_memory
from .util.text import seconds_text, size_text

__all__ = [
    "ESTIMATE_SLACK",
    "SLOW_COMPRESSION",
    "BindEstimate",
    "check_free_memory",
    "estimate_bind",
    "free_memory",
]

# --- calibration: each constant measured on 2 cores (benchmarks/bench_estimate.py) -------

#: Cores the time constants were measured on; times scale by this over ``threads``
#: (assumed, not measured elsewhere: the kernels and the leaves' factorizations both run
#: one thread per core).
CALIBRATION_CORES = 2

#: Seconds per (point, cage face) pair of a dense bind, by kind, besides STORE_BYTE_SECONDS
#: per stored byte: fitted to bind_file's wall time over dense binds of 1,728-120,000 points
#: in cages of 184-20,480 faces. Somigliana's, refitted (geometric mean of the ratios) when
#: its kernel went into SIMD lanes: the kernel itself is now about 2e-8 (bench_bind.py), and
#: the rest is moving the rows into the layer and writing the file, which grows with the
#: stored bytes as the pairs do (predicted / measured 0.7-1.5x, was 1.03-2.29x).
PAIR_SECONDS = {"somigliana": 2.0e-7, "green": 9.0e-8, "meanValue": 9.0e-8}

#: Seconds per stored byte: moving float32 rows into the layer's arrays and writing the
#: .usdc file (fitted with PAIR_SECONDS).
STORE_BYTE_SECONDS = 1.5e-9

#: Memory a dense bind adds besides its arrays, in float64 chunks of rows: the chunk, its
#: float32 copy and the kernels' per-point scratch (measured: 103-110 MiB over the arrays
#: for 64 MiB chunks of Somigliana rows, 209 MiB for 120 MiB chunks of a 20,480-face cage).
CHUNK_COPIES = 1.6

#: Memory a dense bind adds per (chunk point, cage face) pair, the mean value and Green
#: kernels' per-face scratch (measured: 72 and 147 MiB over the arrays of 64 MiB chunks in
#: 5,120- and 20,480-face cages).
CHUNK_FACE_BYTES = 4.0

#: Memory a bind adds whatever its size (prepared points, the layer, USD's own).
FIXED_BYTES = 8 << 20

#: Seconds per binding column of a compression's probe coefficients (40 solves of the
#: probe motions for Somigliana, one for the others): 6.1 s for the 245,780 columns of a
#: 20,480-face cage.
PROBE_COLUMN_SECONDS = {"somigliana": 2.5e-5, "green": 1e-6, "meanValue": 1e-6}

#: Bytes per binding column while the probe coefficients are made (the float64 solves of
#: one motion and the float32 columns kept): 386 MiB peak for 245,780 columns.
PROBE_BUILD_BYTES = 1650

#: Probe coefficient columns the check keeps, by kind (their repeats removed: 198 of 300
#: for Somigliana in every cage measured, 15 for Green, 13-15 for mean value).
PROBE_COLUMNS = {"somigliana": 198, "green": 15, "meanValue": 15}

#: Seconds per unit of a leaf's factorization work (per block, rows x columns x (rank +
#: SKETCH_EXTRA): its randomized SVD), for leaves computed whole and built from samples.
WHOLE_RANK_SECONDS = 1e-10
SAMPLED_RANK_SECONDS = 1e-10

#: Columns a block's range finder samples beyond its rank.
SKETCH_EXTRA = 24

#: Seconds per (point, column, probe column) of a leaf computed whole: its check's
#: products of the exact rows and the stored blocks with the probe coefficients.
CHECK_SECONDS = 1e-10

#: Seconds per (point, column) entry of a leaf built from samples, its kernels included.
SAMPLED_ENTRY_SECONDS = 3e-8

#: The numerical rank of a block, K x s^p x (1 + c f), by kind: s the separation of its
#: leaf and column group (their radii over their distance), f the leaf's flatness
#: (:class:`usd_somigliana.compression.LeafPlan`). Fitted by least squares on log rank
#: over the blocks of 10 Somigliana, 8 Green and 6 mean value compressed bindings
#: (1,728-120,000 points in 80-20,480-face cages: surfaces, grids, a mesh hugging its
#: cage, points filling one): the stored sizes they predict are within 0.75-1.44x of the
#: measured ones.
RANKS = {"somigliana": (26.0, 1.2, 2.4), "green": (15.0, 1.1, 0.75),
         "meanValue": (14.0, 1.2, 1.9)}

#: The largest factor between the stored size of a compressed binding predicted from its
#: leaf plan and the measured one (1.44, above): a bind does not even try to compress a
#: prim predicted this much below ``min_ratio``; nearer it, the bind's own measure on a
#: few leaves (``compression.compress``, ``min_ratio``) decides.
RATIO_ERROR = 1.5

#: Without a leaf plan the points are taken on a sphere at this share of a round cage's
#: radius, their leaves of this flatness (a mesh well inside its cage).
ASSUMED_DEPTH = 0.8
ASSUMED_FLATNESS = 0.15

#: A leaf's working set in units of its float64 rows: the rows, the decompositions its
#: refinements may reuse (at most half of them), its blocks and their packed copy.
LEAF_WORKING = 2.0

#: Without a leaf plan, the share of the cage's faces near a leaf of m of n points is
#: taken as NEAR_SURFACE x sqrt(m / n) (at most 1), which decides whether it is built from
#: samples (measured 3.5 at 20,000 points on the bumpy surface of bench_memory.py in its
#: 1,000-face cage; it falls faster with n there, so this overstates the near share).
NEAR_SURFACE = 3.5

#: A nested build's leaf level, seconds per point: the sub-cage kernel on each leaf's near
#: and shaping faces and the leaves' skeletons, NESTED_LEAF_SECONDS + NESTED_LEAF_FACE_SECONDS
#: x F / sqrt(N) (the more faces against the points, the more of them near and shaping a
#: leaf). Fitted on the means of two runs on the shared assets in their own cages and
#: subdivided once (15,002-193,934 points, 98-864 faces, F / sqrt(N) 0.45-3.5, leaves of
#: at most 64 points): measured 10-46 us, the fit 0.89-1.23x the means; the whole build is
#: its set up plus this times :func:`usd_somigliana.compression.level_factor`
#: (``benchmarks/bench_default.py --calibrate`` prints both), the two fits 0.94-1.14x the
#: builds' means where one constant 20 us had been 0.77-1.94x.
NESTED_LEAF_SECONDS = 6.1e-6
NESTED_LEAF_FACE_SECONDS = 9.3e-6

#: A nested build's set up per point (the tree, its far sets, the check's exact rows),
#: besides the probe coefficients (PROBE_COLUMN_SECONDS): measured 1.9-5.0 us.
NESTED_SETUP_SECONDS = 4e-6

#: Fewer points than this are never bound in the nested layout by default: its tree is a
#: few levels, and no such nested bind measured came near the dense one's time.
NESTED_MIN_POINTS = 4096


def nested_build_seconds(n_points: int, n_faces: int) -> float:
    """The estimated seconds of a nested build after its set up: its leaf level
    (:data:`NESTED_LEAF_SECONDS`, :data:`NESTED_LEAF_FACE_SECONDS`) times the level factor
    of :func:`usd_somigliana.compression.level_factor`."""
    faces_per_root = n_faces / max(1.0, float(n_points)) ** 0.5
    leaf = NESTED_LEAF_SECONDS + NESTED_LEAF_FACE_SECONDS * faces_per_root
    return n_points * leaf * level_factor(n_points, n_faces)


# --- the decision ------------------------------------------------------------------------

#: By default (``min_ratio`` at least :data:`MIN_RATIO`) a compression predicted slower
#: than the dense bind is not stored, however much smaller it would be: the default bind
#: never takes longer than a dense one. The exception is a dense bind that would not fit
#: in the free memory (``free_bytes``) where the compressed one would: that one is stored
#: compressed, slower or not, as no dense bind could run. Measured before this rule, the
#: default stored slower compressions from 4x smaller: meshes hugging their cages bound
#: 2-4x slower for files 2-5x smaller (beast, 113,546 points in 416 faces: 5.5x smaller,
#: 3.1-3.9x slower).
SLOW_COMPRESSION = "only where the dense bind would not fit in the free memory"

#: The estimate of a compressed bind's time errs long, up to this factor (measured: the
#: 300,000-point scene of bench_scale.py estimated 1.09x the dense bind, measured faster).
#: A compression estimated slower by less is not refused on the estimate: the bind times
#: its first leaves against the dense kernel on the same points and decides on that
#: (``BindEstimate.speed_check``, :func:`usd_somigliana.compression.compress`).
ESTIMATE_SLACK = 2.0

#: A Somigliana bind with a tolerance tries the nested layout (docs/theory.md section 9)
#: where its estimate (:func:`nested_build_seconds`) is within this factor of the dense
#: bind's, the estimate's error (above); the build itself then decides on its first leaves, and gives
#: up where they do not predict a bind well within the dense estimate
#: (:func:`usd_somigliana.compression.compress_nested`, ``budget=``; the headroom is
#: ``compression.nested_build.HEADROOM``). Where it gives up the prim is stored dense;
#: ``BindEstimate.fallback`` is the estimate without the nested layout.
NESTED_SLACK = 1.3


@dataclass(frozen=True)
class BindEstimate:
    """What a bind is predicted to cost (:func:`estimate_bind`).

    Attributes
    ----------
    kind : str
    n_points, n_cage_vertices, n_cage_faces : int
        ``n_points`` summed over the prims.
    tolerance : float or None
        The tolerance asked for (None: dense).
    compressed : bool
        Whether the bind stores compressed coordinates (for several prims: any of them).
    seconds : float
        The bind's wall time, writing its layer included.
    peak_bytes : int
        Memory the bind adds to the process at its peak.
    stored_bytes : int
        Bytes of the coordinate arrays it stores.
    dense_bytes : int
        Bytes of the dense float32 arrays (exact: N (nv V + nf F) 4).
    dense_seconds, dense_peak_bytes : float, int
        The same bind stored dense.
    compressed_bytes, compressed_seconds, compressed_peak_bytes : int, float, int or None
        The same bind compressed (None without a tolerance).
    reason : str
        Why a bind with a tolerance stores dense ("" otherwise): a clause such as
        ``would not be 2x smaller than dense (about 1.6x)``.
    parts : tuple of BindEstimate
        One estimate per prim, when there are several.
    speed_check : bool
        Compressed, though estimated slower than dense by less than
        :data:`ESTIMATE_SLACK`: the bind times its first leaves against the dense kernel
        on the same points and stores dense if compression is slower.
    nested : bool
        The bind builds the nested layout (formatVersion 3), within ``nested_budget``
        seconds: ``seconds``, ``stored_bytes`` and ``peak_bytes`` are its estimate. Where
        the build gives up the bind stores dense (flat blocks would be slower still), or,
        without a budget, does what ``fallback`` says.
    nested_seconds : float or None
        The nested layout's estimated bind (Somigliana coordinates with a tolerance, at
        least :data:`NESTED_MIN_POINTS` points; None otherwise).
    nested_budget : float or None
        The dense bind's estimated seconds, which the nested build races (a bind times the
        dense bind on a sample of the points and gives the build that as its budget), or
        None: no limit (the dense bind would not fit in the free memory).
    fallback : BindEstimate or None
        With ``nested``: the estimate of this prim without the nested layout (dense or
        flat blocks; what a bind on a cluster does, and one without a budget whose nested
        build fails).
    """

    kind: str
    n_points: int
    n_cage_vertices: int
    n_cage_faces: int
    tolerance: float | None
    compressed: bool
    seconds: float
    peak_bytes: int
    stored_bytes: int
    dense_bytes: int
    dense_seconds: float
    dense_peak_bytes: int
    compressed_bytes: int | None = None
    compressed_seconds: float | None = None
    compressed_peak_bytes: int | None = None
    reason: str = ""
    parts: tuple = field(default=(), repr=False)
    speed_check: bool = False
    nested: bool = False
    nested_seconds: float | None = None
    nested_budget: float | None = None
    fallback: BindEstimate | None = field(default=None, repr=False)

    @property
    def ratio(self) -> float | None:
        """Dense over compressed bytes, as predicted (None without a tolerance)."""
        if self.compressed_bytes is None:
            return None
        return self.dense_bytes / max(1, self.compressed_bytes)

    def describe(self) -> str:
        """One line: ``somigliana bind of 1,728 points to a 10,242-vertex, 20,480-face cage:
        about 17 s, 1,846.2 MiB at its peak, storing 1,620.1 MiB dense (...)``."""
        how = "nested" if self.nested else "compressed" if self.compressed else "dense"
        line = (f"{self.kind} bind of {self.n_points:,} points to a "
                f"{self.n_cage_vertices:,}-vertex, {self.n_cage_faces:,}-face cage: about "
                f"{seconds_text(self.seconds)}, {size_text(self.peak_bytes)} at its peak, "
                f"storing {size_text(self.stored_bytes)} {how}")
        if self.compressed and self.ratio is not None:
            line = (f"{line} (about {self.ratio:.1f}x smaller than dense, in "
                    f"{self.seconds / max(self.dense_seconds, 1e-9):.1f}x its time)")
            if self.nested_budget is not None:
                line += (", where its first leaves predict a bind well within the dense "
                         "one's, timed on a sample")
            return line
        if self.reason:
            return f"{line} (compressed, its coordinates {self.reason})"
        return line


def estimate_bind(n_points, n_cage_vertices: int, n_cage_faces: int,
                  kind: str = "somigliana", tolerance: float | None = None, *,
                  min_ratio: float | None = MIN_RATIO, leaves=None,
                  threads: int | None = None, free_bytes: int | None = None) -> BindEstimate:
    """Predict a bind's time, peak memory and stored size before it starts.

    Parameters
    ----------
    n_points : int >= 0, or sequence of them
        The points to bind; one count per prim for a bind of several (their estimates are
        summed: the prims' arrays are all held until they are authored).
    n_cage_vertices, n_cage_faces : int > 0
        The cage's vertices and triangles.
    kind : {"somigliana", "green", "meanValue"}, default "somigliana"
    tolerance : float in [0, 0.1), optional
        As :func:`usd_somigliana.usd.bind`: None or 0 stores dense; otherwise compressed
        where that pays (see ``min_ratio``).
    min_ratio : float >= 1 or None, default 2
        As :func:`usd_somigliana.usd.bind`: a prim predicted less than this many times
        smaller compressed is stored dense; and, with ``min_ratio`` at least the default,
        one whose compressed bind is predicted slower than dense, unless its dense bind
        would not fit in ``free_bytes`` (:data:`SLOW_COMPRESSION`). None compresses every
        prim.
    leaves : LeafPlan, or sequence of them (or None) per prim, optional
        :func:`usd_somigliana.compression.leaf_plan` of the points: their leaves, whether
        each is built from samples, and how far each is from each column group. None
        assumes points on a sphere well inside a round cage (:data:`ASSUMED_DEPTH`).
    threads : int > 0, optional
        Cores the bind runs on (default: those numba uses).
    free_bytes : int, optional
        The memory free for the bind (:func:`free_memory`; the USD bind passes it): a dense
        bind whose peak would exceed it leaves compression the only way, slower or not.
        None: not considered (a slower compression is never chosen by default).

    Returns
    -------
    BindEstimate

    Raises
    ------
    ValueError
        If a count is negative or not an integer, the cage has no faces, ``kind`` is not
        a kind, ``tolerance`` is out of range or ``leaves`` does not match ``n_points``.

    Examples
    --------
    >>> from usd_somigliana.estimate import estimate_bind
    >>> e = estimate_bind(1728, 642, 1280)
    >>> e.dense_bytes == 1728 * (10 * 642 + 7 * 1280) * 4, e.compressed
    (True, False)
    """

    entry = kind_entry(kind, "kind")
    tolerance = check_tolerance(tolerance)
    for name, value in (("n_cage_vertices", n_cage_vertices), ("n_cage_faces", n_cage_faces)):
        if not _is_count(value) or value < 1:
            raise ParameterError(name, f"must be a positive integer; got {value!r}")
    several = not _is_count(n_points)
    if several and not isinstance(n_points, (list, tuple, np.ndarray)):
        raise ParameterError("n_points", f"must be an integer >= 0 or a sequence of them; "
                                         f"got {n_points!r}")
    counts = list(n_points) if several else [n_points]
    for n in counts:
        if not _is_count(n) or n < 0:
            raise ParameterError("n_points", f"must be integers >= 0; got {n!r}")
    plans = list(leaves) if several and leaves is not None else [leaves] * len(counts)
    if len(plans) != len(counts):
        raise ParameterError("leaves", f"must give one leaf plan per prim: {len(counts)} "
                                       f"prims, {len(plans)} plans")
    if threads is None:
        threads = thread_count()
    threads = max(1, int(threads))
    parts = [_one_prim(entry, int(n), int(n_cage_vertices), int(n_cage_faces), tolerance,
                       min_ratio, plan, threads, free_bytes)
             for n, plan in zip(counts, plans)]
    if not several:
        return parts[0]
    return _sum(parts)


def _is_count(value) -> bool:
    import numbers

    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _one_prim(entry, n: int, V: int, F: int, tolerance, min_ratio, plan,
              threads: int, free_bytes: int | None = None) -> BindEstimate:
    nv, nf = entry.field_counts(3)
    width = nv * V + nf * F
    speed = CALIBRATION_CORES / threads
    dense_bytes = 4 * n * width
    dense_seconds = (n * F * PAIR_SECONDS[entry.name] + dense_bytes * STORE_BYTE_SECONDS) * speed
    step = max(64, min(DEFAULT_CHUNK, CHUNK_BYTES // max(1, 8 * width)))
    step = min(step, max(n, 1))
    dense_peak = dense_bytes + _dense_working(step, width, F)
    common = {"kind": entry.name, "n_points": n, "n_cage_vertices": V, "n_cage_faces": F,
              "tolerance": tolerance, "dense_bytes": dense_bytes,
              "dense_seconds": dense_seconds, "dense_peak_bytes": dense_peak}
    if tolerance is None:
        return BindEstimate(compressed=False, seconds=dense_seconds, peak_bytes=dense_peak,
                            stored_bytes=dense_bytes, **common)
    stored, seconds, peak = _compressed(entry, n, V, F, width, plan, threads, speed)
    ratio = dense_bytes / max(1, stored)
    reason = ""
    # no dense bind could run, a compressed one can: compression, slower or not
    only_compressed = free_bytes is not None and dense_peak > free_bytes >= peak
    if min_ratio is not None and n:
        if ratio * RATIO_ERROR < min_ratio:
            reason = (f"would not be {min_ratio:g}x smaller than dense (about {ratio:.1f}x, "
                      f"estimated)")
        elif (min_ratio >= MIN_RATIO and seconds > ESTIMATE_SLACK * dense_seconds
              and not only_compressed):
            reason = (f"would bind about {seconds / max(dense_seconds, 1e-9):.1f}x slower "
                      f"than dense, for a file about {ratio:.1f}x smaller (the default never "
                      f"binds slower than dense: a slower compression is stored "
                      f"{SLOW_COMPRESSION}, estimated; min_ratio=None or --min-ratio 1 "
                      f"compresses anyway)")
    chosen = not reason
    # slower on the estimate but within its error: the bind measures its first leaves
    speed_check = bool(chosen and min_ratio is not None and min_ratio >= MIN_RATIO and n
                       and seconds > dense_seconds
                       and not only_compressed)
    flat = BindEstimate(compressed=chosen, seconds=seconds if chosen else dense_seconds,
                        peak_bytes=peak if chosen else dense_peak,
                        stored_bytes=stored if chosen else dense_bytes,
                        compressed_bytes=stored, compressed_seconds=seconds,
                        compressed_peak_bytes=peak, reason=reason, speed_check=speed_check,
                        **common)
    if entry.name != "somigliana" or n < NESTED_MIN_POINTS:
        return flat
    nested = (PROBE_COLUMN_SECONDS[entry.name] * width + stored * STORE_BYTE_SECONDS
              + n * NESTED_SETUP_SECONDS + nested_build_seconds(n, F)) * speed
    if nested > NESTED_SLACK * dense_seconds and not only_compressed:
        return dataclasses.replace(flat, nested_seconds=nested)
    # the nested layout's size and peak taken as the flat blocks' (it measured 0.9-3x
    # smaller than them on the scenes measured: bench_scale.py)
    return dataclasses.replace(flat, compressed=True, seconds=nested, peak_bytes=peak,
                               stored_bytes=stored, reason="", speed_check=False,
                               nested=True, nested_seconds=nested,
                               nested_budget=None if only_compressed else dense_seconds,
                               fallback=flat)


def _dense_working(step: int, width: int, F: int) -> int:
    return int(FIXED_BYTES + CHUNK_COPIES * 8 * step * width + CHUNK_FACE_BYTES * step * F)


def _compressed(entry, n: int, V: int, F: int, width: int, plan, threads: int,
                speed: float) -> tuple[int, float, int]:
    """(stored bytes, seconds, peak bytes) of a compressed bind of n points."""
    if plan is None:
        plan = _assumed_plan(entry, n, V, F, width)
    m = plan.points.astype(np.float64)[:, None]                       # (L, 1)
    cols = plan.columns.astype(np.float64)[None, :]                   # (1, G)
    K, p, c = RANKS[entry.name]
    rank = K * np.maximum(plan.separation, 1e-6) ** p * (1.0 + c * plan.flatness[:, None])
    limit = m * cols / (m + cols)
    stored = 4.0 * float(np.where(rank >= limit, m * cols, rank * (m + cols)).sum())
    work = (m * cols * (np.minimum(rank, limit) + SKETCH_EXTRA)).sum(axis=1)    # (L,)
    entries = plan.points * float(width)
    whole = ~plan.sampled
    seconds = PROBE_COLUMN_SECONDS[entry.name] * width + float(
        (whole * (plan.points * F * PAIR_SECONDS[entry.name] + WHOLE_RANK_SECONDS * work
                  + CHECK_SECONDS * PROBE_COLUMNS[entry.name] * entries)).sum()
        + (plan.sampled * (SAMPLED_ENTRY_SECONDS * entries + SAMPLED_RANK_SECONDS * work))
        .sum())
    leaves, groups = len(plan.points), len(plan.columns)
    indices = 4 * (n + leaves + 1 + width + groups + 1 + 2 * leaves * groups)
    stored = int(stored + indices)
    seconds = (seconds + stored * STORE_BYTE_SECONDS) * speed
    probes = 4 * PROBE_COLUMNS[entry.name] * width
    rows = 8 * int(plan.points.max(initial=0)) * width
    working = FIXED_BYTES + probes + min(threads, leaves) * LEAF_WORKING * rows
    peak = int(max(PROBE_BUILD_BYTES * width, stored + working))
    return stored, seconds, peak


def _assumed_plan(entry, n: int, V: int, F: int, width: int) -> LeafPlan:
    """A leaf plan for points on a sphere at :data:`ASSUMED_DEPTH` of a round cage's
    radius (no geometry given): leaves and groups as round patches of their share of the
    spheres' areas, spread evenly (Fibonacci lattices), the leaves of
    :data:`ASSUMED_FLATNESS`."""
    nv, nf = entry.field_counts(3)
    size = leaf_points(width)
    count = -(-n // size) if n else 0
    points = np.full(count, size, dtype=np.int64)
    if count:
        points[-1] = n - size * (count - 1)
    centres, radii, columns = [], [], []
    for elements, fields in ((V, nv), (F, nf)):
        if fields:
            cells = -(-elements // GROUP_ELEMENTS)
            centres.append(_lattice(cells))
            radii.append(np.full(cells, 2.0 / np.sqrt(cells)))      # 4 pi / cells = pi r^2
            columns.append(np.full(cells, fields * elements // cells))
    centres, radii = np.vstack(centres), np.concatenate(radii)
    leaf_centres = ASSUMED_DEPTH * _lattice(count)
    leaf_radii = 2.0 * ASSUMED_DEPTH * np.sqrt(points / max(n, 1))
    gap = np.linalg.norm(leaf_centres[:, None] - centres[None], axis=2)
    separation = (leaf_radii[:, None] + radii[None]) / np.maximum(gap, 1e-12)
    share = min(1.0, NEAR_SURFACE * float(np.sqrt(size / max(n, 1))))
    return LeafPlan(points=points, near_share=np.full(count, share),
                    sampled=np.array([builds_from_samples(entry.name, int(k), share)
                                      for k in points], dtype=bool),
                    flatness=np.full(count, ASSUMED_FLATNESS),
                    separation=separation.astype(np.float32),
                    columns=np.concatenate(columns).astype(np.int64))


def _lattice(count: int) -> np.ndarray:
    """(count, 3) unit vectors spread evenly over the sphere (a Fibonacci lattice)."""
    i = np.arange(count) + 0.5
    polar = np.arccos(1.0 - 2.0 * i / max(count, 1))
    azim = np.pi * (1.0 + 5.0 ** 0.5) * i
    return np.c_[np.cos(azim) * np.sin(polar), np.sin(azim) * np.sin(polar), np.cos(polar)]


def _sum(parts: list) -> BindEstimate:
    """One estimate of several prims' binds, done one after another: times and sizes add;
    the peak is every prim's arrays plus the largest working set."""
    first = parts[0]

    def total(name):
        values = [getattr(p, name) for p in parts]
        return None if any(v is None for v in values) else sum(values)

    held = sum(p.stored_bytes for p in parts)
    working = max(p.peak_bytes - p.stored_bytes for p in parts)
    dense_working = max(p.dense_peak_bytes - p.dense_bytes for p in parts)
    compressed_peak = None
    if all(p.compressed_peak_bytes is not None for p in parts):
        compressed_peak = total("compressed_bytes") + max(
            p.compressed_peak_bytes - p.compressed_bytes for p in parts)
    reasons = sorted({p.reason for p in parts if p.reason})
    return BindEstimate(
        kind=first.kind, n_points=sum(p.n_points for p in parts),
        n_cage_vertices=first.n_cage_vertices, n_cage_faces=first.n_cage_faces,
        tolerance=first.tolerance, compressed=any(p.compressed for p in parts),
        seconds=total("seconds"), peak_bytes=held + working, stored_bytes=held,
        dense_bytes=total("dense_bytes"), dense_seconds=total("dense_seconds"),
        dense_peak_bytes=total("dense_bytes") + dense_working,
        compressed_bytes=total("compressed_bytes"),
        compressed_seconds=total("compressed_seconds"),
        compressed_peak_bytes=compressed_peak,
        reason="; ".join(reasons) if not any(p.compressed for p in parts) else "",
        parts=tuple(parts), speed_check=any(p.speed_check for p in parts),
        nested=any(p.nested for p in parts), nested_seconds=total("nested_seconds"),
        nested_budget=total("nested_budget"))


def check_free_memory(estimate: BindEstimate, force: bool = False,
                      what: str = "this bind") -> None:
    """Refuse a bind whose estimated peak exceeds the free memory, before it starts.

    Raises
    ------
    ValueError
        Unless ``force``, if :func:`free_memory` is known and below
        ``estimate.peak_bytes``: one line naming the estimate, the free memory and
        ``force=True`` (``--force`` on the command line).
    """
    if force:
        return
    free = free_memory()
    if free is None or estimate.peak_bytes <= free:
        return
    raise ValueError(f"{what} is estimated to need {size_text(estimate.peak_bytes)} at its "
                     f"peak ({estimate.describe()}), more than the "
                     f"{size_text(free)} of free memory; bind fewer points or pass "
                     f"force=True (--force) to bind anyway")
