"""The compressed binding and its storage layout: flat arrays, their checks, the product."""

from __future__ import annotations

import itertools

import numpy as np

from ..kinds import kind as kind_entry
from .threads import PARALLEL_PRODUCT_BYTES, product_pool, thread_count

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

    #: Marks the compressed binding for :func:`usd_somigliana.kinds.kind_of`.
    is_compressed = True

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
        (:func:`usd_somigliana.kernels.compressed.leaf_products`, which calls no BLAS),
        split between one thread per core (``benchmarks/bench_deform.py``)."""
        from ..kernels.compressed import leaf_products, typed_arrays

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
            futures = [product_pool().submit(leaf_products, *args, a, b) for a, b in ranges]
            for future in futures:
                future.result()
        return out if np.dtype(dtype) == dt else out.astype(dtype)

    def _thread_ranges(self) -> list[tuple[int, int]]:
        """Leaf ranges of about equal stored size (each leaf's columns and its blocks' rows),
        one per thread (one for small bindings)."""
        leaves = len(self.leaf_u)
        threads = min(thread_count(), leaves)
        if threads <= 1 or self.nbytes < PARALLEL_PRODUCT_BYTES:
            return [(0, leaves)]
        vt_sizes = np.array([0] + [vt.size for vt in self.block_vt], dtype=np.float64)
        per_block = vt_sizes[self.block_table[:, 1] + 1]       # 0 for a dense block (-1)
        leaf_of_block = np.repeat(np.arange(leaves), np.diff(self.block_starts))
        sizes = np.cumsum(np.array([u.size for u in self.leaf_u], dtype=np.float64)
                          + np.bincount(leaf_of_block, per_block, minlength=leaves))
        # each cut after the leaf whose running total is nearest its share
        targets = sizes[-1] * np.arange(1, threads) / threads
        cuts = np.abs(sizes[:-1, None] - targets).argmin(axis=0)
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
        self.leaf_u[:] = split_flat(left, left_shapes)
        self.block_vt[:] = split_flat(right, right_shapes)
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
        vts = iter(split_flat(right, list(zip(ranks[low].tolist(), widths[groups[low]].tolist()))))
        us = split_flat(left, list(zip(np.diff(leaf_starts).tolist(), stored.sum(axis=1).tolist())))
        leaves = []
        for leaf, U in enumerate(us):
            b = slice(leaf * G, (leaf + 1) * G)
            offsets = np.cumsum(stored[leaf]) - stored[leaf]
            leaves.append((U, [(int(g), next(vts) if r >= 0 else None, int(o))
                               for g, r, o in zip(groups[b], ranks[b], offsets)]))
        return cls(kind, cage, np.asarray(points, dtype=np.float64), float(tolerance), dtype,
                   ints["rowOrder"], leaf_starts, column_groups, leaves, extension)

    @property
    def n_leaves(self) -> int:
        return len(self.leaf_widths)

    def leaf_rows(self, leaf: int) -> tuple[np.ndarray, np.ndarray]:
        """(point indices (m,), their (m, B) float64 rows) of one leaf, as its blocks hold
        them: a bounded piece of the rows (a leaf's float64 rows are at most
        ``LEAF_BYTES``), for checks that go leaf by leaf."""
        a, b = self.leaf_starts[leaf], self.leaf_starts[leaf + 1]
        U = self.leaf_u[leaf]
        out = np.zeros((b - a, self.n_columns))
        for g, vt_index, rank, t_offset in self.block_table[
                self.block_starts[leaf]:self.block_starts[leaf + 1]]:
            block = U[:, t_offset:t_offset + rank].astype(np.float64)
            if vt_index >= 0:
                block = block @ self.block_vt[vt_index]
            out[:, self.column_groups[g]] = block
        return self.row_order[a:b], out

    def dense_rows(self) -> np.ndarray:
        """(N, B) float64: the rows the blocks hold (for checks; allocates N B numbers)."""
        out = np.zeros((self.n_points, self.n_columns))
        for leaf in range(self.n_leaves):
            index, rows = self.leaf_rows(leaf)
            out[index] = rows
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


def factor_problems(arrays: dict, slice_size: int = 1 << 24,
                    names=LAYOUT_ARRAYS[6:]) -> list[tuple[str, str]]:
    """[(array name, what is wrong)] for factors holding NaN or infinite values (scanned
    ``slice_size`` values at a time), of the arrays ``names`` (default: the compressed
    layout's two factor arrays)."""
    problems = []
    for name in names:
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


def split_flat(flat: np.ndarray, shapes: list) -> list:
    """Views of consecutive row-major pieces of ``flat`` with the given (rows, cols) shapes."""
    out, pos = [], 0
    for rows, cols in shapes:
        out.append(flat[pos:pos + rows * cols].reshape(rows, cols))
        pos += rows * cols
    return out


def pack_leaf(stored: list, dtype) -> tuple:
    """A leaf's blocks [(group, U or dense block, Vt or None)] as (U_all, [(group, Vt,
    offset)]): the column parts side by side in one (m, K) array of ``dtype``."""
    U_all = np.ascontiguousarray(np.hstack([U for _, U, _ in stored]), dtype=dtype)
    groups, offset = [], 0
    for g, U, Vt in stored:
        groups.append((g, None if Vt is None else np.ascontiguousarray(Vt, dtype=dtype), offset))
        offset += U.shape[1]
    return U_all, groups


def packed_bytes(leaf) -> int:
    U, groups = leaf
    return U.nbytes + sum(vt.nbytes for _, vt, _ in groups if vt is not None)
