"""The nested layout's build at the kernels' speed (docs/theory.md section 9): a level of the
point tree at a time, every node's rows computed in one parallel kernel call on the sub-cage
of the faces it needs, from the leaves up.

Per node (its rows: its points at a leaf, its children's skeleton points above) the faces
computed are its *shaping* faces, all far from it: those that become far there and the faces
around the vertices that do, its parent's and grandparent's new far faces, and the far face
nearest it in each kd cell of face centroids (:data:`.nested.CELL_FACES`); at a leaf also
every face near it and every face around a vertex near it. On that sub-cage the kernel sums a
vertex's terms over the computed faces only (``kernels/nested.somigliana_sub_rows``), which is
a vertex's whole column wherever the layout stores it:

- a leaf's near vertex has every face around it computed (they are near it or around a near
  vertex), and a vertex that becomes far at a node has every face around it among the node's
  shaping faces;
- the skeleton is shaped on every computed far column (a far vertex's partial sums are sums
  of its per-face terms, as good a sample of its far field), weighted by ``weights``.

What :func:`build` holds at once: the tree's far sets (nodes x F and nodes x V booleans), one
kernel call's rows (at most :data:`CALL_BYTES`, or one node's), and the layout it returns.
The numerical core: numpy, scipy and numba, no pxr.
"""

from __future__ import annotations

import numpy as np

from ..util.signals import check_terminated
from .leaves import kd_leaves
from .nested import (
    ANCESTORS,
    CELL_FACES,
    MIN_CELLS,
    PARTS,
    NestedLayout,
    assemble,
    sketched_interpolative,
)
from .threads import one_blas_thread, product_pool
from .tree import ETA, Interactions, interactions, point_tree, triangle_distances

#: The rows one kernel call writes at most (float64 bytes; a node's rows go in one call), into
#: one buffer kept for the whole build: a fresh buffer per call cost its first-touch page
#: faults every time (325-400 ns per pair computed where a warm one took 85-100).
CALL_BYTES = 32 << 20

#: Nodes whose distances to every face are held at once when choosing their cells' faces.
_DISTANCE_NODES = 2048


def _mask(csr: tuple, n: int, width: int) -> np.ndarray:
    indptr, indices = csr
    m = np.zeros((n, width), dtype=bool)
    m[np.repeat(np.arange(n), np.diff(indptr)), indices] = True
    return m


