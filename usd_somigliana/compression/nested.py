"""A nested layout of binding rows (docs/theory.md section 9, "Nested point bases"): its flat
arrays, its compiled product, and a reference build.

On the tree of :mod:`.tree`, each node keeps a *skeleton*: ``k`` of its ``r`` rows (its
points at a leaf, its children's skeleton rows above, first child first) from which the
others follow on every far column, ``T[rows, far] ~ P T[skeleton, far]``. Stored per node:

- ``pivots`` (r,): positions in its rows, the first ``k`` the skeleton (in P's column order),
  the other ``r - k`` the rows interpolated, in the order of ``interpolation``;
- ``interpolation`` ((r - k) x k): those rows of P (the skeleton's rows of P are the
  identity and are not stored);
- ``couplings`` (k x c) and ``coupled`` (c,): the skeleton rows on the binding columns that
  become far at the node (its interaction list);
- at a leaf, ``near`` (m x n) and ``near_columns`` (n,): its near columns, dense.

A frame's product (:meth:`NestedLayout.product`, compiled in
:func:`usd_somigliana.kernels.nested.nested_product`) goes down the tree: a node's skeleton values are
its couplings times the coefficients plus what its parent passes down; its rows' values are
P times those; a child receives its skeleton's share; a leaf adds its near part and writes
its points. One pass over the stored numbers.

:func:`reference_build` computes the layout the plain way, node by node in Python (every
term from the kind's per-face terms, each skeleton from a pivoted QR): what the tests hold
the compiled build (:mod:`.nested_build`, what ``bind --layout nested`` stores) against and
``benchmarks/study_nested.py`` measures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kernels import thread_count
from ..util.memory import release_free_memory
from .leaves import kd_leaves
from .tree import Interactions, PointTree, interactions, point_tree, triangle_distances

#: Face centroids per kd cell, each cell giving a node the far face nearest it among those
#: far from its parent to shape its skeleton (see :func:`reference_build`).
CELL_FACES = 32

#: Points per leaf at most (the tree halves a node until it holds no more). Measured on the
#: shared assets in their cages subdivided once (60,002-193,934 points in 392-864 faces,
#: one process per build, bench_scale's products): 64 against 32 stored files within 0.5%
#: of the size, bound 13-24% faster, and multiplied single frames up to 30% faster (fewer
#: nodes, longer rows); 128 stored files 1-5% larger.
NESTED_LEAF_POINTS = 64

#: Subtrees per thread in the product (see :func:`usd_somigliana.kernels.nested.nested_product`):
#: enough that the runs' shares even out where subtrees differ in size.
SUBTREES = 8

#: Cells at least (smaller cells in small cages): measured on a real mesh in its own
#: 104-face cage, four cells of 32 faces left errors of 6.3e-5 of the extent where every
#: far face shaping the skeletons left 6.7e-7 and sixteen cells 3.1e-6.
MIN_CELLS = 16

#: Ancestors whose interaction lists shape a node's skeleton besides its own.
ANCESTORS = 2


def flat_csr(parts: list, dtype) -> tuple[np.ndarray, np.ndarray]:
    """(offsets, values): the arrays of ``parts`` flattened end to end, in ``dtype``; each
    part is dropped from the list once copied (the numbers are held once, not twice)."""
    sizes = np.array([p.size for p in parts], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    flat = np.empty(int(offsets[-1]), dtype=dtype)
    released = 0
    for i in range(len(parts)):
        flat[offsets[i]:offsets[i + 1]] = np.ravel(parts[i])
        released += parts[i].nbytes
        parts[i] = None
        if released >= _RELEASE_BYTES:        # the freed parts back to the system as we go
            release_free_memory()
            released = 0
    release_free_memory()
    return offsets, flat


#: Bytes of parts copied and dropped after which :func:`flat_csr` hands the freed heap back.
_RELEASE_BYTES = 64 << 20


@dataclass(frozen=True)
class NestedLayout:
    """The flat arrays of a nested layout (see the module docstring).

    Attributes
    ----------
    tree : PointTree
        The point tree (:func:`.tree.point_tree`).
    width : int
        B, the binding's columns.
    skeleton : (n,) int64
        k per node.
    rows : (n,) int64
        r per node: its points at a leaf, its children's k summed above.
    pivot_offsets, pivots : int64
        Per node its (r,) pivots (CSR).
    interpolation_offsets, interpolation : int64, float64
        Per node its ((r - k) x k) rows of P, row-major (CSR over the flat values).
    coupled_offsets, coupled : int64
        Per node its (c,) coupled binding columns.
    coupling_offsets, couplings : int64, float64
        Per node its (k x c) couplings, row-major.
    near_column_offsets, near_columns : int64
        Per node its (n,) near columns (none above the leaves).
    near_offsets, near : int64, float64
        Per leaf its (m x n) near values, row-major.
    """

    tree: PointTree
    width: int
    skeleton: np.ndarray
    rows: np.ndarray
    pivot_offsets: np.ndarray
    pivots: np.ndarray
    interpolation_offsets: np.ndarray
    interpolation: np.ndarray
    coupled_offsets: np.ndarray
    coupled: np.ndarray
    coupling_offsets: np.ndarray
    couplings: np.ndarray
    near_column_offsets: np.ndarray
    near_columns: np.ndarray
    near_offsets: np.ndarray
    near: np.ndarray

    def __post_init__(self):
        # The stored numbers as read-only views (no copy): a layout read from a file holds
        # them read-only (views of USD's arrays), and numba compiles the product once per
        # array type, read-only or not, so a built layout that held writable ones compiled
        # the product again on its first deform after a bind (15-17 s).
        for name in ("interpolation", "couplings", "near"):
            view = getattr(self, name).view()
            view.setflags(write=False)
            object.__setattr__(self, name, view)

    @property
    def n_points(self) -> int:
        return len(self.tree.order)

    @property
    def stored_numbers(self) -> dict:
        """Numbers stored by part: near, interpolation, couplings."""
        return {"near": int(self.near.size), "interpolation": int(self.interpolation.size),
                "couplings": int(self.couplings.size)}

    def product(self, c: np.ndarray, split: int | None = None,
                dtype=np.float64) -> np.ndarray:
        """(N, k) in ``dtype`` (float32 or float64): the stored rows times ``c`` (B, k), each
        point's values rounded once as they are written. ``split``: the first face column
        (nv V), where the columns of c that are zero on the face columns (a local frame's 9
        of 12) or on the vertex columns are skipped; None: no split."""
        c = np.ascontiguousarray(c, dtype=np.float64)
        if c.ndim != 2 or c.shape[0] != self.width:
            raise ValueError(f"c must be ({self.width}, k); got shape {c.shape}")
        t = self.tree
        split = self.width if split is None else int(split)
        if np.dtype(dtype) not in (np.float32, np.float64):
            raise ValueError(f"dtype must be float32 or float64; got {np.dtype(dtype)}")
        out = np.empty((self.n_points, c.shape[1]), dtype=np.dtype(dtype))
        if self.n_points == 0:
            return out
        skeleton_offsets = np.concatenate([[0], np.cumsum(self.skeleton)]).astype(np.int64)
        from ..kernels.nested import nested_product

        levels = np.searchsorted(t.depth, np.arange(int(t.depth.max(initial=0)) + 2))
        threads = thread_count()
        # subtrees from the first depth with SUBTREES runs' worth of nodes, each depth first
        wide = np.flatnonzero(np.diff(levels) >= SUBTREES * threads)
        top = int(wide[0]) if len(wide) else len(levels) - 1
        passed = np.zeros((skeleton_offsets[levels[min(top + 1, len(levels) - 1)]],
                           c.shape[1]))
        vertex_used = np.flatnonzero(np.any(c[:split] != 0, axis=0))
        face_used = np.flatnonzero(np.any(c[split:] != 0, axis=0))
        if np.array_equal(vertex_used, face_used):
            # one pass over each row, not two segments: the lower levels' rows are a few
            # tens of columns, and each pass pays its sums' reduction (global frames on
            # 113,546 points in 416 faces: 34 ms against 43-58, the machine loaded)
            split = self.width
        nested_product(levels.astype(np.int64), t.order, t.start, t.children, self.skeleton,
                       self.rows, skeleton_offsets, self.pivot_offsets, self.pivots,
                       self.interpolation_offsets, self.interpolation, self.coupled_offsets,
                       self.coupled, self.coupling_offsets, self.couplings,
                       self.near_column_offsets, self.near_columns, self.near_offsets,
                       self.near, np.ascontiguousarray(c.T, dtype=self.couplings.dtype),
                       split, vertex_used, face_used, top, passed, *_by_dtype(out), threads)
        return out


def _by_dtype(out: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(out32, out64) for the compiled product: ``out`` as the one of its dtype, an empty
    (0, q) array as the other."""
    if out.dtype == np.float32:
        return out, np.empty((0, out.shape[1]))
    return np.empty((0, out.shape[1]), dtype=np.float32), out


