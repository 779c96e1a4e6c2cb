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

from ..geometry.cage import validate_cage
from ..kinds import kind
from ..util.signals import check_terminated
from .leaves import kd_leaves
from .nested import (
    ANCESTORS,
    CELL_FACES,
    MIN_CELLS,
    NESTED_LEAF_POINTS,
    PARTS,
    NestedLayout,
    assemble,
    columns_interpolative,
)
from .threads import one_blas_thread, product_pool
from .tree import ETA, Interactions, interactions, point_tree, triangle_distances

#: The rows one kernel call writes at most (float64 bytes; a node's rows go in one call), into
#: one buffer kept for the whole build: a fresh buffer per call cost its first-touch page
#: faults every time (325-400 ns per pair computed where a warm one took 85-100).
CALL_BYTES = 32 << 20

#: Nodes whose distances to every face are held at once when choosing their cells' faces.
_DISTANCE_NODES = 2048

#: A build's time after its set up (the tree, its far sets, the kernels loaded) over its
#: leaf level's, the check of :func:`.nested_binding.compress_nested` included, is
#: LEVEL_BASE + LEVEL_SLOPE x F / sqrt(N) (:func:`level_factor`): the more faces against
#: the points, the more the levels above the leaves compute. Fitted (least squares, on the
#: means of two runs) on the shared assets in their own cages and subdivided once with
#: them (15,002-193,934 points in 98-864 faces, F / sqrt(N) 0.45-3.5; leaves of at most
#: :data:`.nested.NESTED_LEAF_POINTS`): measured 3.6-6.2, the fit 0.88-1.08x the means
#: (``python benchmarks/bench_default.py --calibrate`` prints both per scene). With leaves
#: of 32 points it had measured 3.8-9.9 (3.5 + 1.6 F / sqrt(N)).
LEVEL_BASE, LEVEL_SLOPE = 3.5, 0.73


def level_factor(n_points: int, n_faces: int) -> float:
    """What a nested build of ``n_points`` in ``n_faces`` takes after its set up, in units
    of its leaf level (:data:`LEVEL_BASE`)."""
    return LEVEL_BASE + LEVEL_SLOPE * n_faces / max(1.0, float(n_points)) ** 0.5


