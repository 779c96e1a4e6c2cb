"""Cage validation and topology: closed triangle cages in 3D, closed polygons in 2D.

This module owns what the coordinates need to know about a cage before any integral is
computed: that it is well formed (shapes, index range, no degenerate faces), that it is a
closed, consistently oriented 2-manifold whose orientation is outward, and the derived
topology (unique edges, the edges of every face, normals, areas, volume, size).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from . import mesh
from . import tolerances as tol

__all__ = ["Cage", "Polygon", "thin_faces", "validate_cage", "validate_polygon"]


@dataclass(frozen=True, repr=False, eq=False)
class Cage:
    """A validated, closed, outward-oriented triangle cage.

    Attributes
    ----------
    points : (V, 3) float64 array
        Vertex positions.
    faces : (F, 3) int64 array
        Vertex indices of each triangle, counter-clockwise seen from outside.
    edges : (E, 2) int64 array
        Unique undirected edges, each stored with its smaller index first; E = 3F/2.
    face_edges : (F, 3) int64 array
        ``face_edges[f, j]`` is the edge from ``faces[f, j]`` to ``faces[f, (j + 1) % 3]``.
    face_edge_sign : (F, 3) float64 array
        +1 where that face edge runs in the stored direction of its edge, -1 otherwise.
    normals : (F, 3) float64 array
        Outward unit face normals.
    areas : (F,) float64 array
        Face areas.
    volume : float
        Enclosed volume (positive).
    size : float
        Bounding-box diagonal, the length scale used by relative tolerances.
    """

    points: np.ndarray
    faces: np.ndarray
    edges: np.ndarray
    face_edges: np.ndarray
    face_edge_sign: np.ndarray
    normals: np.ndarray
    areas: np.ndarray
    volume: float
    size: float

    @property
    def n_vertices(self) -> int:
        return self.points.shape[0]

    @property
    def n_faces(self) -> int:
        return self.faces.shape[0]

    # Rest-shape quantities of the deformation, computed on first use and kept.

    @cached_property
    def vertex_face_measures(self):
        """Sparse (V, F): the rest area of face f where it uses vertex i (vertex normals)."""
        return mesh.vertex_face_matrix(self.faces, self.areas, self.n_vertices)

    @cached_property
    def vertex_face_average(self):
        """Sparse (V, F): the rest-area-weighted average over the faces around each vertex
        (vertex rotations)."""
        return mesh.vertex_face_average(self.faces, self.areas, self.n_vertices)

    @cached_property
    def rest_normal_angles(self) -> np.ndarray:
        """(F,) solid angles of the faces' vertex-normal triangles at rest (the bulge's
        reference, :func:`usd_somigliana.mesh.normal_solid_angles`)."""
        return mesh.normal_solid_angles(self.faces, self.vertex_face_measures,
                                        self.points[None])[0]

    @cached_property
    def rest_frame_inverse(self) -> np.ndarray:
        """(F, 3, 3) inverses of the rest face frames [E1, E2, n0] (edge vectors from the
        first vertex, unit normal as columns): the polar face rotations' reference."""
        p, f = self.points, self.faces
        return np.linalg.inv(np.stack([p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]],
                                       self.normals], axis=-1))

    def __repr__(self) -> str:
        return (f"Cage(V={self.n_vertices}, F={self.n_faces}, volume={self.volume:.6g}, "
                f"size={self.size:.6g})")


@dataclass(frozen=True, repr=False, eq=False)
class Polygon:
    """A validated, closed, counter-clockwise polygon cage in the plane.

    Attributes
    ----------
    points : (V, 2) float64 array
        Vertex positions, counter-clockwise; edge ``k`` runs from vertex ``k`` to ``k + 1``.
    faces : (V, 2) int64 array
        The edges as vertex index pairs ``(k, (k + 1) % V)``; the 2D "faces".
    normals : (V, 2) float64 array
        Outward unit edge normals.
    lengths : (V,) float64 array
        Edge lengths.
    area : float
        Enclosed area (positive).
    size : float
        Bounding-box diagonal.
    """

    points: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    lengths: np.ndarray
    area: float
    size: float

    @property
    def n_vertices(self) -> int:
        return self.points.shape[0]

    @property
    def n_faces(self) -> int:
        return self.faces.shape[0]

    # Rest-shape quantities of the deformation, computed on first use and kept.

    @cached_property
    def vertex_face_measures(self):
        """Sparse (V, V): the rest length of edge k where it uses vertex i (vertex normals)."""
        return mesh.vertex_face_matrix(self.faces, self.lengths, self.n_vertices)

    @cached_property
    def vertex_face_average(self):
        """Sparse (V, V): the length-weighted average over the two edges at each vertex."""
        return mesh.vertex_face_average(self.faces, self.lengths, self.n_vertices)

    @cached_property
    def rest_normal_angles(self) -> np.ndarray:
        """(V,) signed angles between each edge's endpoint normals at rest (the bulge's
        reference, :func:`usd_somigliana.mesh.normal_angles_2d`)."""
        return mesh.normal_angles_2d(self.faces, self.vertex_face_measures,
                                     self.points[None])[0]

    def __repr__(self) -> str:
        return (f"Polygon(V={self.n_vertices}, area={self.area:.6g}, size={self.size:.6g})")