class _Columns:
    """Binding columns of a kind's vertex and face fields, and of its per-face terms."""

    def __init__(self, cage, nv: int, nf: int):
        self.cage, self.nv, self.nf, self.V = cage, nv, nf, cage.n_vertices
        self.width = nv * cage.n_vertices + nf * cage.n_faces

    def vertices(self, vertices):
        return (self.nv * vertices[:, None] + np.arange(self.nv)).ravel()

    def faces(self, faces):
        return (self.nv * self.V + self.nf * faces[:, None] + np.arange(self.nf)).ravel()

    def terms(self, faces):
        """The binding column each per-face term of ``faces`` adds to (corners, then faces)."""
        corner = (self.nv * self.cage.faces[faces][..., None] + np.arange(self.nv)).ravel()
        return np.concatenate([corner, self.faces(faces)])

    def assemble(self, T, faces, columns):
        """T's terms of ``faces`` summed into the sorted binding ``columns`` (others dropped)."""
        from scipy.sparse import csr_matrix

        if len(columns) == 0:
            return np.zeros((T.shape[0], 0))
        tc = self.terms(faces)
        at = np.minimum(np.searchsorted(columns, tc), len(columns) - 1)
        keep = np.flatnonzero(columns[at] == tc)
        S = csr_matrix((np.ones(len(keep)), (keep, at[keep])), shape=(len(tc), len(columns)))
        return np.asarray((S.T @ T.T).T)


