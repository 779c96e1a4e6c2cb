"""Mesh geometry in numpy: incidences, area vectors, vertex and face-varying normals.

One implementation of each per-mesh quantity that the package needs in more than one place:
the cage's rest-area-weighted vertex-face incidence (vertex rotations, vertex normals of the
bulge), the normals of deformed polygon meshes that the USD evaluator writes, and the demo
mesh's normals. Everything works on batches of frames where it makes sense and imports
nothing of USD.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "PolygonTopology",
    "apply_per_face",
    "corner_groups",
    "cross",
    "dot",
    "face_area_vectors",
    "face_varying_normals",
    "fan_triangles",
    "normal_angles_2d",
    "normal_solid_angles",
    "polygon_shape_problems",
    "polygon_topology",
    "stretch_measures",
    "unit",
    "vertex_face_average",
    "vertex_face_matrix",
    "vertex_normals",
]


# --- row-wise vectors --------------------------------------------------------------------

def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot products along the last axis."""
    return np.einsum("...i,...i->...", a, b)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross products of (..., 3) vectors (broadcast), as ``np.cross`` computes them, without
    its axis handling, which costs more than the products on the per-frame cage arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def unit(x: np.ndarray) -> np.ndarray:
    """Normalise along the last axis; zero vectors stay zero."""
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    return x / np.where(norm > 0.0, norm, 1.0)