def _as_points(points, dim: int, name: str) -> np.ndarray:
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{name} must be ({'N' if name == 'points' else 'V'}, {dim}) floats; "
                         f"got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"{name} must be ({'N' if name == 'points' else 'V'}, {dim}) floats; "
                         f"got dtype {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if bad.size:
        raise ValueError(f"{name} must be finite; {bad.size} rows are not (first: "
                         f"{bad[:5].tolist()})")
    return arr


def as_query_points(points, dim: int) -> np.ndarray:
    """Validate query points: ``(N, dim)`` finite floats, returned as float64."""
    return _as_points(points, dim, "points")


def _as_faces(faces, n_vertices: int, width: int, name: str = "cage_faces") -> np.ndarray:
    arr = np.asarray(faces)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise ValueError(f"{name} must be (F, {width}) integers; got shape {arr.shape}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name} is empty")
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name} must be (F, {width}) integers; got dtype {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.int64)
    out = np.flatnonzero(((arr < 0) | (arr >= n_vertices)).any(axis=1))
    if out.size:
        f = int(out[0])
        raise ValueError(f"{name} index out of range [0, {n_vertices}): face {f} is "
                         f"{arr[f].tolist()} ({out.size} faces affected)")
    return arr


def validate_cage(cage_points, cage_faces) -> Cage:
    """Validate a closed triangle cage and derive its topology.

    Parameters
    ----------
    cage_points : (V, 3) float array
        Cage vertex positions; must be finite.
    cage_faces : (F, 3) int array
        Triangles as vertex indices in ``[0, V)``, counter-clockwise seen from outside.

    Returns
    -------
    Cage
        The validated cage with its edges, face-edge incidence, normals, areas and volume.

    Raises
    ------
    ValueError
        If the shapes or dtypes are wrong, a point is not finite, an index is out of range,
        a face repeats a vertex or has zero area, a vertex is used by no face, an edge does
        not have exactly two adjacent faces (open or non-manifold cage), two faces traverse
        an edge in the same direction (inconsistent orientation), or the enclosed volume is
        not positive. A consistently *inward* cage is refused, not flipped: flipping would
        silently change what the face data of a stored binding mean. Reverse the winding of
        every face (for example ``cage_faces[:, ::-1]``) to fix it.

    Examples
    --------
    >>> import numpy as np
    >>> pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> tris = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> round(validate_cage(pts, tris).volume, 6)
    0.166667
    """
    points = _as_points(cage_points, 3, "cage_points")
    n_vertices = points.shape[0]
    if n_vertices < 4:
        raise ValueError(f"cage_points must have at least 4 vertices; got {n_vertices}")
    faces = _as_faces(cage_faces, n_vertices, 3)
    n_faces = faces.shape[0]

    rep = np.flatnonzero((faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2])
                         | (faces[:, 2] == faces[:, 0]))
    if rep.size:
        f = int(rep[0])
        raise ValueError(f"cage face {f} repeats a vertex: {faces[f].tolist()}")

    used = np.zeros(n_vertices, bool)
    used[faces.ravel()] = True
    unused = np.flatnonzero(~used)
    if unused.size:
        raise ValueError(f"cage vertex {int(unused[0])} is not used by any face "
                         f"({unused.size} unused vertices)")

    p0, p1, p2 = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    cross = np.cross(p1 - p0, p2 - p0)
    dbl_area = np.linalg.norm(cross, axis=1)
    size = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    zero = np.flatnonzero(dbl_area <= 2.0 * tol.ZERO_AREA * size * size)
    if zero.size:
        f = int(zero[0])
        raise ValueError(f"cage face {f} {faces[f].tolist()} has zero area "
                         f"({zero.size} degenerate faces)")

    # Directed edges: in a closed, consistently oriented 2-manifold every directed edge
    # appears exactly once and its reverse exactly once.
    a = faces.ravel()
    b = np.roll(faces, -1, axis=1).ravel()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo * n_vertices + hi
    uniq, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    bad = np.flatnonzero(counts != 2)
    if bad.size:
        k = int(bad[0])
        e = (int(uniq[k] // n_vertices), int(uniq[k] % n_vertices))
        if counts[k] == 1:
            raise ValueError(f"cage is not closed: edge {e} has 1 adjacent face "
                             f"({int(np.sum(counts == 1))} boundary edges)")
        faces_of = (np.flatnonzero(inverse == k) // 3).tolist()
        raise ValueError(f"cage is not a 2-manifold: edge {e} has {int(counts[k])} adjacent "
                         f"faces {faces_of}")
    forward = (a < b)
    fwd_count = np.bincount(inverse, weights=forward.astype(float), minlength=uniq.size)
    incons = np.flatnonzero(fwd_count != 1)
    if incons.size:
        k = int(incons[0])
        e = (int(uniq[k] // n_vertices), int(uniq[k] % n_vertices))
        faces_of = (np.flatnonzero(inverse == k) // 3).tolist()
        raise ValueError(f"cage is not consistently oriented: faces {faces_of} traverse edge "
                         f"{e} in the same direction")

    volume = float(np.einsum("ij,ij->", p0, np.cross(p1, p2)) / 6.0)
    if volume <= 0.0:
        raise ValueError(f"cage is oriented inward (signed volume {volume:.6g}); reverse the "
                         f"winding of every face, e.g. cage_faces[:, ::-1]")

    edges = np.stack([uniq // n_vertices, uniq % n_vertices], axis=1).astype(np.int64)
    face_edges = inverse.reshape(n_faces, 3).astype(np.int64)
    face_edge_sign = np.where(forward, 1.0, -1.0).reshape(n_faces, 3)
    normals = cross / dbl_area[:, None]
    return Cage(points=points, faces=faces, edges=edges, face_edges=face_edges,
                face_edge_sign=face_edge_sign, normals=normals, areas=0.5 * dbl_area,
                volume=volume, size=size)


def validate_polygon(cage_points) -> Polygon:
    """Validate a closed counter-clockwise polygon cage in the plane.

    Parameters
    ----------
    cage_points : (V, 2) float array
        Polygon vertices in counter-clockwise order; the polygon is closed implicitly
        (edge ``V - 1`` runs from the last vertex back to the first).

    Returns
    -------
    Polygon
        The validated polygon with its edges, outward normals, lengths and area.

    Raises
    ------
    ValueError
        If the shape is wrong, a point is not finite, there are fewer than 3 vertices, an
        edge has zero length, or the signed area is not positive. A clockwise polygon is
        refused, not flipped (reverse the vertex order to fix it).
    """
    points = _as_points(cage_points, 2, "cage_points")
    n = points.shape[0]
    if n < 3:
        raise ValueError(f"cage_points must have at least 3 vertices; got {n}")
    nxt = np.roll(points, -1, axis=0)
    edge = nxt - points
    lengths = np.linalg.norm(edge, axis=1)
    size = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    zero = np.flatnonzero(lengths <= tol.ZERO_AREA ** 0.5 * size)
    if zero.size:
        k = int(zero[0])
        raise ValueError(f"cage edge {k} ({k}, {(k + 1) % n}) has zero length")
    area = float(0.5 * np.sum(points[:, 0] * nxt[:, 1] - nxt[:, 0] * points[:, 1]))
    if area <= 0.0:
        raise ValueError(f"cage polygon is clockwise (signed area {area:.6g}); the vertices "
                         f"must run counter-clockwise")
    faces = np.stack([np.arange(n), (np.arange(n) + 1) % n], axis=1).astype(np.int64)
    normals = np.stack([edge[:, 1], -edge[:, 0]], axis=1) / lengths[:, None]
    return Polygon(points=points, faces=faces, normals=normals, lengths=lengths, area=area,
                   size=size)


def thin_faces(cage: Cage, relative_height: float) -> tuple[np.ndarray, np.ndarray]:
    """Faces whose height is below ``relative_height`` times the cage size.

    Parameters
    ----------
    cage : Cage
    relative_height : float >= 0
        For example ``tolerances.THIN_FACE``, the limit of float32 points.

    Returns
    -------
    faces : (k,) int64 array
        Their indices, thinnest first.
    heights : (k,) float64 array
        Their heights, twice the area over the longest edge, in cage units.
    """
    p = cage.points[cage.faces]
    longest = np.linalg.norm(p - np.roll(p, -1, axis=1), axis=2).max(axis=1)
    heights = 2.0 * cage.areas / longest
    thin = np.flatnonzero(heights < relative_height * cage.size)
    thin = thin[np.argsort(heights[thin])]
    return thin.astype(np.int64), heights[thin]