def interpolative(A: np.ndarray, cut: float) -> tuple[np.ndarray, np.ndarray]:
    """(pivots (r,), T ((r - k) x k)): A's rows ``pivots[:k]`` give the others,
    ``A[pivots[k:]] ~ T @ A[pivots[:k]]``, k where the pivoted QR of A^T falls below ``cut``
    (at least 1). The QR of A^T first (LAPACK's geqrf: A^T of a C-ordered A is the
    column-major array it takes), then the pivoted QR of its small R (geqp3): the same
    pivots as on A^T, a fraction of the time on a tall A^T. LAPACK is called directly:
    scipy.linalg's checks and workspace queries took a third of the time of the thousands
    of small factorizations of a build."""
    from scipy.linalg import lapack

    r = A.shape[0]
    if A.shape[1] > r:
        qr, _, _, info = lapack.dgeqrf(np.ascontiguousarray(A, dtype=np.float64).T)
        if info != 0:
            raise np.linalg.LinAlgError(f"geqrf failed (info {info})")
        R0 = np.triu(qr[:r])
    else:
        R0 = np.array(A.T, dtype=np.float64, order="F")
    R, jpvt, _, _, info = lapack.dgeqp3(R0, overwrite_a=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"geqp3 failed (info {info})")
    k = max(1, int(np.sum(np.abs(np.diag(R)) > cut)))
    if k == r:
        return (jpvt - 1).astype(np.int64), np.zeros((0, k))
    T, info = lapack.dtrtrs(R[:k, :k], R[:k, k:])
    if info != 0:
        raise np.linalg.LinAlgError(f"trtrs failed (info {info})")
    return (jpvt - 1).astype(np.int64), T.T