class _Sets:
    """Per node of a tree, as boolean masks: the faces and vertices far from it, those that
    become far there, and the faces its skeleton or its near block need."""

    def __init__(self, tree, lists: Interactions, cage):
        from scipy.sparse import csr_matrix

        n, V, F = tree.n_nodes, cage.n_vertices, cage.n_faces
        self.tree, self.cage = tree, cage
        self.new_faces = _mask(lists.far_faces, n, F)
        self.new_vertices = _mask(lists.far_vertices, n, V)
        self.far, self.far_vertex = self.new_faces.copy(), self.new_vertices.copy()
        for d in range(1, int(tree.depth.max(initial=0)) + 1):     # inherit, top down
            level = np.flatnonzero(tree.depth == d)
            self.far[level] |= self.far[tree.parent[level]]
            self.far_vertex[level] |= self.far_vertex[tree.parent[level]]
        self.around = csr_matrix((np.ones(3 * F), (cage.faces.ravel(), np.repeat(np.arange(F), 3))),
                                 shape=(V, F))
        self.triangles = cage.points[cage.faces]
        size = max(1, min(CELL_FACES, F // MIN_CELLS))
        self.cells = [np.sort(c) for c in kd_leaves(self.triangles.mean(axis=1), size)]

    def faces_around(self, vertex_mask: np.ndarray) -> np.ndarray:
        """(m, F) bool: the faces around any vertex of each row of ``vertex_mask`` (m, V)."""
        return np.asarray((self.around.T @ vertex_mask.T.astype(np.float64)).T) > 0

    def shaping(self, nodes: np.ndarray) -> np.ndarray:
        """(len(nodes), F) bool: the faces shaping each node's skeleton."""
        t = self.tree
        mask = self.new_faces[nodes] | self.faces_around(self.new_vertices[nodes])
        a = t.parent[nodes]
        for _ in range(ANCESTORS):
            has = a >= 0
            mask[has] |= self.new_faces[a[has]]
            a = np.where(has, t.parent[np.maximum(a, 0)], -1)
        parents = t.parent[nodes]
        for c0 in range(0, len(nodes), _DISTANCE_NODES):
            part = slice(c0, c0 + _DISTANCE_NODES)
            far_parent = np.zeros((len(nodes[part]), self.cage.n_faces), dtype=bool)
            has = parents[part] >= 0
            far_parent[has] = self.far[parents[part][has]]
            if not far_parent.any():
                continue
            distance = triangle_distances(t.centres[nodes[part]], self.triangles)
            distance[~far_parent] = np.inf
            rows = np.arange(len(distance))
            for cell in self.cells:
                j = np.argmin(distance[:, cell], axis=1)
                ok = np.isfinite(distance[rows, cell[j]])
                mask[c0 + rows[ok], cell[j[ok]]] = True
        return mask

    def touching(self, leaves: np.ndarray) -> np.ndarray:
        """(len(leaves), F) bool: the faces a leaf's near block needs."""
        return ~self.far[leaves] | self.faces_around(~self.far_vertex[leaves])


def build(entry, cage, geometry, points: np.ndarray, tolerance: float, truncation: float,
          weights: np.ndarray, *, leaf: int = 32, eta: float = ETA, counter: list | None = None,
          progress=None, dtype=np.float64) -> NestedLayout:
    """The nested layout of ``points`` (N, 3) in ``cage``, as
    :func:`.nested.reference_build` defines it, a level at a time in compiled calls.

    Parameters
    ----------
    entry : CoordinateKind
        The Somigliana kind (the only one with a sub-cage kernel).
    cage, geometry
        The validated cage and its :func:`usd_somigliana.kernels.rows3d.face_geometry`.
    points : (N, 3) float64
    tolerance, truncation : float
        A skeleton keeps the rows whose pivoted QR diagonal is above ``truncation x
        tolerance x`` the cage's largest extent, on far columns weighted by ``weights``.
    weights : (B,) float64
        Per binding column, what a unit error in it moves a deformed point.
    leaf, eta
        The tree's leaf size and admissibility (:mod:`.tree`).
    counter : list, optional
        ``counter[0]`` gets the (point, face) pairs computed added.
    progress : callable(done, total), optional
        Called with the levels done and the tree's levels as each finishes.
    dtype : {numpy.float64, numpy.float32}
        The couplings' and near blocks' storage (each node's rounded as it is made); the
        interpolations stay float64 (a tenth of the numbers: rounded to float32, their
        products down the tree's levels took 0.9-1.4e-6 of the cage's extent on the probes
        of the shared assets in their cages, where the couplings' rounding took 0.8-1.4e-6).
    """
    if entry.name != "somigliana":
        raise ValueError(f"the nested build computes Somigliana rows only; got kind {entry.name!r}")
    points = np.ascontiguousarray(points, dtype=np.float64)
    nv, nf = entry.field_counts(3)
    width = nv * cage.n_vertices + nf * cage.n_faces
    weights = np.asarray(weights, dtype=np.float64)
    if weights.shape != (width,):
        raise ValueError(f"weights must be ({width},); got shape {weights.shape}")
    tree = point_tree(points, leaf)
    sets = _Sets(tree, interactions(tree, cage.points, cage.faces, eta), cage)
    cut = truncation * tolerance * float(np.ptp(cage.points, axis=0).max())
    state = _State(tree, width, dtype)
    buffer = [np.empty(0)]
    for d in range(int(tree.depth.max(initial=0)), -1, -1):      # children before parents
        level = np.flatnonzero(tree.depth == d)
        is_leaf = tree.children[level, 0] < 0
        need = sets.shaping(level)
        need[is_leaf] |= sets.touching(level[is_leaf])
        row_sets = [tree.points_of(i) if lf else
                    np.concatenate([state.skeleton_points[c] for c in tree.children[i]])
                    for i, lf in zip(level, is_leaf, strict=True)]
        for nodes, rows, faces, values in _rows_in_calls(cage, geometry, points, level,
                                                          row_sets, need, counter, buffer):
            check_terminated()                       # a signal stops the build between calls
            with one_blas_thread():                  # a node per thread, BLAS on one
                list(product_pool().map(
                    lambda a: state.node(*a, sets, weights, cut),
                    [(i, r, verts, fs, v) for i, r, (verts, fs), v
                     in zip(nodes, rows, faces, values, strict=True)]))
        if progress is not None:
            levels = int(tree.depth.max(initial=0)) + 1
            progress(levels - d, levels)
    return state.layout()


def _rows_in_calls(cage, geometry, points, level, row_sets, need, counter, buffer):
    """Yield (nodes, their rows, their (vertices, faces), their (r, 10 n_v + 7 n_f) values) a
    kernel call at a time, each call at most CALL_BYTES of values (or one node's), written
    into ``buffer[0]`` (grown as needed, kept between calls: pages touched once, not once
    per call; the values yielded are views into it, valid until the next call)."""
    from ..kernels.nested import somigliana_sub_rows, sub_meshes

    rows_count = np.array([len(r) for r in row_sets], dtype=np.int64)
    face_counts = need.sum(axis=1)
    face_offsets = np.concatenate([[0], np.cumsum(face_counts)]).astype(np.int64)
    faces = np.nonzero(need)[1].astype(np.int64)
    vo, vs, eo, es = sub_meshes(cage.faces, cage.face_edges, cage.n_vertices, len(cage.edges),
                                face_offsets, faces)
    widths = 10 * np.diff(vo) + 7 * face_counts
    sizes = rows_count * widths
    if counter is not None:
        counter[0] += int((rows_count * face_counts).sum())
    a = 0
    while a < len(level):
        b = a + max(1, int(np.searchsorted(np.cumsum(sizes[a:]) * 8, CALL_BYTES, "right")))
        sel = np.arange(a, b)
        out_offsets = np.concatenate([[0], np.cumsum(sizes[sel])]).astype(np.int64)
        if buffer[0].size < out_offsets[-1]:
            buffer[0] = np.empty(max(int(out_offsets[-1]), CALL_BYTES // 8))
        out = buffer[0]
        ro = np.concatenate([[0], np.cumsum(rows_count[sel])]).astype(np.int64)
        rows = np.concatenate([row_sets[j] for j in sel]).astype(np.int64)
        fo = face_offsets[a:b + 1] - face_offsets[a]
        f = faces[face_offsets[a]:face_offsets[b]]
        vo_c, eo_c = vo[a:b + 1] - vo[a], eo[a:b + 1] - eo[a]
        somigliana_sub_rows(cage.points, cage.faces, cage.edges, cage.face_edges,
                            cage.face_edge_sign, geometry.frame, geometry.loc, geometry.grad,
                            geometry.etau, geometry.em, geometry.edge_dir, geometry.edge_len,
                            points, ro, rows, fo, f, vo_c, vs[vo[a]:vo[b]], eo_c,
                            es[eo[a]:eo[b]], out_offsets, out)
        yield (level[sel], [row_sets[j] for j in sel],
               [(vs[vo[j]:vo[j + 1]], faces[face_offsets[j]:face_offsets[j + 1]]) for j in sel],
               [out[out_offsets[j - a]:out_offsets[j - a + 1]].reshape(rows_count[j], widths[j])
                for j in sel])
        a = b


class _State:
    """The layout's parts as nodes finish, and each node's skeleton points for its parent."""

    def __init__(self, tree, width: int, dtype):
        n = tree.n_nodes
        self.tree, self.width, self.dtype = tree, width, np.dtype(dtype)
        self.parts = {key: [None] * n for key in PARTS}
        self.skeleton_points = [None] * n
        self.rows, self.skeleton = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)

    def node(self, i, rows, verts, faces, values, sets: _Sets, weights, cut):
        """Node i's pivots, interpolation, couplings (and near block at a leaf) from its
        ``values`` (r, 10 n_v + 7 n_f) on the sub-cage of ``verts`` and ``faces``."""
        V = sets.cage.n_vertices
        column = np.concatenate([(10 * verts[:, None] + np.arange(10)).ravel(),
                                 (10 * V + 7 * faces[:, None] + np.arange(7)).ravel()])

        def per_column(vertex_flags, face_flags):
            return np.concatenate([np.repeat(vertex_flags[verts], 10),
                                   np.repeat(face_flags[faces], 7)])

        p = self.parts
        if self.tree.children[i, 0] < 0:
            near = per_column(~sets.far_vertex[i], ~sets.far[i])
            p["near_columns"][i] = column[near]
            p["near"][i] = values[:, near].astype(self.dtype)
        else:
            p["near_columns"][i], p["near"][i] = np.zeros(0, np.int64), np.zeros((0, 0))
        coupled = per_column(sets.new_vertices[i], sets.new_faces[i])
        far = per_column(sets.far_vertex[i], sets.far[i])
        if far.any():
            pivots, T = sketched_interpolative(values[:, far] * weights[column[far]], cut)
        else:                                            # nothing far yet: every row kept
            pivots, T = np.arange(len(rows)), np.zeros((0, len(rows)))
        k = T.shape[1]
        p["pivots"][i], p["interpolation"][i] = pivots.astype(np.int64), T
        p["coupled"][i] = column[coupled]
        p["couplings"][i] = values[pivots[:k]][:, coupled].astype(self.dtype)
        self.skeleton[i], self.rows[i] = k, len(rows)
        self.skeleton_points[i] = rows[pivots[:k]]

    def layout(self) -> NestedLayout:
        return assemble(self.tree, self.width, self.skeleton, self.rows, self.parts, self.dtype)
