"""Compressed bindings: the binding rows stored as low-rank blocks, within a tolerance.

A dense binding is N x B numbers (B = nv V + nf F). Its columns are smooth functions of
the point away from the cage elements that shape them, so blocks that pair a cluster of
points with a group of cage elements have low numerical rank, near ones included (measured:
docs/theory.md section 9). This module stores the rows that way:

- the points (the ones the kernels evaluate: anchors for points bound outside) are split by
  a kd split into leaves of at most :func:`leaf_points` (:data:`LEAF_POINTS`); the cage
  vertices and faces into groups of at most :data:`GROUP_ELEMENTS` by a kd split of their
  positions, the columns of a group being all fields of its elements;
- every (leaf, group) block is stored as ``U @ Vt`` (a truncated randomized SVD whose
  singular values above ``TRUNCATION x tolerance x`` the leaf's largest entry are kept),
  or dense where that is not smaller;
- a leaf small against the cage is built from samples of its entries (``_sampled``: the
  kernels compute each face's own terms for only the faces it needs, and whole rows for a
  few points); other leaves' rows are computed by the dense kernels one leaf at a time.
  Either way the dense (N, B) matrix never exists: memory is the compressed binding plus
  one leaf's rows per thread (at most :data:`LEAF_BYTES`: wide cages get smaller leaves)
  and their factorizations, and the probe coefficients of the check (B x Q float32);
- the leaves are compressed in batches of :data:`LEAF_BATCH`, one thread per core here
  or one task per batch on a cluster (:func:`compress_batch`), with the same result;
- the blocks are held, and stored in files, as the flat arrays of :data:`LAYOUT_ARRAYS`
  (:meth:`CompressedBinding.layout`, :meth:`CompressedBinding.from_layout`).

What is bounded and how: see :func:`compress`. Every leaf is checked a posteriori against
probe motions of the cage, on its samples (a leaf built from samples) or on every one of its
points; a leaf that fails is compressed again with a ten times smaller truncation, and
stored dense after :data:`REFINEMENTS` tries.
"""

from __future__ import annotations

import itertools
import math
import os
import threading
from dataclasses import dataclass

import numpy as np

from . import _sampled
from .checks import ParameterError
from .signals import check_terminated

__all__ = [
    "DEFAULT_TOLERANCE",
    "GROUP_ELEMENTS",
    "LAYOUT_ARRAYS",
    "LEAF_BATCH",
    "LEAF_BYTES",
    "LEAF_POINTS",
    "MAX_TOLERANCE",
    "MIN_RATIO",
    "REFINEMENTS",
    "TRUNCATION",
    "CompressedBinding",
    "LeafPlan",
    "builds_from_samples",
    "check_tolerance",
    "compress",
    "compress_batch",
    "factor_problems",
    "layout_problems",
    "leaf_plan",
    "leaf_points",
]

#: Points per leaf at most (the rows one kernel call computes).
LEAF_POINTS = 1024

#: Bytes of a leaf's float64 rows at most: in wide cages leaves hold fewer points than
#: LEAF_POINTS, so that a leaf's working set (its rows, the blocks' factorizations kept for
#: its refinements, its stored blocks) does not grow with the cage. 1,024 rows of a
#: 1,000-face Somigliana cage are 94 MiB (their leaves keep 1,024 points); of a 20,480-face
#: cage 1.9 GiB, which made the compressed bind of 1,728 points there peak at 6.5 GiB with
#: two threads (68 points a leaf now).
LEAF_BYTES = 128 << 20

#: Points per leaf at least, however wide the rows.
MIN_LEAF_POINTS = 32

#: Cage vertices or faces per column group at most.
GROUP_ELEMENTS = 64

#: Singular values kept: above TRUNCATION x tolerance x the leaf's largest |entry|
#: (measured: 0.1 keeps the deformed points within a third to a half of the tolerance).
TRUNCATION = 0.1

#: Tries of a leaf that fails its check (each with a ten times smaller truncation) before it
#: is stored dense.
REFINEMENTS = 2

#: Tolerances at or above this are refused (a tenth of the cage is no longer a deformer).
MAX_TOLERANCE = 0.1

#: The share of the tolerance the a-posteriori check allows on the probe motions, leaving
#: the rest for motions between them.
CHECK_SHARE = 0.5

#: The tolerance ``usdsomigliana bind`` compresses with unless told (``--tolerance``).
DEFAULT_TOLERANCE = 1e-5

#: The least saving (dense size over compressed size) a ``min_ratio`` bind asks for by
#: default (``usdsomigliana bind --tolerance``): below it the binding is stored dense.
MIN_RATIO = 2.0

#: Leaves one batch compresses (one task of a cluster; the ranks of a leaf's blocks are
#: the first guesses of the next leaf's in the batch).
LEAF_BATCH = 8

#: Leaves of the Somigliana and Green kinds are built from sampled entries (module
#: ``_sampled``), computing only the faces they need; False computes every entry.
SAMPLED = True

#: Leaves compressed first, spread over the points, to estimate the saving before the rest
#: (a ``min_ratio`` compression gives up early when the estimate falls short of it).
SAMPLE_LEAVES = 4

#: The storage layout of a compressed binding: flat arrays that hold it without any Python
#: object (what the USD layer stores, docs/schema.md). Integer arrays, then the two float
#: arrays of factors:
#:
#: - ``rowOrder`` (N,): the points in leaf order (a permutation of 0..N-1);
#: - ``leafStarts`` (L + 1,): leaf l holds rows ``rowOrder[leafStarts[l]:leafStarts[l+1]]``;
#: - ``columnOrder`` (B,): the columns in group order (a permutation of 0..B-1);
#: - ``groupStarts`` (G + 1,): group g is ``columnOrder[groupStarts[g]:groupStarts[g+1]]``;
#: - ``blockGroups`` (L G,): leaf-major, each leaf's blocks list every group once;
#: - ``blockRanks`` (L G,): the rank of each block, or -1 for a block stored dense;
#: - ``leftFactors``: per leaf, its (m, K) columns row-major, K the sum over its blocks of
#:   the rank (the dense block itself for -1: its group's width), in block order;
#: - ``rightFactors``: per low-rank block in block order, its (rank, width) rows row-major.
LAYOUT_ARRAYS = ("rowOrder", "leafStarts", "columnOrder", "groupStarts", "blockGroups",
                 "blockRanks", "leftFactors", "rightFactors")


