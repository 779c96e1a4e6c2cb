"""Compressed bindings: the binding rows stored as low-rank blocks, within a tolerance.

A dense binding is N x B numbers (B = nv V + nf F). Its columns are smooth functions of
the point away from the cage elements that shape them, so blocks that pair a cluster of
points with a group of cage elements have low numerical rank, near ones included (measured:
docs/theory.md section 12). This module stores the rows that way:

- the points (the ones the kernels evaluate: anchors for points bound outside) are split by
  a kd split into leaves of at most :data:`LEAF_POINTS`; the cage vertices and faces into
  groups of at most :data:`GROUP_ELEMENTS` by a kd split of their positions, the columns of
  a group being all fields of its elements;
- every (leaf, group) block is stored as ``U @ Vt`` (a truncated randomized SVD whose
  singular values above ``TRUNCATION x tolerance x`` the leaf's largest entry are kept),
  or dense where that is not smaller;
- the rows are computed by the dense kernels one leaf at a time, so the dense (N, B)
  matrix never exists: memory is the compressed binding plus one leaf's rows.

What is bounded and how: see :func:`compress`. Every leaf is checked a posteriori, on every
one of its points, against probe motions of the cage; a leaf that fails is compressed again
with a ten times smaller truncation, and stored dense after :data:`REFINEMENTS` tries.
"""

from __future__ import annotations

import math

import numpy as np

from .checks import ParameterError
from .signals import check_terminated

__all__ = [
    "GROUP_ELEMENTS",
    "LEAF_POINTS",
    "MAX_TOLERANCE",
    "REFINEMENTS",
    "TRUNCATION",
    "CompressedBinding",
    "check_tolerance",
    "compress",
]

#: Points per leaf at most (the rows one kernel call computes).
LEAF_POINTS = 1024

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
    """Index sets of at most ``size`` positions, by halving the longest box side."""
    out, todo = [], [np.arange(len(positions))]
    while todo:
        idx = todo.pop()
        if len(idx) <= size:
            out.append(idx)
            continue
        p = positions[idx]
        axis = int(np.argmax(np.ptp(p, axis=0)))
        order = np.argsort(p[:, axis], kind="stable")
        half = len(idx) // 2
        todo += [idx[order[half:]], idx[order[:half]]]
    return out


def _column_groups(cage, nv: int, nf: int) -> list[np.ndarray]:
    """The column index sets of the element groups (vertex groups, then face groups)."""
    V = cage.n_vertices
    groups = []
    for leaf in _kd_leaves(cage.points, GROUP_ELEMENTS):
        groups.append((nv * np.sort(leaf)[:, None] + np.arange(nv)).ravel())
    if nf:
        centroids = cage.points[cage.faces].mean(axis=1)
        for leaf in _kd_leaves(centroids, GROUP_ELEMENTS):
            groups.append((nv * V + nf * np.sort(leaf)[:, None] + np.arange(nf)).ravel())
    return groups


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