#: A sketched skeleton's sketch width: SKETCH_FACTOR r + SKETCH_EXTRA columns for r rows.
SKETCH_FACTOR, SKETCH_EXTRA = 3, 16

#: Its cut, as a share of the exact one: a sketch of 3r + 16 columns may shrink the rows'
#: differences by about 1 - sqrt(1/3) = 0.42 (a random map restricted to their span).
SKETCH_CUT = 0.4

#: Rows at least for a sketch: fewer make the exact QR about as cheap as the transform.
SKETCH_ROWS = 48


def _sketch_draws(r: int, n: int, width: int) -> tuple[int, np.ndarray, np.ndarray]:
    """(m, signs (n,), keep (width,)): the transform's padded length and the random signs
    and kept frequencies of :func:`_sketched_columns`, drawn from a generator seeded by the shape:
    the same rows give the same sketch on every machine."""
    import scipy.fft as sf

    m = sf.next_fast_len(n, real=True)          # zero padding: a fast length, the same norms
    rng = np.random.default_rng((n, r, 20231))
    signs = rng.integers(0, 2, n) * 2.0 - 1.0
    keep = np.sort(rng.choice(m, width, replace=False))
    return m, signs, keep


def _sketched_columns(values: np.ndarray, columns: np.ndarray, scale: np.ndarray,
                      width: int) -> np.ndarray:
    """(r, width): the rows ``values[:, columns] * scale`` (r, n) through a subsampled
    randomized cosine transform (random signs per column, an orthonormal DCT along the
    rows, ``width`` of its frequencies, scaled by sqrt(m / width)), which keeps the rows'
    inner products on average. The weighted columns are written straight into the
    transform's padded rows, transformed in place."""
    import scipy.fft as sf

    from ..kernels.nested import scaled_columns

    r, n = values.shape[0], len(columns)
    m, signs, keep = _sketch_draws(r, n, width)
    padded = scaled_columns(values, columns, scale * signs, np.empty((r, m)))
    padded = sf.dct(padded, axis=1, norm="ortho", workers=1, overwrite_x=True)
    sketch = padded[:, keep]
    sketch *= np.sqrt(m / width)
    return sketch