def check_tolerance(tolerance, name: str = "tolerance") -> float | None:
    """None (dense, exact), or a real number in (0, :data:`MAX_TOLERANCE`); 0 means None."""
    if tolerance is None:
        return None
    if isinstance(tolerance, (bool, np.bool_)) or not isinstance(
            tolerance, (int, float, np.integer, np.floating)):
        raise ParameterError(name, f"must be None or a number in [0, {MAX_TOLERANCE:g}); got "
                                   f"{tolerance!r}")
    value = float(tolerance)
    if not (math.isfinite(value) and 0.0 <= value < MAX_TOLERANCE):
        raise ParameterError(name, f"must be None or a number in [0, {MAX_TOLERANCE:g}) (a "
                                   f"fraction of the cage's extent); got {tolerance!r}")
    return value or None


# --- clusters ----------------------------------------------------------------------------

def _kd_leaves(positions: np.ndarray, size: int) -> list[np.ndarray]:
    """Index sets of at most ``size`` positions, by cutting the longest box side. Each cut
    leaves a whole number of full sets on one side (the nearest to halving), so all sets
    but one are full: ceil(n / size) of them."""
    out, todo = [], [np.arange(len(positions))]
    while todo:
        idx = todo.pop()
        if len(idx) <= size:
            out.append(idx)
            continue
        p = positions[idx]
        axis = int(np.argmax(np.ptp(p, axis=0)))
        order = np.argsort(p[:, axis], kind="stable")
        cut = size * (-(-len(idx) // size) // 2)
        todo += [idx[order[cut:]], idx[order[:cut]]]
    return out


def leaf_points(width: int) -> int:
    """Points per leaf at most for rows of ``width`` numbers: :data:`LEAF_POINTS`, fewer
    where their float64 rows would exceed :data:`LEAF_BYTES` (at least
    :data:`MIN_LEAF_POINTS`)."""
    return min(LEAF_POINTS, max(MIN_LEAF_POINTS, LEAF_BYTES // (8 * max(1, width))))


@dataclass(frozen=True)
class LeafPlan:
    """How :func:`compress` cuts points into leaves and columns into groups, and how far
    apart they are (:func:`leaf_plan`): what an estimate of the compressed binding's size
    and time reads (:func:`usd_somigliana.estimate.estimate_bind`).

    Attributes
    ----------
    points : (L,) int array
        Points per leaf.
    near_share : (L,) float array
        The share of the cage's faces near each leaf (the test of ``_sampled``).
    sampled : (L,) bool array
        Whether each leaf is built from samples (before its check; one that fails it is
        computed whole).
    flatness : (L,) float array
        sqrt(smallest / largest eigenvalue) of each leaf's point covariance: 0 for points
        on a plane, 1 for a round blob.
    separation : (L, G) float32 array
        Per leaf and column group, the sum of their radii (half box diagonals; a face
        group's grown by its largest face radius) over the distance between their box
        centres: below 1 they are apart, above it they overlap.
    columns : (G,) int array
        Columns per group (vertex groups, then face groups).
    """

    points: np.ndarray
    near_share: np.ndarray
    sampled: np.ndarray
    flatness: np.ndarray
    separation: np.ndarray
    columns: np.ndarray


def leaf_plan(kind_name: str, cage, points: np.ndarray) -> LeafPlan:
    """The leaves and groups :func:`compress` would make of ``points`` in ``cage``, and
    their geometry (:class:`LeafPlan`), computing nothing of the binding. ``points`` are
    the ones the kernels evaluate (a bind's own points serve for an estimate); ``cage`` a
    validated :class:`usd_somigliana.cage.Cage`. Cheap: a kd split of the points, then
    per leaf a covariance and one distance per face and per group."""
    from .kinds import kind

    nv, nf = kind(kind_name).field_counts(3)
    width = nv * cage.n_vertices + nf * cage.n_faces
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    centroids, radii = _sampled.face_spheres(cage)
    centres, reach, columns = [], [], []
    for elements, positions, _, fields, grow in _element_groups(cage, nv, nf, centroids,
                                                                 radii):
        lo, hi = positions[elements].min(axis=0), positions[elements].max(axis=0)
        centres.append(0.5 * (lo + hi))
        reach.append(0.5 * float(np.linalg.norm(hi - lo)) + (grow[elements].max()
                                                               if grow is not None else 0.0))
        columns.append(fields * len(elements))
    leaves = _kd_leaves(points, leaf_points(width)) if len(points) else []
    counts, shares, flat = [], [], []
    separation = np.zeros((len(leaves), len(columns)), dtype=np.float32)
    for i, leaf in enumerate(leaves):
        x = points[leaf]
        share = float(_sampled.near_faces(centroids, radii, x)[0].mean())
        lo, hi = x.min(axis=0), x.max(axis=0)
        gap = np.linalg.norm(np.asarray(centres) - 0.5 * (lo + hi), axis=1)
        separation[i] = (0.5 * np.linalg.norm(hi - lo) + np.asarray(reach)) / np.maximum(
            gap, 1e-300)
        spread = np.linalg.eigvalsh(np.cov(x.T)) if len(x) > 1 else np.zeros(3)
        flat.append(float(np.sqrt(max(spread[0], 0.0) / spread[2])) if spread[2] > 0 else 0.0)
        counts.append(len(leaf))
        shares.append(share)
    return LeafPlan(
        points=np.asarray(counts, dtype=np.int64), near_share=np.asarray(shares),
        sampled=np.array([builds_from_samples(kind_name, m, a) for m, a in zip(counts, shares)],
                         dtype=bool),
        flatness=np.asarray(flat), separation=separation,
        columns=np.asarray(columns, dtype=np.int64))


def _element_groups(cage, nv: int, nf: int, centroids=None, radii=None):
    """Yield (element indices, their positions, their first column, columns per element,
    per-element growth of the group's radius or None) of each column group: kd cells of
    at most GROUP_ELEMENTS vertices, then (when ``nf``) of face centroids."""
    for leaf in _kd_leaves(cage.points, GROUP_ELEMENTS):
        yield np.sort(leaf), cage.points, 0, nv, None
    if nf:
        if centroids is None:
            centroids = cage.points[cage.faces].mean(axis=1)
        for leaf in _kd_leaves(centroids, GROUP_ELEMENTS):
            yield np.sort(leaf), centroids, nv * cage.n_vertices, nf, radii


def builds_from_samples(kind_name: str, n_points: int, near_share: float) -> bool:
    """Whether a leaf of ``n_points`` of this kind, with this share of the cage's faces
    near it, is built from samples (before its check), or computed whole."""
    return bool(SAMPLED and kind_name in _sampled.KINDS
                and _sampled.from_samples(n_points, near_share))


def _column_groups(cage, nv: int, nf: int) -> list[np.ndarray]:
    """The column index sets of the element groups (vertex groups, then face groups)."""
    return [(first + fields * elements[:, None] + np.arange(fields)).ravel()
            for elements, _, first, fields, _ in _element_groups(cage, nv, nf)]


# --- probes ------------------------------------------------------------------------------

def _probe_motions(cage) -> np.ndarray:
    """(5, V, 3) cage motions: 90-degree bend, 90-degree twist, 2x stretch, all three at
    once, and a similarity (rotation, 1.5x scale, translation)."""
    v = cage.points
    c = v.mean(axis=0)
    axis = int(np.argmax(np.ptp(v, axis=0)))
    a, b = [i for i in range(3) if i != axis]
    z = (v[:, axis] - v[:, axis].min()) / max(np.ptp(v[:, axis]), 1e-300)

    def move(bend, twist, stretch):
        w = v - c
        t = twist * z
        ct, st = np.cos(t), np.sin(t)
        w[:, a], w[:, b] = ct * w[:, a] - st * w[:, b], st * w[:, a] + ct * w[:, b]
        w[:, axis] *= 1.0 + (stretch - 1.0) * z
        t = bend * z
        cb, sb = np.cos(t), np.sin(t)
        w[:, b], w[:, axis] = cb * w[:, b] - sb * w[:, axis], sb * w[:, b] + cb * w[:, axis]
        return w + c

    q = np.pi / 2
    rot = np.array([[0.36, -0.48, 0.8], [0.8, 0.6, 0.0], [-0.48, 0.64, 0.6]])
    similar = 1.5 * (v - c) @ rot.T + c + 0.3 * np.ptp(v, axis=0)
    return np.stack([move(q, 0, 1), move(0, q, 1), move(0, 0, 2), move(q, q, 2), similar])


def _probe_variants(kind: str, cage):
    """Yield (B, k) float64 coefficients of the probe motions: per variant and motion
    (Somigliana; one motion at a time holds a fifth of what all five do: the local
    variants peaked at 0.57 GB in a 20,480-face cage) or all at once (the others). Each
    column is scaled to the displacement a unit error in it makes (points-space columns
    x 1; for the local Somigliana variant the 3x3 system's columns x the cage's extent,
    and all x 2, a bound of ||M^-1||)."""
    from .cage_motion import frame_quantities, green_face_terms
    from .evaluation import coefficient_matrix

    frames = _probe_motions(cage)
    extent = float(np.ptp(cage.points, axis=0).max())
    if kind == "somigliana":
        for nu in (0.0, 0.45):
            for blend in (0.0, 1.0):
                for bulge in (0.0, 2.0):
                    for frame in frames:         # one at a time: a fifth of the memory
                        one = frame[None]
                        fq = frame_quantities(cage, one, poisson_ratio=nu, bulge=bulge,
                                              blend=blend)
                        C = coefficient_matrix(cage, one, fq, nu)
                        if C.shape[1] == 12:
                            C[:, :9] *= extent
                            C *= 2.0
                        yield C
        return
    center = frames.mean(axis=1)
    vertex = frames - center[:, None, :]                              # (f, V, 3)
    parts = [vertex]
    if kind == "green":
        normals, stretch = green_face_terms(cage, frames)
        parts.append(stretch[..., None] * normals)                    # (f, F, 3)
    stacked = np.concatenate(parts, axis=1)                           # (f, V [+ F], 3)
    yield stacked.transpose(1, 0, 2).reshape(stacked.shape[1], -1)


#: Storage of the probe coefficients. The check multiplies both the exact rows and the
#: stored factors by them in float64, so their rounding only moves the probe motions by
#: 6e-8 of themselves; float32 halves the one array of the check that grows with the cage
#: alone (B x Q: 195 MB for Somigliana in a 20,480-face cage, Q = 198).
PROBE_DTYPE = np.float32


def _probe_coefficients(kind: str, cage, groups: list) -> list[np.ndarray]:
    """Per column group, the (n_g, Q) :data:`PROBE_DTYPE` coefficients of the probe motions
    at its columns (:func:`_probe_variants`). Columns that repeat (variants that share them:
    102 of 300 for Somigliana) are kept once, in the order they first come: the check takes
    the largest error over them. Repeats are found by a 128-bit hash of each float64 column
    (-0.0 taken as 0.0), not by sorting the (B, 300) matrix: in a 20,480-face cage
    ``numpy.unique(axis=1)`` took 25 of the probes' 40 s, and they peaked at 2.8 GB
    (now 6 s and 0.39 GB, 0.19 GB of it kept)."""
    import hashlib

    seen, kept = set(), []
    for C in _probe_variants(kind, cage):
        for j in range(C.shape[1]):
            column = C[:, j] + 0.0
            key = hashlib.blake2b(column.tobytes(), digest_size=16).digest()
            if key not in seen:
                seen.add(key)
                kept.append(column.astype(PROBE_DTYPE))
        del C
    out = [np.empty((len(cols), len(kept)), dtype=PROBE_DTYPE) for cols in groups]
    for q, column in enumerate(kept):
        for cols, block in zip(groups, out):
            block[:, q] = column[cols]
        kept[q] = None                   # each column freed once copied out
    return out


# --- the compressed binding --------------------------------------------------------------

class CompressedBinding:
    """Binding rows stored as low-rank and dense blocks (see :func:`compress`).

    Takes the place of a dense binding of its kind everywhere a binding goes
    (:func:`usd_somigliana.deform` with the same options and batching).

    Attributes
    ----------
    kind : {"somigliana", "green", "meanValue"}
    cage : Cage
    points : (N, 3) float64 array
    extension : Extension or None
        The points bound outside, on or in an overlap of the cage, as in dense bindings.
    tolerance : float
        The bound the compression was made for (see :func:`compress`).
    nbytes : int
        Bytes of the stored numbers (blocks and indices).
    dense_nbytes : int
        Bytes of the dense binding of the same kind and dtype (N B itemsize).
    ratio : float
        dense_nbytes / nbytes.
    """

    def __init__(self, kind, cage, points, tolerance, dtype, row_order, leaf_starts,
                 column_groups, leaves, extension=None):
        self.kind, self.cage, self.points = kind, cage, points
        self.tolerance, self._dtype = tolerance, np.dtype(dtype)
        self.row_order, self.leaf_starts = row_order, leaf_starts
        self.column_groups = column_groups
        self.extension = extension
        # storage the compiled product reads: the columns permuted so that every group is a
        # contiguous range; per leaf its stored columns U (m, K) side by side; per block
        # (group, index of its Vt or -1 for dense, rank, row offset in T). The leaves' arrays
        # are kept as computed (no concatenated copy: the binding is held once).
        sizes = [len(g) for g in column_groups]
        self.column_order = (np.concatenate(column_groups) if column_groups
                             else np.zeros(0, dtype=np.int64))
        self.group_starts = np.cumsum([0] + sizes).astype(np.int64)
        self.leaf_u = [np.ascontiguousarray(U, dtype=self._dtype) for U, _ in leaves]
        self.leaf_widths = np.array([U.shape[1] for U in self.leaf_u], dtype=np.int64)
        table, self.block_vt = [], []
        for _, groups in leaves:
            for g, Vt, t_offset in groups:
                if Vt is None:
                    table.append((g, -1, sizes[g], t_offset))
                else:
                    table.append((g, len(self.block_vt), Vt.shape[0], t_offset))
                    self.block_vt.append(np.ascontiguousarray(Vt, dtype=self._dtype))
        self.block_table = np.array(table, dtype=np.int64).reshape(-1, 4)
        self.block_starts = np.cumsum([0] + [len(groups) for _, groups in leaves]).astype(
            np.int64)
        self._typed = None

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_typed"] = None          # numba's typed lists are remade on first use
        return state

    @property
    def dim(self) -> int:
        return 3

    @property
    def n_points(self) -> int:
        return self.points.shape[0]

    @property
    def n_columns(self) -> int:
        return int(sum(len(g) for g in self.column_groups))

    @property
    def dtype(self) -> np.dtype:
        return self._dtype

    @property
    def nbytes(self) -> int:
        arrays = [*self.leaf_u, *self.block_vt, self.block_table, self.block_starts,
                  self.leaf_widths, self.row_order, self.leaf_starts, self.column_order,
                  self.group_starts]
        return int(sum(a.nbytes for a in arrays))

    @property
    def dense_nbytes(self) -> int:
        return int(self.n_points * self.n_columns * self._dtype.itemsize)

    @property
    def ratio(self) -> float:
        return self.dense_nbytes / max(1, self.nbytes)

    def __repr__(self) -> str:
        c = self.cage
        return (f"CompressedBinding({self.kind}, N={self.n_points}, V={c.n_vertices}, "
                f"F={c.n_faces}, tolerance={self.tolerance:g}, {self.nbytes / 2**20:.1f} MiB, "
                f"{self.ratio:.1f}x smaller than dense)")

    def product(self, coefficients: np.ndarray, dtype) -> np.ndarray:
        """The rows times coefficients, (N, B) @ (B, k) -> (N, k), in the storage precision:
        per leaf, the groups' ``Vt @ C_g`` (``C_g`` for a dense block) stacked, then one
        product with the leaf's stored columns. One compiled pass over the stored numbers
        (:func:`usd_somigliana._compressed_kernels.leaf_products`), split between one
        thread per core, with BLAS held to one thread meanwhile: the blocks' products are
        small, and BLAS's own threads cost more than they give there (measured 1.4x on a
        100,000-point binding)."""
        from ._compressed_kernels import leaf_products, typed_arrays

        dt = self._dtype
        if self._typed is None:   # numba's typed lists of the arrays, made once
            self._typed = typed_arrays(self.leaf_u, dt), typed_arrays(self.block_vt, dt)
        C = np.ascontiguousarray(np.asarray(coefficients)[self.column_order], dtype=dt)
        out = np.empty((self.n_points, C.shape[1]), dtype=dt)
        args = (self._typed[0], self.leaf_starts, self.block_table, self.block_starts,
                self._typed[1], C, self.group_starts, self.row_order, out)
        ranges = self._thread_ranges()
        if len(ranges) == 1:
            leaf_products(*args, *ranges[0])
        else:
            with _one_blas_thread():
                futures = [_product_pool().submit(leaf_products, *args, a, b)
                           for a, b in ranges]
                for future in futures:
                    future.result()
        return out if np.dtype(dtype) == dt else out.astype(dtype)

    def _thread_ranges(self) -> list[tuple[int, int]]:
        """Leaf ranges of about equal stored size, one per thread (one for small bindings)."""
        leaves = len(self.leaf_u)
        threads = min(_threads(), leaves)
        if threads <= 1 or self.nbytes < PARALLEL_PRODUCT_BYTES:
            return [(0, leaves)]
        sizes = np.cumsum([u.size for u in self.leaf_u], dtype=np.float64)
        cuts = np.searchsorted(sizes, sizes[-1] * np.arange(1, threads) / threads)
        edges = [0, *sorted({int(c) + 1 for c in cuts}), leaves]
        return [(a, b) for a, b in itertools.pairwise(edges) if b > a]

    # --- the storage layout (LAYOUT_ARRAYS) ---------------------------------------------

    def layout_indices(self) -> dict:
        """The integer arrays of :data:`LAYOUT_ARRAYS` (int64), by name."""
        ranks = np.where(self.block_table[:, 1] < 0, -1, self.block_table[:, 2])
        return {
            "rowOrder": np.asarray(self.row_order, dtype=np.int64),
            "leafStarts": np.asarray(self.leaf_starts, dtype=np.int64),
            "columnOrder": np.asarray(self.column_order, dtype=np.int64),
            "groupStarts": np.asarray(self.group_starts, dtype=np.int64),
            "blockGroups": self.block_table[:, 0].copy(),
            "blockRanks": ranks.astype(np.int64),
        }

    def layout(self) -> dict:
        """The binding as the flat arrays of :data:`LAYOUT_ARRAYS` (int64 indices, factors
        in the storage precision; the factors are copied into two flat arrays)."""
        empty = np.zeros(0, dtype=self._dtype)
        return {
            **self.layout_indices(),
            "leftFactors": np.concatenate([u.ravel() for u in self.leaf_u] or [empty]),
            "rightFactors": np.concatenate([v.ravel() for v in self.block_vt] or [empty]),
        }

    def _factor_shapes(self) -> tuple[list, list]:
        """The shapes of the leaves' stored columns and of the blocks' rows (from the
        tables, so that they hold while a writer has released the arrays)."""
        rows = np.diff(self.leaf_starts)
        left = [(int(m), int(k)) for m, k in zip(rows, self.leaf_widths)]
        sizes = np.diff(self.group_starts)
        right = [(int(rank), int(sizes[g])) for g, vt, rank, _ in self.block_table if vt >= 0]
        return left, right

    def factor_sizes(self) -> tuple[int, int]:
        """The lengths of the flat ``leftFactors`` and ``rightFactors`` arrays."""
        left, right = self._factor_shapes()
        return sum(m * k for m, k in left), sum(r * w for r, w in right)

    def adopt_factors(self, left: np.ndarray, right: np.ndarray) -> None:
        """Hold the factors as views of the flat arrays ``left`` and ``right`` (the layout's
        ``leftFactors`` and ``rightFactors``, of the storage dtype, for example arrays a
        file maps), in place of the binding's own: writers copy the factors out piece by
        piece (``leaf_u[i]``, ``block_vt[i]``), releasing each (set it to None), and then
        call this, so the binding is never held twice."""
        left, right = np.asarray(left), np.asarray(right)
        if (left.dtype != self._dtype or right.dtype != self._dtype
                or (left.size, right.size) != self.factor_sizes()):
            raise ValueError(f"adopt_factors needs {self._dtype} arrays of lengths "
                             f"{self.factor_sizes()}; got {left.dtype} {left.size} and "
                             f"{right.dtype} {right.size}")
        left_shapes, right_shapes = self._factor_shapes()
        self.leaf_u[:] = _split(left, left_shapes)
        self.block_vt[:] = _split(right, right_shapes)
        self._typed = None

    @classmethod
    def from_layout(cls, kind: str, cage, points: np.ndarray, tolerance: float,
                    arrays: dict, *, dtype=None, extension=None) -> CompressedBinding:
        """A binding from the flat arrays of :data:`LAYOUT_ARRAYS` (see :meth:`layout`).

        The factors are viewed, not copied, where they already have ``dtype`` (default:
        theirs) and are contiguous.

        Raises
        ------
        ValueError
            If the arrays do not form a compressed binding of ``len(points)`` points and
            the kind's columns on ``cage`` (:func:`layout_problems`: every problem, each
            naming its array).
        """
        from .kinds import kind as kind_entry

        nv, nf = kind_entry(kind).field_counts(3)
        n_columns = nv * cage.n_vertices + nf * cage.n_faces
        problems = layout_problems(arrays, len(points), n_columns)
        if problems:
            raise ValueError("compressed binding: " + "; ".join(f"{name} {why}"
                                                                  for name, why in problems))
        left = np.asarray(arrays["leftFactors"])
        right = np.asarray(arrays["rightFactors"])
        dtype = left.dtype if dtype is None else np.dtype(dtype)
        ints = {name: np.asarray(arrays[name], dtype=np.int64) for name in LAYOUT_ARRAYS[:6]}
        starts, order = ints["groupStarts"], ints["columnOrder"]
        widths = np.diff(starts)
        column_groups = [order[a:b] for a, b in itertools.pairwise(starts)]
        G = len(column_groups)
        leaf_starts = ints["leafStarts"]
        groups, ranks = ints["blockGroups"], ints["blockRanks"]
        stored = np.where(ranks < 0, widths[groups], ranks).reshape(-1, G)   # U columns
        low = ranks >= 0
        vts = iter(_split(right, list(zip(ranks[low].tolist(), widths[groups[low]].tolist()))))
        us = _split(left, list(zip(np.diff(leaf_starts).tolist(), stored.sum(axis=1).tolist())))
        leaves = []
        for leaf, U in enumerate(us):
            b = slice(leaf * G, (leaf + 1) * G)
            offsets = np.cumsum(stored[leaf]) - stored[leaf]
            leaves.append((U, [(int(g), next(vts) if r >= 0 else None, int(o))
                               for g, r, o in zip(groups[b], ranks[b], offsets)]))
        return cls(kind, cage, np.asarray(points, dtype=np.float64), float(tolerance), dtype,
                   ints["rowOrder"], leaf_starts, column_groups, leaves, extension)

    def dense_rows(self) -> np.ndarray:
        """(N, B) float64: the rows the blocks hold (for checks; allocates N B numbers)."""
        out = np.zeros((self.n_points, self.n_columns))
        for leaf in range(len(self.leaf_widths)):
            a, b = self.leaf_starts[leaf], self.leaf_starts[leaf + 1]
            U = self.leaf_u[leaf]
            for g, vt_index, rank, t_offset in self.block_table[
                    self.block_starts[leaf]:self.block_starts[leaf + 1]]:
                cols = self.column_groups[g]
                block = U[:, t_offset:t_offset + rank].astype(np.float64)
                if vt_index >= 0:
                    block = block @ self.block_vt[vt_index]
                out[np.ix_(self.row_order[a:b], cols)] = block
        return out


def layout_problems(arrays: dict, n_points: int, n_columns: int) -> list[tuple[str, str]]:
    """What keeps flat arrays from being a compressed binding's layout (:data:`LAYOUT_ARRAYS`)
    of ``n_points`` rows and ``n_columns`` columns: [(array name, what is wrong)], empty when
    they form one. Checks presence, integer and finite types, lengths, permutations, starts,
    that every leaf lists every group once, ranks and the factor lengths; not the factors'
    values (a scan: see :func:`factor_problems`)."""
    missing = [name for name in LAYOUT_ARRAYS if arrays.get(name) is None]
    if missing:
        return [(name, "is missing") for name in missing]
    a = {name: np.asarray(arrays[name]) for name in LAYOUT_ARRAYS}
    problems = []
    for name in LAYOUT_ARRAYS[:6]:
        if a[name].ndim != 1 or not (a[name].size == 0 or np.issubdtype(a[name].dtype,
                                                                          np.integer)):
            problems.append((name, (f"must be a 1D integer array; got {a[name].dtype} "
                                   f"{a[name].shape}")))
    for name in LAYOUT_ARRAYS[6:]:
        if a[name].ndim != 1 or not (a[name].size == 0 or np.issubdtype(a[name].dtype,
                                                                          np.floating)):
            problems.append((name, (f"must be a 1D float array; got {a[name].dtype} "
                                   f"{a[name].shape}")))
    if problems:
        return problems

    def permutation(name, size):
        v = a[name]
        if v.size != size:
            return f"has {v.size} entries; expected {size}"
        if size and (v.min() < 0 or v.max() >= size):
            bad = int(v.max()) if v.max() >= size else int(v.min())
            return f"indexes {bad}, outside 0..{size - 1}"
        if size and np.any(np.bincount(v, minlength=size) != 1):
            return f"is not a permutation of 0..{size - 1} (an index repeats)"
        return None

    def starts(name, total):
        v = a[name]
        if v.size < 1 or v[0] != 0 or v[-1] != total or np.any(np.diff(v) < 0):
            head = v[:4].tolist()
            return (f"must rise from 0 to {total}; got {v.size} entries "
                    f"{head}{'...' if v.size > 4 else ''}")
        return None

    for name, why in (("rowOrder", permutation("rowOrder", n_points)),
                      ("leafStarts", starts("leafStarts", n_points)),
                      ("columnOrder", permutation("columnOrder", n_columns)),
                      ("groupStarts", starts("groupStarts", n_columns))):
        if why:
            problems.append((name, why))
    if problems:
        return problems
    L, G = a["leafStarts"].size - 1, a["groupStarts"].size - 1
    groups, ranks = a["blockGroups"], a["blockRanks"]
    for name in ("blockGroups", "blockRanks"):
        if a[name].size != L * G:
            problems.append((name, (f"has {a[name].size} entries; expected {L * G} ({L} "
                                   f"leaves x {G} groups)")))
    if problems:
        return problems
    if groups.size:
        if groups.min() < 0 or groups.max() >= G:
            return [("blockGroups", (f"indexes group {int(groups.max())}, outside "
                                    f"0..{G - 1}"))]
        listed = np.sort(groups.reshape(L, G), axis=1)
        bad = np.flatnonzero(np.any(listed != np.arange(G), axis=1))
        if bad.size:
            return [("blockGroups", f"of leaf {int(bad[0])} do not list every group once")]
    widths = np.diff(a["groupStarts"])
    rows = np.diff(a["leafStarts"])
    if ranks.size:
        block_width = widths[groups]
        block_rows = np.repeat(rows, G)
        bad = np.flatnonzero((ranks < -1) | (ranks > np.minimum(block_rows, block_width)))
        if bad.size:
            b = int(bad[0])
            return [("blockRanks", (f"entry {b} is {int(ranks[b])}: a rank from 0 to "
                                   f"{int(min(block_rows[b], block_width[b]))} or -1 (dense)"))]
        stored = np.where(ranks < 0, block_width, ranks)
        left = int(np.sum(block_rows * stored))
        right = int(np.sum(np.where(ranks < 0, 0, ranks) * block_width))
    else:
        left = right = 0
    for name, size in (("leftFactors", left), ("rightFactors", right)):
        if a[name].size != size:
            problems.append((name, f"has {a[name].size} values; the blocks need {size}"))
    return problems


def factor_problems(arrays: dict, slice_size: int = 1 << 24) -> list[tuple[str, str]]:
    """[(array name, what is wrong)] for factors holding NaN or infinite values (scanned
    ``slice_size`` values at a time)."""
    problems = []
    for name in LAYOUT_ARRAYS[6:]:
        values = np.asarray(arrays[name]).ravel()
        count, first = 0, None
        for start in range(0, values.size, slice_size):
            bad = np.flatnonzero(~np.isfinite(values[start:start + slice_size]))
            if bad.size and first is None:
                first = start + int(bad[0])
            count += bad.size
        if count:
            problems.append((name, f"holds {count} non-finite values (first: value {first})"))
    return problems


def _split(flat: np.ndarray, shapes: list) -> list:
    """Views of consecutive row-major pieces of ``flat`` with the given (rows, cols) shapes."""
    out, pos = [], 0
    for rows, cols in shapes:
        out.append(flat[pos:pos + rows * cols].reshape(rows, cols))
        pos += rows * cols
    return out


def _pack(stored: list, dtype) -> tuple:
    """A leaf's blocks [(group, U or dense block, Vt or None)] as (U_all, [(group, Vt,
    offset)]): the column parts side by side in one (m, K) array of ``dtype``."""
    U_all = np.ascontiguousarray(np.hstack([U for _, U, _ in stored]), dtype=dtype)
    groups, offset = [], 0
    for g, U, Vt in stored:
        groups.append((g, None if Vt is None else np.ascontiguousarray(Vt, dtype=dtype), offset))
        offset += U.shape[1]
    return U_all, groups


#: What :func:`_truncation` returns for a block whose rank saves nothing over dense.
_DENSE = "dense"

#: Each refinement of a leaf that fails its check divides its truncation by this.
REFINE_FACTOR = 10.0


def _remember(cache: dict, key, svd: tuple, threshold: float, limit: int) -> None:
    """Keep in ``cache[key]`` what the leaf's next refinement (a :data:`REFINE_FACTOR`
    smaller threshold) can reuse of a range finder's ``svd`` made at ``threshold``: None
    where that rank stores the block dense, else the decomposition, unless the refinement
    would sample again anyway (:func:`_truncation` finds too few values) or it holds more
    than ``limit / 2`` singular values (then it is nearly as large as the block, whose
    rows the leaf still has). Small leaves of wide rows (68 points in a 20,480-face cage)
    have blocks of nearly full rank, whose kept decompositions measured 130 MiB beside
    the leaf's 128 MiB of rows."""
    s, whole = svd[2], svd[4]
    k = int(np.sum(s > threshold / REFINE_FACTOR))
    if (whole or k < len(s) - 4) and k >= limit:
        cache[key] = None
    elif (whole or k < len(s) - 4) and 2 * len(s) <= limit:
        cache[key] = svd
    else:
        cache.pop(key, None)


def _truncation(svd: tuple, threshold: float, limit: int):
    """From a range finder's ``(Q, Ub, s, Vt, whole)`` (``whole``: its sample spans the
    block): the factors ``(U, Vt)`` keeping the singular values above ``threshold``;
    :data:`_DENSE` where that rank reaches ``limit``; or None when the sample does not show
    values below the threshold (a larger sample is needed)."""
    Q, Ub, s, Vt, whole = svd
    k = int(np.sum(s > threshold))
    if not (whole or k < len(s) - 4):
        return None
    if k >= limit:
        return _DENSE
    return (Q @ Ub[:, :k]) * s[:k], Vt[:k]


def _low_rank(block: np.ndarray, threshold: float, rng, guess: int = 48, cache=None,
              key=None) -> tuple | None:
    """(U, Vt) with block ~ U @ Vt keeping singular values above ``threshold`` (a randomized
    range finder that starts from ``guess`` + 16 samples, the rank of a similar block, and
    doubles its sample until it sees values below), or None when storing it so is not
    smaller than dense. ``cache[key]`` (optional) keeps the decomposition, so that a later
    call for the same block with a smaller threshold reuses it where its sample suffices
    (:func:`_remember`)."""
    m, n = block.shape
    limit = (m * n) // (m + n)          # ranks at or above this save nothing
    if cache is not None and key in cache:
        held = cache[key]
        if held is None:                # not smaller than dense: no smaller threshold is
            return None
        out = _truncation(held, threshold, limit)
        if out is _DENSE:
            cache[key] = None
            return None
        if out is not None:
            _remember(cache, key, held, threshold, limit)
            return out
    sample = min(limit, max(16, guess + 16))
    while sample > 0:
        omega = rng.standard_normal((n, min(n, sample + 8)))
        Q, _ = np.linalg.qr(block @ omega)
        Ub, s, Vt = np.linalg.svd(Q.T @ block, full_matrices=False)
        svd = (Q, Ub, s, Vt, len(s) >= n)
        out = _truncation(svd, threshold, limit)
        if out is _DENSE:
            break
        if out is not None:
            if cache is not None:
                _remember(cache, key, svd, threshold, limit)
            return out
        if sample >= limit:
            break
        sample = min(limit, 2 * sample)
    if cache is not None:
        cache[key] = None
    return None


def _checked_blocks(block, n_groups: int, threshold: float, probes: list, rows,
                    target: np.ndarray, allowed: float, dtype, ranks: list,
                    refinements: int = REFINEMENTS) -> list | None:
    """A leaf's stored blocks ``[(group, U or dense block, Vt or None)]`` that pass the
    a-posteriori check, or None when even the last of ``refinements`` ten times smaller
    thresholds fails it. ``block(g, threshold)`` gives group g's ``(U, Vt)`` or ``(dense
    block, None)`` in float64; the check multiplies the stored numbers (in ``dtype``) at the
    checked ``rows`` (indices or a slice) by each group's ``probes[g]`` and takes the
    largest difference from ``target`` (the exact rows' product). ``ranks[g]`` is set to
    each block's rank: the next leaf's first guess."""
    for _ in range(refinements + 1):
        stored, approx = [], np.zeros_like(target)
        for g in range(n_groups):
            U, Vt = block(g, threshold)
            if Vt is None:
                ranks[g] = min(U.shape)
                stored.append((g, U.astype(dtype), None))
                approx += U[rows] @ probes[g]
            else:
                U, Vt = U.astype(dtype), Vt.astype(dtype)
                ranks[g] = U.shape[1]
                stored.append((g, U, Vt))
                approx += U[rows].astype(np.float64) @ (Vt.astype(np.float64) @ probes[g])
        if np.abs(approx - target).max(initial=0.0) <= allowed:
            return stored
        threshold /= REFINE_FACTOR
    return None


def compress(entry, prepared, tolerance: float, *, dtype=np.float64, progress=None,
             label: str = "compressed bind", min_ratio: float | None = None,
             map_batches=None) -> CompressedBinding | None:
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
    cage (at most 30% of the faces near it) is built from samples (``_sampled``: only the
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

    Returns
    -------
    CompressedBinding, or None when ``min_ratio`` is not reached
    """
    from ._progress import make_progress

    cage, pts = prepared.cage, prepared.evaluated
    compressor = _Compressor(entry, cage, tolerance, dtype, prepared.geometry)
    leaves = _kd_leaves(pts, leaf_points(compressor.width)) if len(pts) else []
    row_order = np.concatenate(leaves) if leaves else np.zeros(0, dtype=np.int64)
    leaf_starts = np.cumsum([0] + [len(leaf) for leaf in leaves]).astype(np.int64)
    sample = sorted(set(np.linspace(0, len(leaves) - 1, min(len(leaves), SAMPLE_LEAVES))
                        .round().astype(int).tolist())) if leaves else []
    sampled = set(sample)
    rest = [i for i in range(len(leaves)) if i not in sampled]
    phases = [[[i] for i in sample],
              [rest[a:a + LEAF_BATCH] for a in range(0, len(rest), LEAF_BATCH)]]
    if map_batches is None:
        def map_batches(jobs):
            return _local_batches(compressor, jobs)
    blocks: list = [None] * len(leaves)
    itemsize = np.dtype(dtype).itemsize
    report = make_progress(progress, len(pts), label)
    done = 0
    try:
        for phase, batches in enumerate(phases):
            if phase == 1 and min_ratio is not None and sample and batches:
                dense = sum(len(leaves[i]) for i in sample) * compressor.width * itemsize
                if dense < min_ratio * sum(_packed_bytes(blocks[i]) for i in sample):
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
        return None
    return binding


def _packed_bytes(leaf) -> int:
    U, groups = leaf
    return U.nbytes + sum(vt.nbytes for _, vt, _ in groups if vt is not None)


def _local_batches(compressor, jobs):
    """Yield (leaf indices, packed leaves) of the jobs' batches, compressed by one thread per
    core. The small QR and SVD factorizations of the blocks run much faster on one BLAS
    thread each (measured: 2.0-2.4x for 1024 x 64 and 64 x 640 on 2 cores) than on all of
    them, so BLAS is held to one thread meanwhile and the batches run side by side; the
    compiled kernels take turns (they use every core themselves). The blocks do not depend
    on the threads: each batch is computed as it would be alone."""
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    threads = min(len(jobs), _threads())
    if threads <= 1:
        for indices, points in jobs:
            yield indices, compressor.leaves(points, indices)
        return
    stop = threading.Event()
    pool = ThreadPoolExecutor(threads, thread_name_prefix="somigliana-compress")
    pending = {}
    try:
        with _one_blas_thread():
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


#: Compressed bindings at least this large multiply on one thread per core.
PARALLEL_PRODUCT_BYTES = 8 << 20

_POOL: list = []


def _product_pool():
    """The threads of compressed products (made once per process, as many as the cores
    numba uses; a forked child makes its own, its parent's threads do not exist there)."""
    if not _POOL or _POOL[0][0] != os.getpid():
        from concurrent.futures import ThreadPoolExecutor

        _POOL[:] = [(os.getpid(), ThreadPoolExecutor(_threads(),
                                                     thread_name_prefix="somigliana-product"))]
    return _POOL[0][1]


_BLAS: list = []


def _one_blas_thread():
    """A context holding BLAS to one thread (threadpoolctl; its controller made once)."""
    if not _BLAS:
        from threadpoolctl import ThreadpoolController

        _BLAS.append(ThreadpoolController())
    return _BLAS[0].limit(limits=1, user_api="blas")


def _threads() -> int:
    """Threads a local compression and the compressed product use: the cores numba uses."""
    import numba

    return max(1, int(numba.config.NUMBA_NUM_THREADS))


#: The compiled kernels are parallel themselves: the compression threads take turns.
_KERNEL_LOCK = threading.Lock()


class _Stopped(Exception):
    """A batch was told to stop (its compression was interrupted or failed elsewhere)."""


class _Compressor:
    """What compressing leaves of points in one cage needs (column groups, probe
    coefficients, the check's allowance), made once per cage: on the client or on a worker."""

    def __init__(self, entry, cage, tolerance: float, dtype, geometry=None):
        from . import _kernels3d as k3

        self.entry, self.cage, self.tolerance = entry, cage, tolerance
        self.dtype = np.dtype(dtype)
        self.geometry = k3.face_geometry(cage) if geometry is None else geometry
        nv, nf = entry.field_counts(3)
        self.groups = _column_groups(cage, nv, nf)
        self.width = nv * cage.n_vertices + nf * cage.n_faces
        self.group_probes = _probe_coefficients(entry.name, cage, self.groups)
        extent = float(np.ptp(cage.points, axis=0).max())
        self.allowed = CHECK_SHARE * tolerance * extent
        self.sampled = None
        if entry.name in _sampled.KINDS and SAMPLED:
            self.sampled = _sampled.SampledLeaves(entry, cage, self.geometry, self.groups,
                                                  nv, nf, _KERNEL_LOCK)

    def leaves(self, points: list, seeds: list, stop=None) -> list:
        """The packed leaves (see :func:`_pack`) of point sets of at most LEAF_POINTS each,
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
                return _pack(stored, self.dtype)
        groups = self.groups
        with _KERNEL_LOCK:
            self.entry.rows(self.cage, self.geometry, x, rows)
        # the largest |entry| without an |rows| copy (a leaf's rows again)
        scale = max(float(rows.max(initial=0.0)), -float(rows.min(initial=0.0))) or 1.0
        cache: dict = {}

        def block(g, threshold):
            dense = rows[:, groups[g]]
            low = _low_rank(dense, threshold, rng, ranks[g], cache, g)
            return (dense, None) if low is None else low

        target = sum(rows[:, cols] @ p for cols, p in zip(groups, self.group_probes,
                                                           strict=True))
        stored = _checked_blocks(block, len(groups), TRUNCATION * self.tolerance * scale,
                                 self.group_probes, slice(None), target, self.allowed,
                                 self.dtype, ranks)
        if stored is None:
            stored = [(g, rows[:, cols].astype(self.dtype), None)
                      for g, cols in enumerate(groups)]
        return _pack(stored, self.dtype)


_WORKER_COMPRESSOR: list = []      # the last cage's compressor, kept by a worker process


def compress_batch(kind_name: str, cage_points: np.ndarray, cage_faces: np.ndarray,
                   tolerance: float, dtype, points: list, seeds: list) -> list:
    """Compress leaves of points elsewhere (a task on a cluster): the packed leaves that
    :func:`compress` with ``map_batches`` expects, equal to the ones it computes itself for
    the same batch. The points are the ones the kernels evaluate (strictly inside the cage);
    the last cage's column groups and probe coefficients are kept between calls."""
    from .cage import validate_cage
    from .kinds import kind

    key = (kind_name, cage_points.tobytes(), cage_faces.tobytes(), float(tolerance),
           np.dtype(dtype).str)
    if not _WORKER_COMPRESSOR or _WORKER_COMPRESSOR[0][0] != key:
        cage = validate_cage(cage_points, cage_faces)
        _WORKER_COMPRESSOR[:] = [(key, _Compressor(kind(kind_name), cage, tolerance, dtype))]
    return _WORKER_COMPRESSOR[0][1].leaves(points, seeds)
