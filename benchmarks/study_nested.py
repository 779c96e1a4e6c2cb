"""How far nested point bases could compress a binding of a real mesh hugging its cage (a
study for issue 19; prints, never asserts).

The layout studied, one-sided: the points are cut into a binary kd tree (leaves of at most
``--leaf`` points); the cage is not. A cage face is *far* from a node when the distance from
the node's box centre to the triangle, less half the box diagonal, is more than the box
diagonal over ``--eta``; a vertex is far when all its faces are. Far sets shrink up the tree,
so each face and vertex is far first at one node on a path from a leaf to the root: that
node's *interaction list*. Then:

- a leaf stores its near columns dense (the near faces' and near vertices' fields);
- every node keeps a skeleton: a few of its rows (its points at a leaf, its children's
  skeletons above) from which an interpolative decomposition gives all of them on every far
  column, ``T[rows, far] ~ P T[skeleton, far]`` (P holds an identity on the skeleton's own
  rows). P comes from a pivoted QR of the far columns' values at the rows, each column
  weighted by the largest probe coefficient it meets (what a unit error in it moves a
  point), cut where the QR's diagonal falls below ``--truncation x tolerance x`` the cage's
  largest extent;
- every node stores its skeleton rows on its interaction list (the couplings).

A frame's product goes down the tree: a node's skeleton values are its couplings times the
frame's coefficients plus its parent's values interpolated to it; a leaf adds its near part.
The far columns that shape a node's skeleton are its interaction list, the lists of its
parent and grandparent (the far faces nearest it, least smooth over it) and one far face per
kd cell of 32 face centroids (at least 16 cells); ``--all-far`` takes every far face
instead, a check of that choice. Every term comes from the kernels' per-face terms
(``face_terms``); the study counts the (point, face) pairs it computes against a dense
bind's N x F.

For each asset it prints the stored numbers per point by part (near, interpolation,
couplings) and the ratio to dense; what the couplings would take each stored as its own
truncated SVD (an estimate of what compressing them on the cage's side could give, without
nested face bases); the pairs computed; and the largest deformed-point error over the
compression check's probe motions (every variant) on ``--sample`` points against their
exact rows, over the cage's largest extent. The build here is plain Python over the tree's
nodes: its time is not the method's.
Run: python benchmarks/study_nested.py [--assets beast] [--mesh-subdivide 1]
     [--cage-subdivide 1] [--leaf 32] [--eta 1] [--truncation 0.01] [--all-far]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from scene import HUGGING, hugging_asset

from usd_somigliana.compression.leaves import column_groups, kd_leaves
from usd_somigliana.compression.probes import probe_coefficients
from usd_somigliana.compression.tree import (
    Interactions,
    interactions,
    point_tree,
    triangle_distances,
)
from usd_somigliana.geometry.cage import validate_cage
from usd_somigliana.kernels import rows3d
from usd_somigliana.kinds import kind

#: Face centroids per kd cell, each giving a node one far face to shape its skeleton.
CELL_FACES = 32

#: Cells at least (smaller cells in small cages): measured on the beast in its own 104-face
#: cage, four cells of 32 faces left errors of 6.3e-5 of the extent where every far face
#: shaping the skeletons left 6.7e-7.
MIN_CELLS = 16

#: Ancestors whose interaction lists shape a node's skeleton besides its own.
ANCESTORS = 2


class Study:
    """The nested layout of one binding, built node by node (see the module docstring)."""

    def __init__(self, entry, cage, x, tolerance, leaf, eta, truncation, all_far):
        self.entry, self.cage, self.x = entry, cage, x
        self.geometry = rows3d.face_geometry(cage)
        self.nv, self.nf = entry.field_counts(3)
        V, F = cage.n_vertices, cage.n_faces
        self.V, self.F, self.width = V, F, self.nv * V + self.nf * F
        self.triangles = cage.points[cage.faces]
        self.centroids = self.triangles.mean(axis=1)
        self.incident = np.zeros((V, F), dtype=bool)
        self.incident[cage.faces.ravel(), np.repeat(np.arange(F), 3)] = True
        groups = column_groups(cage, self.nv, self.nf)
        self.probes = np.zeros((self.width, 0))
        for cols, p in zip(groups, probe_coefficients(entry.name, cage, groups), strict=True):
            if self.probes.shape[1] == 0:
                self.probes = np.zeros((self.width, p.shape[1]))
            self.probes[cols] = p
        self.weight = np.abs(self.probes).max(axis=1)
        self.extent = float(np.ptp(cage.points, axis=0).max())
        self.cut = truncation * tolerance * self.extent
        self.leaf, self.eta, self.all_far = leaf, eta, all_far
        size = max(1, min(CELL_FACES, F // MIN_CELLS))
        self.cells = [np.sort(c) for c in kd_leaves(self.centroids, size)]
        self.pairs = 0
        self.build()

    # -- columns ---------------------------------------------------------------------------
    def vertex_columns(self, vertices):
        return (self.nv * vertices[:, None] + np.arange(self.nv)).ravel()

    def face_columns(self, faces):
        return (self.nv * self.V + self.nf * faces[:, None] + np.arange(self.nf)).ravel()

    def term_columns(self, faces):
        """The binding column each of the kernel's per-face terms of ``faces`` adds to."""
        corner = (self.nv * self.cage.faces[faces][..., None] + np.arange(self.nv)).ravel()
        return np.concatenate([corner, self.face_columns(faces)])

    def terms(self, rows, faces):
        self.pairs += len(rows) * len(faces)
        return self.entry.face_terms(self.cage, self.geometry, self.x[rows], faces)

    def assemble(self, T, faces, columns):
        """T's terms of ``faces`` summed into the sorted binding ``columns`` (others dropped)."""
        from scipy.sparse import csr_matrix

        if len(columns) == 0:
            return np.zeros((T.shape[0], 0))
        tc = self.term_columns(faces)
        at = np.minimum(np.searchsorted(columns, tc), len(columns) - 1)
        keep = np.flatnonzero(columns[at] == tc)
        S = csr_matrix((np.ones(len(keep)), (keep, at[keep])), shape=(len(tc), len(columns)))
        return np.asarray((S.T @ T.T).T)

    # -- the tree --------------------------------------------------------------------------
    def build(self):
        """Every node's skeleton, interpolation and couplings, children before parents."""
        t = self.tree = point_tree(self.x, self.leaf)
        lists = self.lists = interactions(t, self.cage.points, self.cage.faces, self.eta)
        row = Interactions.row
        far = np.zeros((t.n_nodes, self.F), dtype=bool)
        far_vertex = np.zeros((t.n_nodes, self.V), dtype=bool)
        for i in range(t.n_nodes):                   # far sets, from the root down
            if t.parent[i] >= 0:
                far[i], far_vertex[i] = far[t.parent[i]], far_vertex[t.parent[i]]
            far[i, row(lists.far_faces, i)] = True
            far_vertex[i, row(lists.far_vertices, i)] = True
        self.nodes = [None] * t.n_nodes
        for i in range(t.n_nodes - 1, -1, -1):       # breadth first reversed: kids first
            self.nodes[i] = self.node(i, far, far_vertex)

    def node(self, i, far_all, far_vertex_all):
        t, lists, row = self.tree, self.lists, Interactions.row
        parent = t.parent[i]
        far, far_vertex = far_all[i], far_vertex_all[i]
        far_parent = far_all[parent] if parent >= 0 else np.zeros(self.F, dtype=bool)
        new_faces, new_vertices = row(lists.far_faces, i), row(lists.far_vertices, i)
        ancestors, a = [], parent
        while a >= 0 and len(ancestors) < ANCESTORS:
            ancestors.append(row(lists.far_faces, a))
            a = t.parent[a]
        node = {}
        if t.children[i, 0] < 0:
            rows = node["index"] = t.points_of(i)
            near_faces, near_vertices = row(lists.near_faces, i), row(lists.near_vertices, i)
            touching = np.flatnonzero(~far | self.incident[near_vertices].any(axis=0))
            node["near_columns"] = np.sort(np.concatenate(
                [self.vertex_columns(near_vertices), self.face_columns(near_faces)]))
            node["near"] = self.assemble(self.terms(rows, touching), touching,
                                         node["near_columns"])
        else:
            node["kids"] = [int(k) for k in t.children[i]]
            rows = np.concatenate([self.nodes[k]["skeleton"] for k in node["kids"]])
        # the couplings' faces: the new far faces and every face of a new far vertex
        coupled = np.union1d(new_faces, np.flatnonzero(self.incident[new_vertices].any(axis=0)))
        shaping = coupled
        for faces in ancestors:
            shaping = np.union1d(shaping, faces)
        if self.all_far:
            shaping = np.union1d(shaping, np.flatnonzero(far_parent))
        elif far_parent.any():
            distance = triangle_distances(t.centres[i][None], self.triangles)[0]
            nearest = [c[far_parent[c]][np.argmin(distance[c[far_parent[c]]])]
                       for c in self.cells if far_parent[c].any()]
            shaping = np.union1d(shaping, np.asarray(nearest, dtype=np.int64))
        node["il_columns"] = np.sort(np.concatenate(
            [self.vertex_columns(new_vertices), self.face_columns(new_faces)]))
        if len(shaping) == 0:                   # nothing far yet: every row is a skeleton row
            node.update(skeleton=rows, P=None, G=np.zeros((len(rows), 0)))
        else:
            T = self.terms(rows, shaping)
            tc = self.term_columns(shaping)
            vertex = np.where(tc < self.nv * self.V, tc // self.nv, 0)
            far_term = (tc >= self.nv * self.V) | far_vertex[vertex]
            A = T[:, far_term] * self.weight[tc[far_term]]
            skeleton, P = self.interpolative(A)
            node.update(skeleton=rows[skeleton], P=P,
                        G=self.assemble(T[skeleton], shaping, node["il_columns"]))
        return node

    def interpolative(self, A):
        """(skeleton rows, P) with A ~ P @ A[skeleton] (P (r, k), identity on the skeleton):
        the pivoted QR of A^T, cut where its diagonal falls below the cut. (A random
        sketch of A's columns first, only as wide as A has rows, picked skeletons whose
        other rows missed far columns by 100x the cut.)"""
        import scipy.linalg as sl

        r = A.shape[0]
        # A^T = Q R0 first (blocked, fast), then the pivoted QR of the small R0: the same
        # column geometry, so the same pivots (geqp3 on the tall A^T was most of the time)
        R0 = sl.qr(A.T, mode="r")[0][:r] if A.shape[1] > r else A.T
        _, R, pivots = sl.qr(R0, mode="economic", pivoting=True)
        k = max(1, int(np.sum(np.abs(np.diag(R)) > self.cut)))
        P = np.zeros((r, k))
        P[pivots[:k], np.arange(k)] = 1.0
        if k < r:
            P[pivots[k:]] = sl.solve_triangular(R[:k, :k], R[:k, k:]).T
        return pivots[:k], P

    # -- measures --------------------------------------------------------------------------
    def stored(self) -> dict:
        parts = {"near": 0, "interpolation": 0, "couplings": 0}
        for node in self.nodes:
            if "near" in node:
                parts["near"] += node["near"].size
            if node["P"] is not None:
                parts["interpolation"] += (node["P"].shape[0] - node["P"].shape[1]) * \
                    node["P"].shape[1]
            parts["couplings"] += node["G"].size
        return parts

    def coupling_ranks(self) -> int:
        """Numbers the couplings would take each stored as its truncated SVD (weighted as
        the skeletons are, cut at the same threshold) where that is smaller: what a face
        side's compression of them could reach at most without nested face bases."""
        total = 0
        for node in self.nodes:
            G = node["G"]
            if G.size == 0:
                continue
            s = np.linalg.svd(G * self.weight[node["il_columns"]], compute_uv=False)
            r = int(np.sum(s > self.cut))
            total += min(G.size, r * sum(G.shape))
        return total

    def product(self, c: np.ndarray) -> np.ndarray:
        """(N, k): the stored binding times c (B, k)."""
        out = np.zeros((len(self.x), c.shape[1]))
        stack = [(0, None)]
        while stack:
            i, parent = stack.pop()
            node = self.nodes[i]
            values = node["G"] @ c[node["il_columns"]]
            if parent is not None:
                values = values + parent
            if node["P"] is not None:
                values = node["P"] @ values
            if "kids" in node:
                first = len(self.nodes[node["kids"][0]]["skeleton"])
                stack += [(node["kids"][0], values[:first]), (node["kids"][1], values[first:])]
            else:
                out[node["index"]] = values + node["near"] @ c[node["near_columns"]]
        return out


def study(args, name):
    cv, cf, x, _ = hugging_asset(name, args.mesh_subdivide, args.cage_subdivide)
    cage = validate_cage(cv, cf)
    entry = kind("somigliana")
    N, F = len(x), cage.n_faces
    start = time.perf_counter()
    s = Study(entry, cage, x, args.tolerance, args.leaf, args.eta, args.truncation,
              args.all_far)
    seconds = time.perf_counter() - start
    parts = s.stored()
    dense = N * s.width
    sample = np.sort(np.random.default_rng(1).choice(N, min(N, args.sample), replace=False))
    exact = np.empty((len(sample), s.width))
    entry.rows(cage, s.geometry, x[sample], exact)
    error = np.abs(s.product(s.probes)[sample] - exact @ s.probes).max() / s.extent
    print(f"{name} (mesh x{4 ** args.mesh_subdivide}, cage x{4 ** args.cage_subdivide}): "
          f"N={N}, V={cage.n_vertices}, F={F}; leaf {args.leaf}, eta {args.eta:g}, truncation "
          f"{args.truncation:g}{', all far faces shape' if args.all_far else ''}; "
          f"{len(s.nodes)} nodes, {seconds:.0f} s in Python")
    shares = ", ".join(f"{k} {v / N:.0f}" for k, v in parts.items())
    print(f"  stored numbers per point: {shares} (dense {s.width}): "
          f"{dense / sum(parts.values()):.2f}x smaller")
    low = s.coupling_ranks()
    print(f"  the couplings each as its truncated SVD: {low / N:.0f} per point, "
          f"{dense / (sum(parts.values()) - parts['couplings'] + low):.2f}x smaller in all")
    print(f"  (point, face) pairs computed: {s.pairs / N:.0f} per point, "
          f"{s.pairs / (N * F):.2f} x a dense bind's")
    print(f"  largest probe error on {len(sample)} points: {error:.2e} of the cage's extent "
          f"(tolerance {args.tolerance:g}; the compression's check allows half)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default="beast")
    ap.add_argument("--mesh-subdivide", type=int, default=1)
    ap.add_argument("--cage-subdivide", type=int, default=1)
    ap.add_argument("--leaf", type=int, default=32)
    ap.add_argument("--eta", type=float, default=1.0)
    ap.add_argument("--truncation", type=float, default=0.01)
    ap.add_argument("--tolerance", type=float, default=1e-5)
    ap.add_argument("--sample", type=int, default=2000)
    ap.add_argument("--all-far", action="store_true")
    args = ap.parse_args(argv)
    if not HUGGING.is_dir():
        print(f"skipped: {HUGGING} is absent")
        return 0
    for name in args.assets.split(","):
        study(args, name)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