class OverBudget(Exception):
    """A build with a ``budget`` predicted to take longer (``predicted`` seconds in all)."""

    def __init__(self, predicted: float, budget: float, leaves: int):
        super().__init__(f"predicted {predicted:.3g} s, more than the budget of {budget:.3g} s")
        self.predicted, self.budget, self.leaves = predicted, budget, leaves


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
          weights: np.ndarray, *, leaf: int = NESTED_LEAF_POINTS, eta: float = ETA,
          counter: list | None = None, progress=None, dtype=np.float64,
          budget: float | None = None, timings: dict | None = None,
          map_subtrees=None) -> NestedLayout:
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
    budget : float > 0, optional
        Seconds the build may take, its check included: after :data:`JUDGE_SHARE` of the
        leaf level (its leaves spread over the whole tree; two calls at least), the set up
        plus the leaf level's time (so far, and the rest at the rate of the calls after
        the first) times :func:`level_factor` predicts the whole; a prediction that
        :data:`HEADROOM` puts over the budget raises :class:`OverBudget` there. None: no
        limit.
    timings : dict, optional
        Gets the seconds of the set up (``"setup"``), of the leaf level (``"leaves"``; and
        ``"judged_leaves"``, as a budget's judgement predicts it from its first part) and
        of the whole build (``"build"``). With a budget, the kernels are loaded (compiled,
        the first time in an install) before the clock starts: the budget judges the
        build, not the install.

    map_subtrees : callable(jobs), optional
        Builds subtrees elsewhere (a cluster: see :func:`usd_somigliana.farm.bind_distributed`):
        the levels from the leaves up to depth :data:`SUBTREE_DEPTH` are cut into one job per
        node there, ``jobs`` a list of ``(kind name, cage points, cage triangles, points,
        tolerance, truncation, weights, dtype, root, leaf, eta)``, each for
        :func:`build_subtree`; it yields their results in any order. The levels above are
        built here. The layout is the same as built here alone. Not with ``budget``.

    The leaf level is computed in the bit-reversed order of its nodes (any first part is
    spread over the tree); the layout does not depend on the order.
    """
    import time

    if entry.name != "somigliana":
        raise ValueError(f"the nested build computes Somigliana rows only; got kind {entry.name!r}")
    points = np.ascontiguousarray(points, dtype=np.float64)
    nv, nf = entry.field_counts(3)
    width = nv * cage.n_vertices + nf * cage.n_faces
    weights = np.asarray(weights, dtype=np.float64)
    if weights.shape != (width,):
        raise ValueError(f"weights must be ({width},); got shape {weights.shape}")
    if budget is not None and map_subtrees is not None:
        raise ValueError("a budget judges a build made here: not with map_subtrees")
    run = _Levels(cage, geometry, points, weights, tolerance, truncation, counter)
    if budget is not None:      # before the clock: a first compile is the install's, once
        _load_kernels(cage, geometry, points, run.buffer)
    started = time.perf_counter()
    tree = point_tree(points, leaf)
    run.set_tree(tree, _Sets(tree, interactions(tree, cage.points, cage.faces, eta), cage),
                 _State(tree, width, dtype))
    deepest = int(tree.depth.max(initial=0))
    setup = time.perf_counter() - started
    judge = None if budget is None and timings is None else _Judge(
        np.inf if budget is None else budget, started, setup,
        level_factor(len(points), cage.n_faces))
    top = deepest
    if map_subtrees is not None:
        top = min(deepest, SUBTREE_DEPTH) - 1
        roots = np.flatnonzero(tree.depth == top + 1)
        jobs = [(entry.name, cage.points, cage.faces, points, tolerance, truncation, weights,
                 np.dtype(dtype).str, int(r), leaf, eta) for r in roots]
        for result in map_subtrees(jobs):
            check_terminated()
            run.state.adopt(result)
        if progress is not None:
            progress(deepest - top, deepest + 1)
    for d in range(top, -1, -1):          # children before parents
        run.level(d, judge=judge if d == deepest else None)
        if d == deepest and timings is not None:
            timings.update(leaves=time.perf_counter() - started - setup,
                           judged_leaves=judge.leaves)
        if progress is not None:
            progress(deepest + 1 - d, deepest + 1)
    layout = run.state.layout()
    if timings is not None:
        timings.update(setup=setup, build=time.perf_counter() - started)
    return layout


#: The depth whose nodes root the subtrees a spread build sends out (16 of them, each
#: every level below it).
SUBTREE_DEPTH = 4


def build_subtree(kind_name: str, cage_points: np.ndarray, cage_faces: np.ndarray,
                  points: np.ndarray, tolerance: float, truncation: float,
                  weights: np.ndarray, dtype: str, root: int, leaf: int = NESTED_LEAF_POINTS,
                  eta: float = ETA) -> dict:
    """Build the subtree under node ``root`` elsewhere (a task on a cluster; see
    :func:`build`, ``map_subtrees``): node -> its parts, skeleton size, rows and skeleton
    points, as :func:`build` computes them for those nodes (the tree and its far sets made
    again from all the points; the last ones kept between calls)."""
    from ..kernels.rows3d import face_geometry

    key = (cage_points.tobytes(), cage_faces.tobytes(), points.tobytes(), leaf, float(eta))
    if not _WORKER_TREE or _WORKER_TREE[0][0] != key:
        cage = validate_cage(cage_points, cage_faces)
        tree = point_tree(points, leaf)
        _WORKER_TREE[:] = [(key, cage, face_geometry(cage), tree,
                            _Sets(tree, interactions(tree, cage.points, cage.faces, eta), cage))]
    _, cage, geometry, tree, sets = _WORKER_TREE[0]
    nv, nf = kind(kind_name).field_counts(3)
    run = _Levels(cage, geometry, np.ascontiguousarray(points, dtype=np.float64),
                  np.asarray(weights, dtype=np.float64), tolerance, truncation, None)
    run.set_tree(tree, sets, _State(tree, nv * cage.n_vertices + nf * cage.n_faces, dtype))
    members = _subtree(tree, root)
    for d in range(int(tree.depth.max(initial=0)), int(tree.depth[root]) - 1, -1):
        run.level(d, members=members)
    return run.state.export(np.flatnonzero(members))


_WORKER_TREE: list = []


def _subtree(tree, root: int) -> np.ndarray:
    """(n,) bool: the nodes under ``root`` (itself included)."""
    inside = np.zeros(tree.n_nodes, dtype=bool)
    inside[root] = True
    for d in range(int(tree.depth[root]) + 1, int(tree.depth.max(initial=0)) + 1):
        level = np.flatnonzero(tree.depth == d)
        inside[level] = inside[tree.parent[level]]
    return inside


class _Levels:
    """What building a level needs: the cage, its geometry, the points, the weights and cut
    of the skeletons, the kernel calls' buffer, and the tree, its sets and the parts."""

    def __init__(self, cage, geometry, points, weights, tolerance, truncation, counter):
        self.cage, self.geometry, self.points = cage, geometry, points
        self.weights, self.counter = weights, counter
        # a skeleton keeps the rows above this (see build's tolerance and truncation)
        self.cut = truncation * tolerance * float(np.ptp(cage.points, axis=0).max())
        self.buffer = [np.empty(0)]
        self.tree = self.sets = self.state = None

    def set_tree(self, tree, sets, state) -> None:
        self.tree, self.sets, self.state = tree, sets, state

    def level(self, d: int, *, members=None, judge=None) -> None:
        """Build the nodes at depth ``d`` (those of ``members`` (n,) bool, where given): the
        deepest level in bit-reversed order; ``judge`` told of each kernel call."""
        tree, sets, state = self.tree, self.sets, self.state
        level = np.flatnonzero(tree.depth == d)
        if d == int(tree.depth.max(initial=0)):
            level = level[_bit_reversed(len(level))]
        if members is not None:
            level = level[members[level]]
        if len(level) == 0:
            return
        is_leaf = tree.children[level, 0] < 0
        need = sets.shaping(level)
        need[is_leaf] |= sets.touching(level[is_leaf])
        row_sets = [tree.points_of(i) if lf else
                    np.concatenate([state.skeleton_points[c] for c in tree.children[i]])
                    for i, lf in zip(level, is_leaf, strict=True)]
        for nodes, rows, faces, values, share in _rows_in_calls(
                self.cage, self.geometry, self.points, level, row_sets, need, self.counter,
                self.buffer):
            check_terminated()                       # a signal stops the build between calls
            with one_blas_thread():                  # a node per thread, BLAS on one
                list(product_pool().map(
                    lambda a: state.node(*a, sets, self.weights, self.cut),
                    [(i, r, verts, fs, v) for i, r, (verts, fs), v
                     in zip(nodes, rows, faces, values, strict=True)]))
            if judge is not None:
                judge.called(share, len(nodes))


#: The share of the leaf level a build with a budget computes before it judges itself (two
#: calls at least). Its first two calls alone (7% of the level) predicted the armadillo's
#: build (60,002 points in 864 faces) at 13 to 21 s from run to run where it measured
#: 18-21 s; a tenth is more calls to average, for a few percent of the build.
JUDGE_SHARE = 0.1

#: The headroom a build with a budget keeps: it goes on only where its prediction times
#: this is within the budget (a run's level factor measured up to 20% above the fit).
HEADROOM = 1.2


class _Judge:
    """A build's time predicted from its leaf level's first calls, at least
    :data:`JUDGE_SHARE` of it (the first call also prepares the level's calls): the level so
    far, the rest at the later calls' rate, times the level factor, plus the set up."""

    def __init__(self, budget: float, started: float, setup: float, factor: float):
        self.budget, self.started, self.setup, self.factor = budget, started, setup, factor
        self.calls: list = []
        self.judged = False
        self.leaves = None                   # the leaf level's time, as predicted

    def called(self, share: float, nodes: int) -> None:
        """A call of ``share`` of the level's values (``nodes`` nodes) is done: raise
        :class:`OverBudget` where the prediction (times :data:`HEADROOM`) is over the
        budget; judged once."""
        import time

        if self.judged:
            return
        now = time.perf_counter()
        self.calls.append((now, share, nodes))
        done = sum(c[1] for c in self.calls)
        complete = done >= 1.0 - 1e-9
        if not complete and (done < JUDGE_SHARE or len(self.calls) < 2):
            return
        self.judged = True
        first_end, first_share, _ = self.calls[0]
        rest = 0.0 if complete else ((1.0 - done) * (now - first_end)
                                     / max(done - first_share, 1e-12))
        self.leaves = now - self.started - self.setup + rest
        predicted = self.setup + self.leaves * self.factor
        if predicted * HEADROOM > self.budget:
            raise OverBudget(predicted, self.budget, sum(c[2] for c in self.calls))


def _bit_reversed(n: int) -> np.ndarray:
    """The positions 0..n-1 in the order of their bit-reversed indices: every first part of
    the order is spread evenly over the positions (a level's nodes, left to right)."""
    i = np.arange(n, dtype=np.int64)
    bits = max(1, int(n - 1).bit_length())
    flipped = np.zeros(n, dtype=np.int64)
    for b in range(bits):
        flipped |= ((i >> b) & 1) << (bits - 1 - b)
    return np.argsort(flipped, kind="stable")


def _load_kernels(cage, geometry, points, buffer) -> None:
    """Run the build's kernels and factorizations once on one point and one face (numba
    loads them from its cache on a first call: not the build's time to extrapolate)."""
    need = np.zeros((1, cage.n_faces), dtype=bool)
    need[0, 0] = True
    for *_, values, _share in _rows_in_calls(cage, geometry, points[:1], np.zeros(1, np.int64),
                                             [np.zeros(1, np.int64)], need, None, buffer):
        from ..kernels.nested import gathered

        two = np.vstack([values[0], values[0] + 1.0])
        columns_interpolative(two, np.arange(two.shape[1]), np.ones(two.shape[1]), 0.0)
        for dtype in (np.float32, np.float64):
            gathered(two, np.arange(2), np.arange(two.shape[1]),
                     np.empty((2, two.shape[1]), dtype))


def _rows_in_calls(cage, geometry, points, level, row_sets, need, counter, buffer):
    """Yield (nodes, their rows, their (vertices, faces), their (r, 10 n_v + 7 n_f) values,
    the call's share of the level's values) a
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
                for j in sel], float(sizes[sel].sum()) / max(1.0, float(sizes.sum())))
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
        ``values`` (r, 10 n_v + 7 n_f) on the sub-cage of ``verts`` and ``faces``: each
        part gathered from ``values`` in one compiled pass, in its storage dtype."""
        from ..kernels.nested import gathered

        V = sets.cage.n_vertices
        column = np.concatenate([(10 * verts[:, None] + np.arange(10)).ravel(),
                                 (10 * V + 7 * faces[:, None] + np.arange(7)).ravel()])

        def per_column(vertex_flags, face_flags):
            return np.flatnonzero(np.concatenate([np.repeat(vertex_flags[verts], 10),
                                                  np.repeat(face_flags[faces], 7)]))

        p = self.parts
        if self.tree.children[i, 0] < 0:
            near = per_column(~sets.far_vertex[i], ~sets.far[i])
            p["near_columns"][i] = column[near]
            p["near"][i] = gathered(values, np.arange(len(rows)), near,
                                    np.empty((len(rows), len(near)), self.dtype))
        else:
            p["near_columns"][i], p["near"][i] = np.zeros(0, np.int64), np.zeros((0, 0))
        coupled = per_column(sets.new_vertices[i], sets.new_faces[i])
        far = per_column(sets.far_vertex[i], sets.far[i])
        if len(far):
            pivots, T = columns_interpolative(values, far, weights[column[far]], cut)
        else:                                            # nothing far yet: every row kept
            pivots, T = np.arange(len(rows)), np.zeros((0, len(rows)))
        k = T.shape[1]
        pivots = pivots.astype(np.int64)
        p["pivots"][i], p["interpolation"][i] = pivots, T
        p["coupled"][i] = column[coupled]
        p["couplings"][i] = gathered(values, pivots[:k], coupled,
                                     np.empty((k, len(coupled)), self.dtype))
        self.skeleton[i], self.rows[i] = k, len(rows)
        self.skeleton_points[i] = rows[pivots[:k]]

    def export(self, nodes: np.ndarray) -> dict:
        """node -> (its parts in :data:`.nested.PARTS` order, k, r, skeleton points)."""
        return {int(i): (tuple(self.parts[key][i] for key in PARTS), int(self.skeleton[i]),
                         int(self.rows[i]), self.skeleton_points[i]) for i in nodes}

    def adopt(self, exported: dict) -> None:
        """Take the nodes :meth:`export` gave (elsewhere) as if built here."""
        for i, (parts, k, r, skeleton_points) in exported.items():
            for key, part in zip(PARTS, parts, strict=True):
                self.parts[key][i] = np.array(part)         # own arrays, not a message's
            self.skeleton[i], self.rows[i] = k, r
            self.skeleton_points[i] = np.array(skeleton_points)

    def layout(self) -> NestedLayout:
        return assemble(self.tree, self.width, self.skeleton, self.rows, self.parts, self.dtype)
