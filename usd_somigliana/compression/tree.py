"""The point cluster tree of a nested layout and which cage elements are far from its nodes.

A nested layout (docs/theory.md section 9, "Nested point bases") cuts the points into a
binary kd tree and stores each cage face's and vertex's columns once on every path from a
leaf to the root: dense at a leaf where they are near it, or through the skeleton of the
first node on the path they are far from. This module holds the geometry of that split,
with no binding numbers:

- :func:`point_tree`: the tree, its nodes in breadth-first order (a level's nodes are
  consecutive, each node's points a contiguous range of one permutation);
- :func:`triangle_distances`: exact distances from points to triangles (compiled);
- :func:`interactions`: per node, the faces and vertices that become far there (far from it,
  not from its parent), and per leaf the near ones. A face is far from a node when the
  distance from the node's box centre to the triangle, less half the box diagonal (a lower
  bound of every point's distance in the box), exceeds the diagonal over ``eta``; a vertex
  when all its faces are. A node inherits its parent's far elements (a child's box is
  inside its parent's, so the test itself nearly always agrees), so the lists partition
  each leaf's columns: tested in tests/test_nested_tree.py.

The numerical core: numpy and numba, no pxr.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The admissibility of the study (docs/theory.md section 9): far when the distance from the
#: box exceeds its diagonal.
ETA = 1.0


@dataclass(frozen=True)
class PointTree:
    """A binary kd tree of points, its nodes in breadth-first order.

    Attributes
    ----------
    order : (N,) int64 array
        The points in tree order: node i holds ``order[start[i]:stop[i]]``.
    start, stop : (n,) int64 arrays
        Each node's range of ``order``.
    children : (n, 2) int64 array
        A node's two children (-1 for a leaf); the first holds the lower half of the
        longest side of its box.
    parent : (n,) int64 array
        A node's parent (-1 for the root, node 0).
    depth : (n,) int64 array
        The root's is 0; nodes of one depth are consecutive.
    lo, hi : (n, 3) float64 arrays
        Each node's bounding box.
    """

    order: np.ndarray
    start: np.ndarray
    stop: np.ndarray
    children: np.ndarray
    parent: np.ndarray
    depth: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @property
    def n_nodes(self) -> int:
        return len(self.start)

    @property
    def leaves(self) -> np.ndarray:
        """The leaves' node indices, in order."""
        return np.flatnonzero(self.children[:, 0] < 0)

    def points_of(self, node: int) -> np.ndarray:
        """The indices of the points node ``node`` holds."""
        return self.order[self.start[node]:self.stop[node]]

    @property
    def centres(self) -> np.ndarray:
        return 0.5 * (self.lo + self.hi)

    @property
    def diagonals(self) -> np.ndarray:
        return np.linalg.norm(self.hi - self.lo, axis=1)


def point_tree(points: np.ndarray, leaf: int) -> PointTree:
    """The kd tree of ``points`` (N, 3): each node of more than ``leaf`` points (>= 1) cut in
    two halves (sizes differing by at most one) across the longest side of its box."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3); got shape {points.shape}")
    if leaf < 1:
        raise ValueError(f"leaf must be at least 1; got {leaf}")
    order = np.arange(len(points), dtype=np.int64)
    start, stop, parent, depth = [0], [len(points)], [-1], [0]
    children, boxes = [], {}
    i = 0
    while i < len(start):                    # breadth first: children join the end
        a, b = start[i], stop[i]
        if b - a > leaf:
            p = points[order[a:b]]
            boxes[i] = (p.min(axis=0), p.max(axis=0))
            axis = int(np.argmax(boxes[i][1] - boxes[i][0]))
            order[a:b] = order[a:b][np.argsort(p[:, axis], kind="stable")]
            half = a + (b - a) // 2
            children.append((len(start), len(start) + 1))
            start += [a, half]
            stop += [half, b]
            parent += [i, i]
            depth += [depth[i] + 1] * 2
        else:
            children.append((-1, -1))
        i += 1
    start_a, stop_a = np.array(start, dtype=np.int64), np.array(stop, dtype=np.int64)
    lo, hi = np.zeros((len(start), 3)), np.zeros((len(start), 3))
    for node, (low, high) in boxes.items():
        lo[node], hi[node] = low, high
    # the leaves' boxes in two passes over the points in order (the leaves tile it)
    leaves = np.flatnonzero((np.array([c[0] for c in children]) < 0) & (stop_a > start_a))
    leaves = leaves[np.argsort(start_a[leaves])]
    if len(leaves):
        p = points[order]
        lo[leaves] = np.minimum.reduceat(p, start_a[leaves], axis=0)
        hi[leaves] = np.maximum.reduceat(p, start_a[leaves], axis=0)
    return PointTree(order, start_a, stop_a, np.array(children, dtype=np.int64).reshape(-1, 2),
                     np.array(parent, dtype=np.int64), np.array(depth, dtype=np.int64), lo, hi)


def triangle_distances(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(m, F) float64: the distance from each of ``points`` (m, 3) to each of ``triangles``
    (F, 3, 3), exact (the closest point by the Voronoi regions of the triangle's corners,
    edges and face), in parallel over the points."""
    from ..kernels.closest import triangle_distance_matrix

    points = np.ascontiguousarray(points, dtype=np.float64)
    triangles = np.ascontiguousarray(triangles, dtype=np.float64)
    out = np.empty((len(points), len(triangles)))
    triangle_distance_matrix(points, triangles, out)
    return out