def sketched_interpolative(A: np.ndarray, cut: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`interpolative` of A (r, n) through :func:`_sketched_columns` of its columns when it is
    wide (n more than twice the sketch's width) and tall (:data:`SKETCH_ROWS`), cut at
    :data:`SKETCH_CUT` ``x cut``: the QR costs O(r^2 width) in place of O(r^2 n), after a
    transform of O(r n log n)."""
    A = np.ascontiguousarray(A, dtype=np.float64)
    n = A.shape[1]
    return columns_interpolative(A, np.arange(n), np.ones(n), cut)


def columns_interpolative(values: np.ndarray, columns: np.ndarray, scale: np.ndarray,
                          cut: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`sketched_interpolative` of ``values[:, columns] * scale`` (values (r, W)
    float64 C-contiguous, columns (n,) int64, scale (n,) float64), those columns never
    copied out of ``values`` on their own: a build node's skeleton from its rows' far
    columns, the same numbers to the bit."""
    from ..kernels.nested import scaled_columns

    r, n = values.shape[0], len(columns)
    width = SKETCH_FACTOR * r + SKETCH_EXTRA
    if n <= 2 * width or r < SKETCH_ROWS:
        return interpolative(scaled_columns(values, columns, scale, np.empty((r, n))), cut)
    return interpolative(_sketched_columns(values, columns, scale, width), SKETCH_CUT * cut)


def reference_build(entry, cage, geometry, points: np.ndarray, tolerance: float,
                    truncation: float, weights: np.ndarray, *, leaf: int = NESTED_LEAF_POINTS,
                    eta: float = 1.0, all_far: bool = False, counter: list | None = None
                    ) -> NestedLayout:
    """The nested layout of ``points`` (N, 3) in ``cage``, node by node in Python.

    Parameters
    ----------
    entry : CoordinateKind
        A kind with ``face_terms`` (Somigliana or Green).
    cage, geometry
        The validated cage and its :func:`usd_somigliana.kernels.rows3d.face_geometry`.
    points : (N, 3) float64
    tolerance, truncation : float
        A skeleton keeps the rows whose pivoted QR diagonal is above ``truncation x
        tolerance x`` the cage's largest extent, on far columns weighted by ``weights``.
    weights : (B,) float64
        Per binding column, what a unit error in it moves a deformed point (the largest
        probe coefficient it meets: :func:`.probes.probe_coefficients`).
    leaf, eta
        The tree's leaf size and the admissibility (:mod:`.tree`).
    all_far : bool
        Shape every skeleton by every face far from the node's parent, not only by the
        nearest per kd cell (a check of that choice).
    counter : list, optional
        ``counter[0]`` gets the (point, face) pairs computed added.
    """
    b = _Builder(entry, cage, geometry, points, truncation * tolerance, weights, leaf, eta,
                 all_far, counter)
    t, n = b.tree, b.tree.n_nodes
    skeleton_rows = [None] * n
    parts = {key: [None] * n for key in PARTS}
    rows_count, skeleton = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    for i in range(n - 1, -1, -1):                   # children before parents
        if t.children[i, 0] < 0:
            rows = t.points_of(i)
            parts["near_columns"][i], parts["near"][i] = b.near(i, rows)
        else:
            rows = np.concatenate([skeleton_rows[k] for k in t.children[i]])
            parts["near_columns"][i], parts["near"][i] = np.zeros(0, np.int64), np.zeros((0, 0))
        pivots, T, G, coupled = b.skeleton(i, rows)
        skeleton[i], rows_count[i] = T.shape[1], len(rows)
        skeleton_rows[i] = rows[pivots[:T.shape[1]]]
        parts["pivots"][i], parts["interpolation"][i] = pivots, T
        parts["couplings"][i], parts["coupled"][i] = G, coupled
    return assemble(t, b.cols.width, skeleton, rows_count, parts)


#: A build's parts per node, in the order :func:`assemble` lays them out.
PARTS = ("pivots", "interpolation", "coupled", "couplings", "near_columns", "near")


def assemble(tree: PointTree, width: int, skeleton: np.ndarray, rows: np.ndarray,
             parts: dict, dtype=np.float64) -> NestedLayout:
    """The layout of a build's per-node ``parts`` (a list per name of :data:`PARTS`, emptied
    as they are copied), its couplings and near blocks in ``dtype``, its interpolations
    float64."""
    flat = []
    for key in PARTS:
        flat += flat_csr(parts[key], np.int64 if key in ("pivots", "coupled", "near_columns")
                         else np.float64 if key == "interpolation" else dtype)
    return NestedLayout(tree, width, skeleton, rows, *flat)


class _Builder:
    """What :func:`reference_build` needs per node: the tree, its far sets, the shaping cells."""

    def __init__(self, entry, cage, geometry, points, scaled_cut, weights, leaf, eta, all_far,
                 counter):
        nv, nf = entry.field_counts(3)
        V, F = cage.n_vertices, cage.n_faces
        self.entry, self.cage, self.geometry, self.points = entry, cage, geometry, points
        self.cols, self.weights, self.all_far, self.counter = \
            _Columns(cage, nv, nf), weights, all_far, counter
        self.triangles = cage.points[cage.faces]
        self.cut = scaled_cut * float(np.ptp(cage.points, axis=0).max())
        size = max(1, min(CELL_FACES, F // MIN_CELLS))
        self.cells = [np.sort(c) for c in kd_leaves(self.triangles.mean(axis=1), size)]
        self.incident = np.zeros((V, F), dtype=bool)
        self.incident[cage.faces.ravel(), np.repeat(np.arange(F), 3)] = True
        t = self.tree = point_tree(points, leaf)
        self.lists = interactions(t, cage.points, cage.faces, eta)
        row = Interactions.row
        self.far = np.zeros((t.n_nodes, F), dtype=bool)
        self.far_vertex = np.zeros((t.n_nodes, V), dtype=bool)
        for i in range(t.n_nodes):                   # far sets, from the root down
            if t.parent[i] >= 0:
                self.far[i], self.far_vertex[i] = self.far[t.parent[i]], \
                    self.far_vertex[t.parent[i]]
            self.far[i, row(self.lists.far_faces, i)] = True
            self.far_vertex[i, row(self.lists.far_vertices, i)] = True

    def terms(self, rows, faces):
        if self.counter is not None:
            self.counter[0] += len(rows) * len(faces)
        return self.entry.face_terms(self.cage, self.geometry, self.points[rows], faces)

    def near(self, i, rows):
        """A leaf's near columns and their values at its points."""
        row = Interactions.row
        near_faces = row(self.lists.near_faces, i)
        near_vertices = row(self.lists.near_vertices, i)
        touching = np.flatnonzero(~self.far[i] | self.incident[near_vertices].any(axis=0))
        columns = np.sort(np.concatenate([self.cols.vertices(near_vertices),
                                          self.cols.faces(near_faces)]))
        return columns, self.cols.assemble(self.terms(rows, touching), touching, columns)

    def shaping(self, i, coupled_faces):
        """The faces whose far terms shape node i's skeleton."""
        t, row = self.tree, Interactions.row
        parent = t.parent[i]
        far_parent = self.far[parent] if parent >= 0 else np.zeros(self.cage.n_faces, bool)
        shaping, a = coupled_faces, parent
        for _ in range(ANCESTORS):
            if a < 0:
                break
            shaping = np.union1d(shaping, row(self.lists.far_faces, a))
            a = t.parent[a]
        if self.all_far:
            return np.union1d(shaping, np.flatnonzero(far_parent))
        if far_parent.any():
            distance = triangle_distances(t.centres[i][None], self.triangles)[0]
            nearest = [c[far_parent[c]][np.argmin(distance[c[far_parent[c]]])]
                       for c in self.cells if far_parent[c].any()]
            shaping = np.union1d(shaping, np.asarray(nearest, dtype=np.int64))
        return shaping

    def skeleton(self, i, rows):
        """(pivots, T, couplings, coupled columns) of node i over its ``rows``."""
        row, cols = Interactions.row, self.cols
        new_faces, new_vertices = row(self.lists.far_faces, i), row(self.lists.far_vertices, i)
        coupled_faces = np.union1d(new_faces,
                                   np.flatnonzero(self.incident[new_vertices].any(axis=0)))
        coupled = np.sort(np.concatenate([cols.vertices(new_vertices), cols.faces(new_faces)]))
        shaping = self.shaping(i, coupled_faces)
        if len(shaping) == 0:                        # nothing far yet: every row a skeleton
            return (np.arange(len(rows)), np.zeros((0, len(rows))), np.zeros((len(rows), 0)),
                    coupled)
        values = self.terms(rows, shaping)
        tc = cols.terms(shaping)
        vertex = np.where(tc < cols.nv * cols.V, tc // cols.nv, 0)
        far_term = (tc >= cols.nv * cols.V) | self.far_vertex[i][vertex]
        pivots, T = interpolative(values[:, far_term] * self.weights[tc[far_term]], self.cut)
        return pivots, T, cols.assemble(values[pivots[:T.shape[1]]], shaping, coupled), coupled
