"""Cage validation and topology: closed triangle cages in 3D, closed polygons in 2D.

This module owns what the coordinates need to know about a cage before any integral is
computed: that it is well formed (shapes, index range, no degenerate faces), that it is a
closed, consistently oriented 2-manifold (at every edge and at every vertex) whose
orientation is outward, and the derived topology (unique edges, the edges of every face,
normals, areas, volume, size). :class:`CageSurvey` computes each of these once and names
every problem it finds; :func:`validate_cage` refuses the first, and
:mod:`usd_somigliana.geometry.cage_checks` reports them all.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..util import tolerances as tol
from ..util.text import plural
from . import mesh

__all__ = ["NOT_A_SURFACE", "SURVEY_KINDS", "Cage", "CageSurvey", "Polygon", "thin_faces",
           "validate_cage", "validate_polygon"]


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
        reference, :func:`usd_somigliana.geometry.mesh.normal_solid_angles`)."""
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
        reference, :func:`usd_somigliana.geometry.mesh.normal_angles_2d`)."""
        return mesh.normal_angles_2d(self.faces, self.vertex_face_measures,
                                     self.points[None])[0]

    def __repr__(self) -> str:
        return (f"Polygon(V={self.n_vertices}, area={self.area:.6g}, size={self.size:.6g})")


def _point_array(points, dim: int, name: str) -> np.ndarray:
    """``(N, dim)`` real numbers as contiguous float64 (the shape and dtype checks only)."""
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{name} must be ({'N' if name == 'points' else 'V'}, {dim}) floats; "
                         f"got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"{name} must be ({'N' if name == 'points' else 'V'}, {dim}) floats; "
                         f"got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=np.float64)


def _non_finite(arr: np.ndarray, name: str) -> str | None:
    """What is wrong with rows holding NaN or infinity, or None."""
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if not bad.size:
        return None
    return f"{name} must be finite; {bad.size} rows are not (first: {bad[:5].tolist()})"


def _as_points(points, dim: int, name: str) -> np.ndarray:
    arr = _point_array(points, dim, name)
    why = _non_finite(arr, name)
    if why is not None:
        raise ValueError(why)
    return arr


def as_query_points(points, dim: int) -> np.ndarray:
    """Validate query points: ``(N, dim)`` finite floats, returned as float64."""
    return _as_points(points, dim, "points")


def _face_array(faces, width: int, name: str) -> np.ndarray:
    """``(F, width)`` integers, at least one row, as contiguous int64 (no range check)."""
    arr = np.asarray(faces)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise ValueError(f"{name} must be (F, {width}) integers; got shape {arr.shape}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name} is empty")
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name} must be (F, {width}) integers; got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=np.int64)


def _out_of_range(arr: np.ndarray, n_vertices: int, name: str) -> str | None:
    """What is wrong with faces indexing outside ``[0, n_vertices)``, or None."""
    out = np.flatnonzero(((arr < 0) | (arr >= n_vertices)).any(axis=1))
    if not out.size:
        return None
    f = int(out[0])
    return (f"{name} index out of range [0, {n_vertices}): face {f} is {arr[f].tolist()} "
            f"({out.size} faces affected)")


def _vertices(n: int) -> str:
    return "1 such vertex" if n == 1 else f"{n} such vertices"


#: The kinds of problem :meth:`CageSurvey.findings` reports, in the order it reports them
#: (the order in which :func:`validate_cage` refuses a cage).
SURVEY_KINDS = ("nonFinitePoints", "indexOutOfRange", "repeatedVertex", "unusedVertex",
                "degenerateFace", "notClosed", "nonManifoldEdge", "bowtieVertex",
                "inconsistentOrientation", "inward")

#: The kinds after which a cage is not a closed, consistently oriented surface (no volume,
#: no inside).
NOT_A_SURFACE = frozenset({"indexOutOfRange", "notClosed", "nonManifoldEdge",
                           "inconsistentOrientation"})


class CageSurvey:
    """What :func:`validate_cage` computes of a triangle cage, each quantity once, and every
    kind of problem it finds there.

    :func:`validate_cage` refuses the first finding; the reporting checks
    (:func:`usd_somigliana.geometry.cage_checks.cage_problems`) keep them all. Constructing a survey
    checks only the shapes and dtypes; every other problem is a finding.

    Parameters
    ----------
    cage_points : (V, 3) float array
    cage_faces : (F, 3) int array

    Raises
    ------
    ValueError
        If ``cage_points`` is not (V, 3) real numbers, or ``cage_faces`` is empty or not
        (F, 3) integers.
    """

    def __init__(self, cage_points, cage_faces):
        self.points = _point_array(cage_points, 3, "cage_points")
        self.faces = _face_array(cage_faces, 3, "cage_faces")
        self.n_vertices = self.points.shape[0]

    # --- quantities (meaningful once the indices are in range) ----------------------------

    @cached_property
    def size(self) -> float:
        """Bounding-box diagonal."""
        return float(np.linalg.norm(self.points.max(axis=0) - self.points.min(axis=0)))

    @cached_property
    def cross(self) -> np.ndarray:
        """(F, 3) ``(p1 - p0) x (p2 - p0)`` of every face."""
        p0, p1, p2 = (self.points[self.faces[:, j]] for j in range(3))
        return np.cross(p1 - p0, p2 - p0)

    @cached_property
    def double_areas(self) -> np.ndarray:
        """(F,) twice the face areas."""
        return np.linalg.norm(self.cross, axis=1)

    @cached_property
    def repeated(self) -> np.ndarray:
        """Faces that repeat a vertex, in index order."""
        f = self.faces
        return np.flatnonzero((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0]))

    @cached_property
    def degenerate(self) -> np.ndarray:
        """Faces of zero area (below :data:`tolerances.ZERO_AREA` of the squared size) that do
        not repeat a vertex, in index order."""
        zero = self.double_areas <= 2.0 * tol.ZERO_AREA * self.size * self.size
        zero[self.repeated] = False
        return np.flatnonzero(zero)

    @cached_property
    def _edge_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(E,) unique undirected edge keys ``lo * V + hi``, (3F,) the edge of every face edge
        (``3 f + j`` runs from ``faces[f, j]`` to ``faces[f, (j + 1) % 3]``), (E,) the number of
        face edges on each."""
        a, b = self._ends
        key = np.minimum(a, b) * self.n_vertices + np.maximum(a, b)
        return np.unique(key, return_inverse=True, return_counts=True)

    @cached_property
    def _ends(self) -> tuple[np.ndarray, np.ndarray]:
        """(3F,) start and end vertex of every face edge."""
        return self.faces.ravel(), np.roll(self.faces, -1, axis=1).ravel()

    @property
    def edges(self) -> np.ndarray:
        """(E, 2) unique undirected edges, smaller index first."""
        uniq = self._edge_table[0]
        return np.stack([uniq // self.n_vertices, uniq % self.n_vertices], axis=1)

    @property
    def face_edges(self) -> np.ndarray:
        """(F, 3) the edge index of every face edge."""
        return self._edge_table[1].reshape(-1, 3)

    @property
    def edge_face_counts(self) -> np.ndarray:
        """(E,) how many faces have each edge."""
        return self._edge_table[2]

    @cached_property
    def forward(self) -> np.ndarray:
        """(3F,) True where a face edge runs from the smaller vertex index to the larger."""
        a, b = self._ends
        return a < b

    @cached_property
    def volume(self) -> float:
        """The signed enclosed volume (of a closed, consistently oriented cage)."""
        p0, p1, p2 = (self.points[self.faces[:, j]] for j in range(3))
        return float(np.einsum("ij,ij->", p0, np.cross(p1, p2)) / 6.0)

    @cached_property
    def edge_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """Face edges on one edge, pairwise: (P,) ``h1`` and ``h2`` (face edge ``3 f + j``), the
        face edges of an edge of more than two faces joined in a chain."""
        inverse = self._edge_table[1]
        order = np.argsort(inverse, kind="stable")
        same = inverse[order[1:]] == inverse[order[:-1]]
        return order[:-1][same], order[1:][same]

    @cached_property
    def components(self) -> tuple[int, np.ndarray]:
        """The number of edge-connected components of faces, and (F,) the label of every
        face."""
        h1, h2 = self.edge_pairs
        return _components(h1 // 3, h2 // 3, len(self.faces))

    @cached_property
    def fans(self) -> np.ndarray:
        """(V,) the number of separate fans of faces around every vertex (0 for unused ones).

        The faces around a vertex form one fan when they are connected through the edges
        that contain it. Nodes are the face corners; the two corners of faces that share an
        edge are joined at each of its end vertices (:attr:`edge_pairs`); a vertex whose
        corners fall into more than one connected component joins that many fans (a
        bowtie).
        """
        h1, h2 = self.edge_pairs

        def end(h):                                  # the corner where face edge h ends
            return h - h % 3 + (h + 1) % 3

        a = self.faces.ravel()
        along = a[h1] == a[h2]                       # both run the same way along the edge
        rows = np.concatenate([h1, end(h1)])
        cols = np.concatenate([np.where(along, h2, end(h2)), np.where(along, end(h2), h2)])
        _, label = _components(rows, cols, a.size)
        pairs = np.unique(a * a.size + label)
        return np.bincount(pairs // a.size, minlength=self.n_vertices)

    def thin(self, relative_height: float) -> tuple[np.ndarray, np.ndarray]:
        """Faces of nonzero area whose height is below ``relative_height`` times the size,
        thinnest first, and their heights (as :func:`thin_faces`)."""
        faces, heights = _thin(self.points, self.faces, self.double_areas,
                               relative_height * self.size)
        keep = ~np.isin(faces, np.concatenate([self.repeated, self.degenerate]))
        return faces[keep], heights[keep]

    # --- findings --------------------------------------------------------------------------

    def findings(self):
        """Yield ``(kind, message)`` for every kind of problem found, in :data:`SURVEY_KINDS`
        order, each message naming the first instance and the count.

        Out-of-range indices end the survey (nothing else can be indexed); non-finite points
        skip the geometric findings (zero area, inward); ``inward`` is only looked for on a
        closed, consistently oriented cage (:data:`NOT_A_SURFACE`).
        """
        finite = _non_finite(self.points, "cage_points")
        if finite is not None:
            yield "nonFinitePoints", finite
        out = _out_of_range(self.faces, self.n_vertices, "cage_faces")
        if out is not None:
            yield "indexOutOfRange", out
            return
        surface = True
        for kind, check in (("repeatedVertex", self._repeated_vertex),
                            ("unusedVertex", self._unused_vertex),
                            ("degenerateFace", self._degenerate_face if finite is None else None),
                            ("notClosed", self._open_edge),
                            ("nonManifoldEdge", self._non_manifold_edge),
                            ("bowtieVertex", self._bowtie_vertex),
                            ("inconsistentOrientation", self._inconsistent_edge),
                            ("inward", self._inward if finite is None else None)):
            if check is None or (kind == "inward" and not surface):
                continue
            why = check()
            if why is not None:
                surface = surface and kind not in NOT_A_SURFACE
                yield kind, why

    def _repeated_vertex(self) -> str | None:
        rep = self.repeated
        if not rep.size:
            return None
        f = int(rep[0])
        return (f"cage face {f} repeats a vertex: {self.faces[f].tolist()} "
                f"({plural(rep.size, 'such face')})")

    def _unused_vertex(self) -> str | None:
        used = np.zeros(self.n_vertices, bool)
        used[self.faces.ravel()] = True
        unused = np.flatnonzero(~used)
        if not unused.size:
            return None
        return (f"cage vertex {int(unused[0])} is not used by any face "
                f"({unused.size} unused {'vertex' if unused.size == 1 else 'vertices'})")

    def _degenerate_face(self) -> str | None:
        zero = self.degenerate
        if not zero.size:
            return None
        f = int(zero[0])
        return (f"cage face {f} {self.faces[f].tolist()} has zero area "
                f"({plural(zero.size, 'degenerate face')})")

    def _edge(self, k: int) -> tuple[int, int]:
        key = int(self._edge_table[0][k])
        return key // self.n_vertices, key % self.n_vertices

    def _faces_of(self, k: int) -> list:
        return (np.flatnonzero(self._edge_table[1] == k) // 3).tolist()

    def _open_edge(self) -> str | None:
        # In a closed 2-manifold every edge has exactly two faces.
        open_ = np.flatnonzero(self.edge_face_counts == 1)
        if not open_.size:
            return None
        return (f"cage is not closed: edge {self._edge(int(open_[0]))} has 1 adjacent face "
                f"({plural(open_.size, 'boundary edge')})")

    def _non_manifold_edge(self) -> str | None:
        many = np.flatnonzero(self.edge_face_counts > 2)
        if not many.size:
            return None
        k = int(many[0])
        return (f"cage is not a 2-manifold: edge {self._edge(k)} has "
                f"{int(self.edge_face_counts[k])} adjacent faces {self._faces_of(k)} "
                f"({plural(many.size, 'such edge')})")

    def _bowtie_vertex(self) -> str | None:
        fans = self.fans
        bowtie = np.flatnonzero(fans > 1)
        if not bowtie.size:
            return None
        i = int(bowtie[0])
        return (f"cage is not a 2-manifold: vertex {i} joins {int(fans[i])} separate fans of "
                f"faces ({_vertices(bowtie.size)})")

    def _inconsistent_edge(self) -> str | None:
        # Consistently oriented: the two faces of an edge traverse it in opposite directions.
        counts = self.edge_face_counts
        forward = np.bincount(self._edge_table[1], weights=self.forward.astype(float),
                              minlength=counts.size)
        incons = np.flatnonzero((counts == 2) & (forward != 1))
        if not incons.size:
            return None
        k = int(incons[0])
        return (f"cage is not consistently oriented: faces {self._faces_of(k)} traverse edge "
                f"{self._edge(k)} in the same direction ({plural(incons.size, 'such edge')})")

    def _inward(self) -> str | None:
        if self.volume > 0.0:
            return None
        return (f"cage is oriented inward (signed volume {self.volume:.6g}); reverse the "
                f"winding of every face, e.g. cage_faces[:, ::-1]")


def _components(rows: np.ndarray, cols: np.ndarray, n: int) -> tuple[int, np.ndarray]:
    """Connected components of the graph of n nodes joined by (rows[k], cols[k])."""
    from scipy.sparse import coo_matrix  # scipy on first use: importing the package stays light
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(rows.size, np.int32), (rows, cols)), shape=(n, n))
    return connected_components(graph, directed=False)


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
        If the shapes or dtypes are wrong, a point is not finite, there are fewer than 4
        vertices, an index is out of range, a face repeats a vertex or has zero area, a
        vertex is used by no face, an edge does not have exactly two adjacent faces (open
        or non-manifold cage), a vertex joins two or more fans of faces that meet only there
        (a bowtie: non-manifold at the vertex although every edge has two faces), two
        faces traverse an edge in the same direction (inconsistent orientation), or the
        enclosed volume is not positive. A consistently *inward* cage is refused, not
        flipped: flipping would silently change what the face data of a stored binding
        mean. Reverse the winding of every face (for example ``cage_faces[:, ::-1]``) to
        fix it. Each message names the first instance and how many there are;
        :func:`usd_somigliana.geometry.cage_checks.cage_problems` reports every kind at once.

    Notes
    -----
    Self-intersections and faces too thin for float32 points are not refused here (see
    :func:`usd_somigliana.geometry.cage_checks.cage_problems` and :func:`thin_faces`).

    Examples
    --------
    >>> import numpy as np
    >>> pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> tris = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> round(validate_cage(pts, tris).volume, 6)
    0.166667
    """
    survey = CageSurvey(cage_points, cage_faces)
    if survey.n_vertices < 4:
        raise ValueError(f"cage_points must have at least 4 vertices; got {survey.n_vertices}")
    for _, why in survey.findings():
        raise ValueError(why)

    return Cage(points=survey.points, faces=survey.faces, edges=survey.edges,
                face_edges=survey.face_edges,
                face_edge_sign=np.where(survey.forward, 1.0, -1.0).reshape(-1, 3),
                normals=survey.cross / survey.double_areas[:, None],
                areas=0.5 * survey.double_areas, volume=survey.volume, size=survey.size)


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
    normals = mesh.perpendicular(edge) / lengths[:, None]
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
    return _thin(cage.points, cage.faces, 2.0 * cage.areas, relative_height * cage.size)


def _thin(points, faces, double_areas, limit: float) -> tuple[np.ndarray, np.ndarray]:
    """Faces whose height (twice the area over the longest edge) is below ``limit``, thinnest
    first, with their heights."""
    p = points[faces]
    longest = np.linalg.norm(p - np.roll(p, -1, axis=1), axis=2).max(axis=1)
    heights = double_areas / np.where(longest > 0.0, longest, 1.0)
    thin = np.flatnonzero(heights < limit)
    thin = thin[np.argsort(heights[thin], kind="stable")]
    return thin.astype(np.int64), heights[thin]