@dataclass(frozen=True)
class Interactions:
    """Which cage elements become far at each node of a :class:`PointTree`, and which are near
    each leaf: lists in CSR form (``indices[indptr[i]:indptr[i + 1]]``, sorted).

    Attributes
    ----------
    far_faces, far_vertices : (indptr (n + 1,), indices) int64 arrays
        Per node, the faces (vertices) far from it and not from its parent.
    near_faces, near_vertices : (indptr (n + 1,), indices) int64 arrays
        Per node, the faces (vertices) not far from it: kept for leaves only (empty
        elsewhere).
    """

    far_faces: tuple
    far_vertices: tuple
    near_faces: tuple
    near_vertices: tuple

    @staticmethod
    def row(csr: tuple, i: int) -> np.ndarray:
        indptr, indices = csr
        return indices[indptr[i]:indptr[i + 1]]


#: Nodes whose distances to every face are held at once (a bounded working set: at most
#: this many x F float64).
_CHUNK = 2048


def interactions(tree: PointTree, cage_points: np.ndarray, cage_faces: np.ndarray,
                 eta: float = ETA) -> Interactions:
    """The interaction lists of ``tree``'s nodes with the cage (``cage_points`` (V, 3),
    ``cage_faces`` (F, 3)) at admissibility ``eta`` > 0 (see the module docstring).
    Working memory: one depth's far flags (nodes x F bools) and :data:`_CHUNK` x F
    distances."""
    if not eta > 0:
        raise ValueError(f"eta must be positive; got {eta}")
    cage_points = np.asarray(cage_points, dtype=np.float64)
    cage_faces = np.asarray(cage_faces, dtype=np.int64)
    V, F = len(cage_points), len(cage_faces)
    triangles = cage_points[cage_faces]
    centres, diagonals = tree.centres, tree.diagonals
    # far-ness of a vertex: none of its faces near. near_count = (~far) @ incidence
    from scipy.sparse import csr_matrix

    incidence = csr_matrix((np.ones(3 * F), (np.repeat(np.arange(F), 3), cage_faces.ravel())),
                           shape=(F, V))
    n = tree.n_nodes
    parts: dict = {"far_f": [], "far_v": [], "near_f": [], "near_v": []}
    leaf = tree.children[:, 0] < 0
    row_of = np.full(n, -1, dtype=np.int64)          # a node's row in its level's far flags
    previous = (np.zeros((0, F), dtype=bool), np.zeros((0, V), dtype=bool))
    for d in range(int(tree.depth.max(initial=0)) + 1):
        level = np.flatnonzero(tree.depth == d)      # breadth first: in node order
        row_of[level] = np.arange(len(level))
        level_far = (np.zeros((len(level), F), dtype=bool),
                     np.zeros((len(level), V), dtype=bool))
        for c0 in range(0, len(level), _CHUNK):
            nodes = level[c0:c0 + _CHUNK]
            gap = triangle_distances(centres[nodes], triangles) - 0.5 * diagonals[nodes, None]
            far = eta * gap > diagonals[nodes, None]
            parents = tree.parent[nodes]
            has = parents >= 0
            pf = np.zeros((len(nodes), F), dtype=bool)
            pv = np.zeros((len(nodes), V), dtype=bool)
            pf[has] = previous[0][row_of[parents[has]]]
            pv[has] = previous[1][row_of[parents[has]]]
            far |= pf
            vertex_far = np.asarray(incidence.T @ (~far).T.astype(np.float64)).T == 0
            vertex_far |= pv
            is_leaf = leaf[nodes, None]
            for key, mask in (("far_f", far & ~pf), ("far_v", vertex_far & ~pv),
                              ("near_f", ~far & is_leaf), ("near_v", ~vertex_far & is_leaf)):
                rows, cols = np.nonzero(mask)           # row by row, each row's sorted
                parts[key].append((np.bincount(rows, minlength=len(nodes)), cols))
            level_far[0][c0:c0 + len(nodes)] = far
            level_far[1][c0:c0 + len(nodes)] = vertex_far
        previous = level_far

    def csr(pieces):
        sizes = np.concatenate([c for c, _ in pieces]).astype(np.int64)
        indptr = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        return indptr, np.concatenate([i for _, i in pieces]).astype(np.int64)

    far_f, far_v, near_f, near_v = (parts[k] for k in ("far_f", "far_v", "near_f", "near_v"))
    return Interactions(csr(far_f), csr(far_v), csr(near_f), csr(near_v))