def _probe_coefficients(kind: str, cage) -> np.ndarray:
    """(B, Q) coefficients of the probe motions, each column scaled to the displacement a
    unit error in it makes (points-space columns x 1; for the local Somigliana variant the
    3x3 system's columns x the cage's extent, and all x 2, a bound of ||M^-1||)."""
    from .cage_motion import frame_quantities, green_face_terms
    from .evaluation import coefficient_matrix

    frames = _probe_motions(cage)
    extent = float(np.ptp(cage.points, axis=0).max())
    if kind == "somigliana":
        columns = []
        for nu in (0.0, 0.45):
            for blend in (0.0, 1.0):
                for bulge in (0.0, 2.0):
                    fq = frame_quantities(cage, frames, poisson_ratio=nu, bulge=bulge,
                                          blend=blend)
                    C = coefficient_matrix(cage, frames, fq, nu)
                    ncol = C.shape[1] // len(frames)
                    w = np.ones(ncol)
                    if ncol == 12:
                        w[:9] = extent
                        w *= 2.0
                    columns.append(C * np.tile(w, len(frames)))
        return np.hstack(columns)
    center = frames.mean(axis=1)
    vertex = frames - center[:, None, :]                              # (f, V, 3)
    parts = [vertex]
    if kind == "green":
        normals, stretch = green_face_terms(cage, frames)
        parts.append(stretch[..., None] * normals)                    # (f, F, 3)
    stacked = np.concatenate(parts, axis=1)                           # (f, V [+ F], 3)
    return stacked.transpose(1, 0, 2).reshape(stacked.shape[1], -1)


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
        (:func:`usd_somigliana._compressed_kernels.leaf_products`; BLAS for each product)."""
        from ._compressed_kernels import leaf_products, typed_arrays

        dt = self._dtype
        if self._typed is None:   # numba's typed lists of the arrays, made once
            self._typed = typed_arrays(self.leaf_u, dt), typed_arrays(self.block_vt, dt)
        C = np.ascontiguousarray(np.asarray(coefficients)[self.column_order], dtype=dt)
        permuted = np.empty((self.n_points, C.shape[1]), dtype=dt)
        if self.n_points:
            leaf_products(self._typed[0], self.leaf_starts, self.block_table,
                          self.block_starts, self._typed[1], C, self.group_starts, permuted)
        out = np.empty_like(permuted)
        out[self.row_order] = permuted
        return out if np.dtype(dtype) == dt else out.astype(dtype)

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


def _pack(stored: list, dtype) -> tuple:
    """A leaf's blocks [(group, U or dense block, Vt or None)] as (U_all, [(group, Vt,
    offset)]): the column parts side by side in one (m, K) array of ``dtype``."""
    U_all = np.ascontiguousarray(np.hstack([U for _, U, _ in stored]), dtype=dtype)
    groups, offset = [], 0
    for g, U, Vt in stored:
        groups.append((g, None if Vt is None else np.ascontiguousarray(Vt, dtype=dtype), offset))
        offset += U.shape[1]
    return U_all, groups


def _low_rank(block: np.ndarray, threshold: float, rng, guess: int = 48) -> tuple | None:
    """(U, Vt) with block ~ U @ Vt keeping singular values above ``threshold`` (a randomized
    range finder that starts from ``guess`` + 16 samples, the rank of a similar block, and
    doubles its sample until it sees values below), or None when storing it so is not
    smaller than dense."""
    m, n = block.shape
    limit = (m * n) // (m + n)          # ranks at or above this save nothing
    sample = min(limit, max(16, guess + 16))
    while sample > 0:
        omega = rng.standard_normal((n, min(n, sample + 8)))
        Q, _ = np.linalg.qr(block @ omega)
        Ub, s, Vt = np.linalg.svd(Q.T @ block, full_matrices=False)
        k = int(np.sum(s > threshold))
        if k < len(s) - 4 or len(s) >= n:
            if k >= limit:
                return None
            return (Q @ Ub[:, :k]) * s[:k], Vt[:k]
        if sample >= limit:
            return None
        sample = min(limit, 2 * sample)
    return None


def compress(entry, prepared, tolerance: float, *, dtype=np.float64, progress=None,
             label: str = "compressed bind") -> CompressedBinding:
    """Compute and compress the rows of prepared points, one leaf at a time.

    What is bounded: for every bound point and every probe motion of the cage (a
    90-degree bend, a 90-degree twist, a 2x stretch along the cage's longest axis, all three
    at once, and a similarity), with every variant the kind has (Somigliana: nu 0 and 0.45,
    global and local, bulge 0 and 2), the displacement the stored numbers' errors make,
    bounded from the product's error (the local variant's 3x3 system error times the
    extent, times 2 for ||M^-1||), is at most ``CHECK_SHARE x tolerance x`` the largest
    extent of the cage's bounding box. How: after a leaf is compressed, its exact rows
    (computed for it anyway) and the compressed ones are multiplied by the probe
    coefficients; a leaf over the share is compressed again with a ten times smaller
    truncation, and stored dense after :data:`REFINEMENTS` tries. Motions between the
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
    """
    from ._progress import make_progress

    cage, geo, pts = prepared.cage, prepared.geometry, prepared.evaluated
    nv, nf = entry.field_counts(3)
    groups = _column_groups(cage, nv, nf)
    width = nv * cage.n_vertices + nf * cage.n_faces
    leaves = _kd_leaves(pts, LEAF_POINTS) if len(pts) else []
    row_order = np.concatenate(leaves) if leaves else np.zeros(0, dtype=np.int64)
    leaf_starts = np.cumsum([0] + [len(leaf) for leaf in leaves]).astype(np.int64)
    probes = _probe_coefficients(entry.name, cage)
    extent = float(np.ptp(cage.points, axis=0).max())
    allowed = CHECK_SHARE * tolerance * extent
    rng = np.random.default_rng(0)
    buffer = np.empty((min(LEAF_POINTS, max(1, len(pts))), width))
    blocks = []
    ranks = [48] * len(groups)          # each group's last rank: the next leaf's first guess
    report = make_progress(progress, len(pts), label)
    done = 0
    try:
        for leaf in leaves:
            check_terminated()
            rows = buffer[: len(leaf)]
            entry.rows(cage, geo, pts[leaf], rows)
            exact = rows @ probes
            scale = float(np.abs(rows).max()) or 1.0
            truncation = TRUNCATION
            for _ in range(REFINEMENTS + 1):
                stored, approx = [], np.zeros_like(exact)
                for g, cols in enumerate(groups):
                    block = rows[:, cols]
                    low = _low_rank(block, truncation * tolerance * scale, rng, ranks[g])
                    if low is None:
                        ranks[g] = min(block.shape)
                        stored.append((g, block.astype(dtype), None))
                        approx += block @ probes[cols]
                    else:
                        U, Vt = (x.astype(dtype) for x in low)
                        ranks[g] = U.shape[1]
                        stored.append((g, U, Vt))
                        approx += U.astype(np.float64) @ (Vt.astype(np.float64) @ probes[cols])
                error = np.abs(approx - exact).max(initial=0.0)
                if error <= allowed:
                    break
                truncation /= 10.0
            else:
                stored = [(g, rows[:, cols].astype(dtype), None) for g, cols in enumerate(groups)]
            blocks.append(_pack(stored, dtype))
            done += len(leaf)
            report(done)
    finally:
        report.close()
    binding = CompressedBinding(entry.name, cage, prepared.points, tolerance, dtype,
                                row_order, leaf_starts, groups, blocks, prepared.extension)
    del blocks
    return binding
