"""The nested layout's cluster tree and interaction lists (usd_somigliana.compression.tree):
exact point-triangle distances against an independent formula, the tree's partition of the
points, and lists that store every (leaf point, cage element) pair exactly once, far only
where the admissibility holds for every point of the node."""

from __future__ import annotations

import numpy as np
import pytest
from cages import icosphere, inside_points_3d

from usd_somigliana.compression import tree as nt

#: Distances from the compiled Voronoi regions against the projection formula below: both
#: exact, they differ by float64 round-off on unit-size triangles.
DISTANCE_ATOL = 1e-12


def _projection_distances(p, tri):
    """(F,): distance from p (3,) to each triangle by projecting onto its plane (inside) or
    else the nearest of its three edges: another route than the kernel's regions."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = np.cross(b - a, c - a)
    nn = np.einsum("ij,ij->i", n, n)
    v = np.einsum("ij,ij->i", np.cross(p - a, c - a), n) / nn
    w = np.einsum("ij,ij->i", np.cross(b - a, p - a), n) / nn
    inside = (v >= 0) & (w >= 0) & (v + w <= 1)
    plane = np.abs(np.einsum("ij,ij->i", p - a, n)) / np.sqrt(nn)

    def segment(s, e):
        d = e - s
        t = np.clip(np.einsum("ij,ij->i", p - s, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
        return np.linalg.norm(p - (s + t[:, None] * d), axis=1)

    edges = np.minimum(np.minimum(segment(a, b), segment(b, c)), segment(c, a))
    return np.where(inside, plane, edges)


def test_triangle_distances_match_projection():
    rng = np.random.default_rng(3)
    tri = rng.standard_normal((40, 3, 3))
    # points anywhere, and points just off corners, edge midpoints and centroids
    points = np.vstack([rng.standard_normal((60, 3)) * 2,
                        tri[:, 0] + 1e-3 * rng.standard_normal((40, 3)),
                        tri[:, :2].mean(axis=1) + 1e-3 * rng.standard_normal((40, 3)),
                        tri.mean(axis=1) + 1e-3 * rng.standard_normal((40, 3))])
    got = nt.triangle_distances(points, tri)
    want = np.array([_projection_distances(p, tri) for p in points])
    np.testing.assert_allclose(got, want, rtol=0, atol=DISTANCE_ATOL)


@pytest.fixture(scope="module")
def scene():
    v, f = icosphere(2)
    x = inside_points_3d(v, f, 3000, np.random.default_rng(7))
    return v, f, x


def test_point_tree_partitions_the_points(scene):
    _, _, x = scene
    t = nt.point_tree(x, 40)
    assert np.array_equal(np.sort(t.order), np.arange(len(x)))
    assert np.all(np.diff(t.depth) >= 0)                     # breadth first
    for i in range(t.n_nodes):
        a, b = t.start[i], t.stop[i]
        p = x[t.order[a:b]]
        assert np.allclose(t.lo[i], p.min(axis=0)) and np.allclose(t.hi[i], p.max(axis=0))
        c0, c1 = t.children[i]
        if c0 < 0:
            assert 1 <= b - a <= 40
            continue
        assert b - a > 40
        assert (t.start[c0], t.stop[c0], t.start[c1], t.stop[c1]) == (a, t.stop[c0], t.stop[c0], b)
        assert abs((t.stop[c0] - t.start[c0]) - (t.stop[c1] - t.start[c1])) <= 1
        assert t.parent[c0] == t.parent[c1] == i and t.depth[c0] == t.depth[i] + 1
    assert t.parent[0] == -1 and t.stop[0] - t.start[0] == len(x)


def _paths(t):
    """Per leaf, its nodes from itself up to the root."""
    for leaf in t.leaves:
        path, node = [], leaf
        while node >= 0:
            path.append(node)
            node = t.parent[node]
        yield leaf, path


@pytest.mark.parametrize("eta", [0.5, 1.0, 2.0])
def test_interactions_store_every_pair_once(scene, eta):
    v, f, x = scene
    t = nt.point_tree(x, 32)
    lists = nt.interactions(t, v, f, eta)
    row = nt.Interactions.row
    assert sum(len(row(lists.far_faces, i)) for i in range(t.n_nodes)) > 0
    for leaf, path in _paths(t):
        faces = [row(lists.near_faces, leaf)] + [row(lists.far_faces, i) for i in path]
        vertices = [row(lists.near_vertices, leaf)] + [row(lists.far_vertices, i) for i in path]
        for parts, count in ((faces, len(f)), (vertices, len(v))):
            joined = np.concatenate(parts)
            assert len(joined) == count and np.array_equal(np.sort(joined), np.arange(count))


def test_far_elements_are_far_from_every_point(scene):
    """A face far at a node is farther than the node's box diagonal / eta from each of its
    points; a vertex far at a node has all its faces far there or above."""
    v, f, x = scene
    eta = nt.ETA
    t = nt.point_tree(x, 32)
    lists = nt.interactions(t, v, f, eta)
    row = nt.Interactions.row
    tri = v[f]
    checked = 0
    far_above = {0: np.zeros(len(f), dtype=bool)}
    for i in range(t.n_nodes):
        here = row(lists.far_faces, i)
        far = far_above[i].copy()
        far[here] = True
        for c in t.children[i]:
            if c >= 0:
                far_above[c] = far
        if len(here):
            d = nt.triangle_distances(x[t.points_of(i)], tri[here]).min(axis=0)
            assert np.all(d > t.diagonals[i] / eta)
            checked += len(here)
        for vertex in row(lists.far_vertices, i):
            assert far[np.any(f == vertex, axis=1)].all()
    assert checked > 0


def test_bad_parameters_are_named():
    with pytest.raises(ValueError, match="leaf"):
        nt.point_tree(np.zeros((4, 3)), 0)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        nt.point_tree(np.zeros((4, 2)), 2)
    v, f = icosphere(1)
    with pytest.raises(ValueError, match="eta"):
        nt.interactions(nt.point_tree(np.zeros((4, 3)), 2), v, f, 0.0)