def triangle_normals(e1: np.ndarray, e2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit normals, twice the areas) of triangles with edge vectors ``e1`` and ``e2``
    (..., 3) from their first corner: ``unit(e1 x e2)`` (zero for a collapsed triangle) and
    ``|e1 x e2|``."""
    c = cross(e1, e2)
    return unit(c), np.linalg.norm(c, axis=-1)


def perpendicular(e: np.ndarray) -> np.ndarray:
    """2D vectors (..., 2) turned a quarter turn clockwise: ``(e_y, -e_x)``, the outward
    normal (of length ``|e|``) of an edge of a counter-clockwise polygon."""
    return np.stack([e[..., 1], -e[..., 0]], axis=-1)


# --- vertex-face incidence ---------------------------------------------------------------

def vertex_face_matrix(faces: np.ndarray, weights: np.ndarray, n_vertices: int):
    """Sparse (V, F) incidence with entry ``weights[f]`` where face f uses vertex i.

    Parameters
    ----------
    faces : (F, k) int array
        Triangles (k = 3) or polygon edges (k = 2).
    weights : (F,) float array
        For example the rest areas (or edge lengths).
    n_vertices : int
    """
    from scipy.sparse import csr_matrix  # scipy on first use: importing the package stays light

    F, k = faces.shape
    return csr_matrix((np.repeat(weights, k), (faces.ravel(), np.repeat(np.arange(F), k))),
                      shape=(n_vertices, F))


def vertex_face_average(faces: np.ndarray, weights: np.ndarray, n_vertices: int):
    """Row-normalised :func:`vertex_face_matrix`: the weighted average over the faces around
    each vertex."""
    from scipy.sparse import diags

    inc = vertex_face_matrix(faces, weights, n_vertices)
    return diags(1.0 / np.asarray(inc.sum(axis=1)).ravel()) @ inc


def apply_per_face(W, a: np.ndarray) -> np.ndarray:
    """A sparse (V, F) matrix applied to per-face vectors of a batch: (f, F, k) -> (f, V, k)."""
    f, F, k = a.shape
    flat = np.ascontiguousarray(a.transpose(1, 0, 2)).reshape(F, f * k)
    return np.asarray(W @ flat).reshape(W.shape[0], f, k).transpose(1, 0, 2)


def normal_solid_angles(faces: np.ndarray, inc, X: np.ndarray) -> np.ndarray:
    """Solid angle of the spherical triangle of each face's three unit vertex normals.

    Parameters
    ----------
    faces : (F, 3) int array
    inc : sparse (V, F)
        Weights of the face cross products in the vertex normals (the rest areas).
    X : (f, V, 3) float array
        Cage points per frame.

    Returns
    -------
    (f, F) float64 array
        ``2 atan2(|det|, denominator)`` (Van Oosterom and Strackee) of the unit vertex
        normals, the normals being the ``inc``-weighted sums of the current face cross
        products. |det| counts a saddle or concave patch like a convex one.
    """
    cr = cross(X[:, faces[:, 1]] - X[:, faces[:, 0]], X[:, faces[:, 2]] - X[:, faces[:, 1]])
    nv = unit(apply_per_face(inc, cr))
    a, b, c = nv[:, faces[:, 0]], nv[:, faces[:, 1]], nv[:, faces[:, 2]]
    det = np.abs(dot(a, cross(b, c)))
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    den = la * lb * lc + dot(a, b) * lc + dot(a, c) * lb + dot(b, c) * la
    return 2.0 * np.arctan2(det, den)


def normal_angles_2d(faces: np.ndarray, inc, X: np.ndarray) -> np.ndarray:
    """Signed angle between the two endpoint normals of each polygon edge, (f, F).

    The vertex normals are the ``inc``-weighted sums of the outward edge normals (of length
    |e|) around each vertex, for polygon points ``X`` (f, V, 2).
    """
    e = X[:, faces[:, 1]] - X[:, faces[:, 0]]
    perp = perpendicular(e)                               # outward, length |e|
    nv = unit(apply_per_face(inc, perp))
    a, b = nv[:, faces[:, 0]], nv[:, faces[:, 1]]
    return np.arctan2(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0], dot(a, b))


# --- polygon meshes ----------------------------------------------------------------------

@dataclass
class PolygonTopology:
    """Face-vertex topology of a polygon mesh as corner arrays (C corners, F faces, n points).

    Attributes
    ----------
    indices : (C,) int array
        The point of each corner (faceVertexIndices).
    face : (C,) int array
        The face of each corner; the corners of a face are a run.
    starts : (F,) int array
        The first corner of each face.
    following : (C,) int array
        The point of the following corner of the same face.
    n_faces, n_points : int
    holes : (F,) bool array
        Faces that do not count (USD's holeIndices).
    left_handed : bool
        Faces run clockwise seen from outside.
    point_faces : sparse (n, F)
        How often face f uses point i.
    """

    indices: np.ndarray
    face: np.ndarray
    starts: np.ndarray
    following: np.ndarray
    n_faces: int
    n_points: int
    holes: np.ndarray
    left_handed: bool
    point_faces: object = field(init=False)

    def __post_init__(self):
        from scipy.sparse import csr_matrix

        self.point_faces = csr_matrix(
            (np.ones(self.indices.size), (self.indices, self.face)),
            shape=(self.n_points, self.n_faces))


def polygon_topology(counts, indices, n_points: int, *, holes=(),
                     left_handed: bool = False) -> PolygonTopology:
    """The corner arrays of a polygon mesh given as face vertex counts and indices.

    Parameters
    ----------
    counts : (F,) int array
        Vertices per face (faceVertexCounts), each >= 3.
    indices : (sum(counts),) int array
        The faces' points in order (faceVertexIndices), in ``[0, n_points)``.
    n_points : int
    holes : iterable of int, optional
        Faces to leave out of normals; indices out of range are ignored.
    left_handed : bool, optional

    Raises
    ------
    ValueError
        If there are no faces, a face has fewer than 3 vertices, the indices do not match
        the counts, or an index is out of range; the message says which, in words that
        follow "because" ("it has no faces").
    """
    counts = np.asarray(counts, dtype=np.int64).ravel()
    indices = np.asarray(indices, dtype=np.int64).ravel()
    if counts.size == 0:
        raise ValueError("it has no faces")
    if counts.min() < 3:
        raise ValueError("a face has fewer than 3 vertices")
    if int(counts.sum()) != indices.size:
        raise ValueError(f"its {indices.size} faceVertexIndices do not match the "
                         f"{int(counts.sum())} of faceVertexCounts")
    if indices.min() < 0 or indices.max() >= n_points:
        raise ValueError(f"faceVertexIndices index point {int(indices.max())} of {n_points}")
    n_faces = counts.size
    face = np.repeat(np.arange(n_faces), counts)
    starts = np.cumsum(counts) - counts
    nxt = np.arange(indices.size) + 1
    nxt[starts + counts - 1] = starts
    hole = np.zeros(n_faces, dtype=bool)
    hole_indices = np.asarray(list(holes), dtype=np.int64)
    hole[hole_indices[(hole_indices >= 0) & (hole_indices < n_faces)]] = True
    return PolygonTopology(indices, face, starts, indices[nxt], n_faces, int(n_points), hole,
                           bool(left_handed))


def face_area_vectors(points: np.ndarray, topo: PolygonTopology) -> np.ndarray:
    """(F, 3) area vectors (area times unit normal, Newell's formula) of a mesh's faces.

    ``0.5 sum_j p_j x p_(j+1)`` over each face's corners, with the points taken relative to
    their mean (exact for planar polygons, the best planar fit otherwise); negated for a
    left-handed mesh; zero for hole faces.
    """
    p = points - points.mean(axis=0)
    a, b = np.take(p, topo.indices, axis=0), np.take(p, topo.following, axis=0)
    cross = np.empty_like(a)
    cross[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    cross[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    cross[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    area = np.add.reduceat(cross, topo.starts, axis=0)
    area *= -0.5 if topo.left_handed else 0.5
    area[topo.holes] = 0.0
    return area


def vertex_normals(points: np.ndarray, topo: PolygonTopology) -> np.ndarray:
    """(n, 3) area-weighted unit vertex normals (zero for points no face uses)."""
    return unit(np.asarray(topo.point_faces @ face_area_vectors(points, topo)))


def corner_groups(topo: PolygonTopology, corner_normals: np.ndarray, smooth_cos: float):
    """Sparse (C, C) matrix joining the corners that share a point and a smooth normal.

    Corners c and c' are joined when they use the same point and their (input) normals make
    an angle whose cosine is at least ``smooth_cos``; every corner is joined to itself. Hard
    edges (corners of one point with different normals) stay split.
    """
    from scipy.sparse import csr_matrix

    C = topo.indices.size
    u = unit(np.asarray(corner_normals, dtype=np.float64).reshape(C, 3))
    incidence = csr_matrix((np.ones(C), (np.arange(C), topo.indices)), shape=(C, topo.n_points))
    pairs = (incidence @ incidence.T).tocoo()
    r, c = pairs.row, pairs.col
    keep = (r == c) | (np.einsum("ij,ij->i", u[r], u[c]) >= smooth_cos)
    return csr_matrix((np.ones(int(keep.sum())), (r[keep], c[keep])), shape=(C, C))


def face_varying_normals(points: np.ndarray, topo: PolygonTopology, groups) -> np.ndarray:
    """(C, 3) unit normals per corner: the area-weighted face normals of its group."""
    per_corner = face_area_vectors(points, topo)[topo.face]
    return unit(np.asarray(groups @ per_corner))


def stretch_measures(rest: np.ndarray, deformed: np.ndarray,
                     topo: PolygonTopology) -> tuple[np.ndarray, np.ndarray]:
    """Per point, how much a deformation stretches the surface around it.

    Parameters
    ----------
    rest, deformed : (n, 3) float arrays
        The mesh's points before and after.
    topo : PolygonTopology

    Returns
    -------
    area : (n,) float64 array
        Deformed over rest one-ring area (the areas of the faces around the point); 1 for
        points no face of nonzero rest area uses.
    principal : (n,) float64 array
        The largest principal stretch (largest singular value of the 2D deformation
        gradient) over the faces around the point, each face measured on the triangle of its
        first three corners; 1 where no face of nonzero rest area uses the point.
    """
    a_rest = np.linalg.norm(face_area_vectors(rest, topo), axis=1)
    a_def = np.linalg.norm(face_area_vectors(deformed, topo), axis=1)
    ring_rest = np.asarray(topo.point_faces @ a_rest)
    ring_def = np.asarray(topo.point_faces @ a_def)
    used = ring_rest > 0.0
    area = np.ones(topo.n_points)
    area[used] = ring_def[used] / ring_rest[used]
    # The first triangle of every face: rest edges in the rest triangle's own 2D frame.
    i0, i1, i2 = (topo.indices[topo.starts + j] for j in range(3))
    e1, e2 = rest[i1] - rest[i0], rest[i2] - rest[i0]
    d1, d2 = deformed[i1] - deformed[i0], deformed[i2] - deformed[i0]
    len1 = np.linalg.norm(e1, axis=1)
    u = unit(e1)
    x2 = dot(e2, u)
    y2 = np.linalg.norm(e2 - x2[:, None] * u, axis=1)
    good = (len1 > 0.0) & (y2 > 0.0) & ~topo.holes
    safe1, safe2 = np.where(good, len1, 1.0), np.where(good, y2, 1.0)
    # G = [d1 d2] E^-1 with E = [[len1, x2], [0, y2]]: its columns g1, g2.
    g1 = d1 / safe1[:, None]
    g2 = (d2 - x2[:, None] * g1) / safe2[:, None]
    c11, c22, c12 = dot(g1, g1), dot(g2, g2), dot(g1, g2)
    half = 0.5 * (c11 + c22)
    largest = np.sqrt(half + np.sqrt(np.maximum(half * half - (c11 * c22 - c12 * c12), 0.0)))
    largest = np.where(good, largest, 0.0)
    principal = np.zeros(topo.n_points)
    np.maximum.at(principal, topo.indices, largest[topo.face])
    principal[principal == 0.0] = 1.0
    return area, principal


# --- triangulating polygons --------------------------------------------------------------

def fan_triangles(counts, indices) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate polygons by fans from their first vertex (a rule of the topology alone, so
    an animated polygon mesh is triangulated the same way at every frame).

    Parameters
    ----------
    counts : (F,) int array
        Vertices per face, each >= 3 (checked by the caller).
    indices : (sum(counts),) int array

    Returns
    -------
    triangles : (T, 3) int64 array
        Face k with n vertices (v0 .. v_{n-1}) gives (v0, v_j, v_{j+1}) for j = 1 .. n - 2, in
        face order; triangles keep the faces' winding.
    source : (T,) int64 array
        The face of each triangle.
    """
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    starts = np.cumsum(counts) - counts
    n_tri = counts - 2
    source = np.repeat(np.arange(counts.size), n_tri)
    j = np.arange(n_tri.sum()) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri) + 1
    first = starts[source]
    triangles = np.stack([indices[first], indices[first + j], indices[first + j + 1]], axis=1)
    return triangles, source


def polygon_shape_problems(counts, indices, points: np.ndarray, nonplanar: float):
    """The faces of 4 or more vertices that cannot be fan-triangulated, and the non-planar ones.

    Parameters
    ----------
    counts, indices
        As :func:`fan_triangles`.
    points : (V, 3) float array
    nonplanar : float
        A face whose vertices stray from its best-fit plane (Newell normal through the
        centroid) by more than this times its diameter is non-planar.

    Returns
    -------
    refused : list of (face, why)
        Faces that repeat a vertex (self-touching) or are not strictly convex in their plane
        (a fan of a concave polygon folds over itself).
    nonplanar_faces : list of (face, relative deviation)
    """
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    starts = np.cumsum(counts) - counts
    refused, bent = [], []
    for k in np.flatnonzero(counts > 3):
        ids = indices[starts[k]:starts[k] + counts[k]]
        if np.unique(ids).size != ids.size:
            refused.append((int(k), "it repeats a vertex (a self-touching polygon)"))
            continue
        p = points[ids]
        nxt, prv = np.roll(p, -1, axis=0), np.roll(p, 1, axis=0)
        normal = np.cross(p, nxt).sum(axis=0)
        norm = np.linalg.norm(normal)
        diameter = float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))
        if norm <= 0.0 or diameter <= 0.0:
            refused.append((int(k), "it has no area"))
            continue
        normal /= norm
        turns = np.cross(p - prv, nxt - p) @ normal
        if np.any(turns <= 1e-12 * diameter * diameter):
            corner = int(ids[int(np.argmin(turns))])
            why = f"it is not convex (at vertex {corner}): a fan of it would fold over itself"
            refused.append((int(k), why))
            continue
        deviation = float(np.abs((p - p.mean(axis=0)) @ normal).max()) / diameter
        if deviation > nonplanar:
            bent.append((int(k), deviation))
    return refused, bent
