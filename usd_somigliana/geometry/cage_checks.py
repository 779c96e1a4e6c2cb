"""Cage checks that report: every kind of problem of a triangle cage at once, before any bind.

:func:`validate_cage` refuses a cage at its first problem; :func:`cage_problems` lists every
kind it finds (one :class:`CageProblem` per kind, naming the first instance and the count),
and adds what a bind refuses or regrets beyond it: faces too thin for float32 points,
faces that cross each other (:func:`self_intersections`), and closed components that lie
inside one another or enclose a negative volume.

A problem is an ``"error"`` when a bind refuses such a cage and a ``"warning"`` when it binds
but the deformation suffers (points in an overlap are covered twice).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..util import tolerances as tol
from ..util.text import plural
from .cage import NOT_A_SURFACE, CageSurvey
from .mesh import triangle_normals

__all__ = ["SEVERITY", "CageProblem", "cage_problems", "self_intersections"]

#: Problem kind -> severity: "error" where a bind refuses the cage, "warning" where it binds
#: (the overlaps of a self-intersecting cage are anchored like points outside).
SEVERITY = {
    "nonFinitePoints": "error",
    "indexOutOfRange": "error",
    "repeatedVertex": "error",
    "unusedVertex": "error",
    "degenerateFace": "error",
    "notClosed": "error",
    "nonManifoldEdge": "error",
    "bowtieVertex": "error",
    "inconsistentOrientation": "error",
    "inward": "error",
    "thinFaces": "error",
    "selfIntersection": "warning",
    "nestedComponent": "warning",
    "inwardComponent": "warning",
}


@dataclass(frozen=True)
class CageProblem:
    """One kind of problem of a cage.

    Attributes
    ----------
    kind : str
        A camelCase token, a key of :data:`SEVERITY` (or, for cages read from a stage, one
        of :data:`usd_somigliana.usd.cage_check.STAGE_KINDS`).
    severity : {"error", "warning"}
    message : str
        What is wrong, naming the first instance (a face, edge or vertex index) and how many
        there are.
    """

    kind: str
    severity: str
    message: str


def cage_problems(cage_points, cage_faces) -> list[CageProblem]:
    """Every kind of problem of a triangle cage, one entry per kind.

    Parameters
    ----------
    cage_points : (V, 3) float array
        Cage vertex positions.
    cage_faces : (F, 3) int array
        Triangles as vertex indices, counter-clockwise seen from outside.

    Returns
    -------
    list of CageProblem
        Empty for a cage that binds cleanly. In order: what :func:`validate_cage` refuses
        (non-finite points, indices out of range, a face repeating a vertex, unused vertices,
        zero-area faces, boundary edges, edges of more than two faces, bowtie vertices,
        inconsistent orientation, an inward cage), faces too thin for float32 points
        (:data:`tolerances.THIN_FACE`), crossing faces (:func:`self_intersections`), and
        closed components nested in a part of the same orientation or inward on their own.

    Raises
    ------
    ValueError
        If ``cage_points`` is not (V, 3) real numbers or ``cage_faces`` is empty or not
        (F, 3) integers (everything else is reported, not raised).

    Notes
    -----
    Findings that cannot be judged are skipped: with indices out of range nothing else is
    checked; with non-finite points nothing geometric; the enclosed volume and the
    components only on a closed, consistently oriented cage; thin faces and intersections
    only among faces of nonzero area. A cage of two closed components is accepted when they
    are apart, or one is an inward cavity inside the other; it gets a warning when they
    cross, when one lies inside the other with the same orientation (the winding number is
    2 there), or when an inward one lies outside every other (-1 there).

    Examples
    --------
    >>> import numpy as np
    >>> pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> tris = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> cage_problems(pts, tris)
    []
    >>> [p.message for p in cage_problems(pts, tris[:3])]
    ['cage is not closed: edge (1, 2) has 1 adjacent face (3 boundary edges)']
    """
    survey = CageSurvey(cage_points, cage_faces)
    problems = [_problem(kind, why) for kind, why in survey.findings()]
    found = {p.kind for p in problems}
    if found & {"nonFinitePoints", "indexOutOfRange"}:
        return problems
    thin, heights = survey.thin(tol.THIN_FACE)
    if thin.size:
        k = int(thin[0])
        problems.append(_problem("thinFaces", (
            f"cage has {plural(thin.size, 'face')} too thin for float32 points (face {k} "
            f"{survey.faces[k].tolist()}: height {heights[0]:.3g}, "
            f"{heights[0] / survey.size:.2g} of the cage size; the least accepted is "
            f"{tol.THIN_FACE:g})")))
    pairs = _crossing_pairs(survey)
    if pairs.size:
        a, b = pairs[0].tolist()
        problems.append(_problem("selfIntersection", (
            f"cage intersects itself: faces {a} and {b} cross "
            f"({plural(len(pairs), 'intersecting pair')} of "
            f"{plural(np.unique(pairs).size, 'face')}); points in the overlaps are covered "
            f"twice")))
    if not found & NOT_A_SURFACE:
        problems += _component_problems(survey, "inward" in found)
    return problems


def self_intersections(cage_points, cage_faces) -> np.ndarray:
    """Pairs of cage faces that meet anywhere but in the vertex or edge they share.

    Parameters
    ----------
    cage_points : (V, 3) float array
        Finite vertex positions.
    cage_faces : (F, 3) int array
        Triangles as vertex indices in ``[0, V)``; faces of zero area are left out.

    Returns
    -------
    (k, 2) int64 array
        The pairs ``(f, g)`` with ``f < g``, sorted. Faces count as meeting when they come
        within :data:`tolerances.ON_CAGE` of the cage size of each other.

    Raises
    ------
    ValueError
        If the shapes or dtypes are wrong, a point is not finite or an index is out of range.

    Notes
    -----
    Candidate pairs are the faces whose bounding boxes (grown by the tolerance) overlap,
    found on a uniform grid of about the faces' size; each pair is then tested exactly,
    all pairs at once:

    - faces of no common vertex, not coplanar: both cross the line where their planes meet,
      and they meet when their two intervals on that line overlap (Moller's interval test);
    - one common vertex, not coplanar: the intervals both start at the vertex, and the faces
      cross when they overlap by more than the tolerance (they go the same way from it);
    - coplanar faces of at most one common vertex: they overlap when an edge of one crosses
      an edge of the other, or a vertex or the centroid of one is strictly inside the other;
    - a common edge: the faces only meet elsewhere when they are coplanar and folded onto
      each other (their third vertices on the same side of the edge);
    - three common vertices: the same triangle twice.

    Not detected: coplanar faces that overlap only along a segment of an edge (collinear
    edges, no area in common), and two faces of one common vertex that touch only along a
    segment through it while lying in one plane (all within the tolerance); a component
    nested inside another without crossing it is no intersection (see :func:`cage_problems`).

    Examples
    --------
    Two unit cubes, the second moved by half its size, cross along six faces each:

    >>> import numpy as np
    >>> v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    >>> f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
    ...               [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    >>> self_intersections(v, f).shape
    (0, 2)
    >>> pairs = self_intersections(np.vstack([v, v + 0.5]), np.vstack([f, f + 8]))
    >>> np.unique(pairs).size
    12
    """
    survey = CageSurvey(cage_points, cage_faces)
    for kind, why in survey.findings():     # these two come first; stop at any other
        if kind in ("nonFinitePoints", "indexOutOfRange"):
            raise ValueError(why)
        break
    return _crossing_pairs(survey)


def _problem(kind: str, message: str) -> CageProblem:
    return CageProblem(kind=kind, severity=SEVERITY[kind], message=message)


def _crossing_pairs(survey: CageSurvey) -> np.ndarray:
    """:func:`self_intersections` of a surveyed cage whose points and indices are usable."""
    usable = np.ones(len(survey.faces), bool)
    usable[survey.repeated] = usable[survey.degenerate] = False
    return _intersecting_pairs(survey.points, survey.faces, usable, tol.ON_CAGE * survey.size)


# --- candidate pairs ----------------------------------------------------------------------

#: Grid entries (face x cell) allowed per face before the cells grow: bounds the memory
#: that a few faces much larger than the rest can take.
_ENTRIES_PER_FACE = 27


def _candidate_pairs(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(P, 2) pairs ``(i, j)``, ``i < j``, of the boxes ``[lo, hi]`` (n, 3) that overlap.

    Every box is entered in the cells of a uniform grid that it overlaps (cells twice the
    median box extent, so a typical box covers up to 8), and a pair is kept in the one cell
    holding the lower corner of the boxes' intersection: once, without a sort of the pairs.
    """
    n = lo.shape[0]
    if n < 2:
        return np.empty((0, 2), np.int64)
    origin = lo.min(axis=0)
    extent = float(np.max(hi.max(axis=0) - origin))
    cell = max(2.0 * float(np.median((hi - lo).max(axis=1))), extent / 1024.0, 1e-300)
    while True:
        first = np.floor((lo - origin) / cell).astype(np.int64)
        span = np.floor((hi - origin) / cell).astype(np.int64) - first + 1
        count = span.prod(axis=1)
        if count.sum() <= _ENTRIES_PER_FACE * n:
            break
        cell *= 2.0
    dims = (first + span).max(axis=0) + 1
    box = np.repeat(np.arange(n), count)
    local = np.arange(box.size) - np.repeat(np.cumsum(count) - count, count)
    sx, sy = span[box, 0], span[box, 1]
    ijk = first[box] + np.stack([local % sx, (local // sx) % sy, local // (sx * sy)], axis=1)
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    order = np.argsort(key, kind="stable")
    key, box = key[order], box[order]
    # every entry paired with the later entries of its cell
    end = np.searchsorted(key, key, side="right")
    later = end - np.arange(key.size) - 1
    i = np.repeat(np.arange(key.size), later)
    j = i + 1 + np.arange(i.size) - np.repeat(np.cumsum(later) - later, later)
    a, b = box[i], box[j]
    corner = np.maximum(lo[a], lo[b])
    overlap = (corner <= np.minimum(hi[a], hi[b])).all(axis=1)
    home = np.floor((corner - origin) / cell).astype(np.int64)
    home = (home[:, 0] * dims[1] + home[:, 1]) * dims[2] + home[:, 2]
    keep = overlap & (home == key[i])
    a, b = a[keep], b[keep]
    return np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1)


# --- exact tests --------------------------------------------------------------------------

def _intersecting_pairs(points: np.ndarray, faces: np.ndarray, usable: np.ndarray,
                        eps: float) -> np.ndarray:
    """(k, 2) sorted pairs of ``usable`` faces that meet other than in what they share."""
    index = np.flatnonzero(usable)
    tri = points[faces[index]]                                     # (n, 3, 3)
    pairs = _candidate_pairs(tri.min(axis=1) - eps, tri.max(axis=1) + eps)
    a, b = index[pairs[:, 0]], index[pairs[:, 1]]
    fa, fb = faces[a], faces[b]
    common = fa[:, :, None] == fb[:, None, :]                      # (P, 3, 3)
    shared = common.sum(axis=(1, 2))
    hit = shared == 3
    for n_shared in (0, 1):
        sel = np.flatnonzero(shared == n_shared)
        hit[sel] = _cross(points[fa[sel]], points[fb[sel]], eps, n_shared == 1)
    sel = np.flatnonzero(shared == 2)
    hit[sel] = _folded(points, fa[sel], fb[sel], common[sel], eps)
    out = np.stack([a[hit], b[hit]], axis=1)
    return out[np.lexsort((out[:, 1], out[:, 0]))]


def _unit_normals(t: np.ndarray) -> np.ndarray:
    """(P, 3) unit normals of triangles t (P, 3, 3)."""
    return triangle_normals(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])[0]


def _cross(A: np.ndarray, B: np.ndarray, eps: float, one_shared: bool) -> np.ndarray:
    """(P,) whether triangles A[k] and B[k] (P, 3, 3) meet; with ``one_shared``, whether they
    meet beyond the vertex they share."""
    nA, nB = _unit_normals(A), _unit_normals(B)
    dA = np.einsum("pvi,pi->pv", A - B[:, :1], nB)     # A's vertices above B's plane
    dB = np.einsum("pvi,pi->pv", B - A[:, :1], nA)
    dA[np.abs(dA) <= eps] = 0.0
    dB[np.abs(dB) <= eps] = 0.0
    apart = ((dA > 0).all(1) | (dA < 0).all(1) | (dB > 0).all(1) | (dB < 0).all(1))
    line = np.cross(nA, nB)
    norm = np.linalg.norm(line, axis=1)
    # Planes within an angle eps / diameter of each other put every vertex within eps of
    # the other plane: such pairs are coplanar above, and the line direction is sound.
    coplanar = ~apart & ((dA == 0).all(1) | (dB == 0).all(1) | (norm == 0.0))
    meet = np.zeros(len(A), bool)
    skew = np.flatnonzero(~apart & ~coplanar)
    if skew.size:
        u = line[skew] / norm[skew, None]
        loA, hiA = _interval(np.einsum("pvi,pi->pv", A[skew], u), dA[skew])
        loB, hiB = _interval(np.einsum("pvi,pi->pv", B[skew], u), dB[skew])
        overlap = np.minimum(hiA, hiB) - np.maximum(loA, loB)
        meet[skew] = overlap > eps if one_shared else overlap >= -eps
    flat = np.flatnonzero(coplanar)
    if flat.size:
        meet[flat] = _overlap_2d(A[flat], B[flat], nA[flat], eps)
    return meet


def _interval(p: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where triangles with vertex positions ``p`` (P, 3) along the line and signed distances
    ``d`` (P, 3) to the other plane cross that plane: (lo, hi) along the line."""
    values = np.where(d == 0.0, p, np.nan)                         # vertices on the plane
    ends = []
    for i, j in ((0, 1), (1, 2), (2, 0)):
        crosses = d[:, i] * d[:, j] < 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            t = p[:, i] + (p[:, j] - p[:, i]) * d[:, i] / (d[:, i] - d[:, j])
        ends.append(np.where(crosses, t, np.nan))
    values = np.concatenate([values, np.stack(ends, axis=1)], axis=1)
    return np.nanmin(values, axis=1), np.nanmax(values, axis=1)


def _overlap_2d(A: np.ndarray, B: np.ndarray, normal: np.ndarray, eps: float) -> np.ndarray:
    """(P,) whether coplanar triangles overlap in more than shared corners: an edge of one
    properly crosses an edge of the other, or a vertex or the centroid of one is strictly
    inside the other."""
    e1 = A[:, 1] - A[:, 0]
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(normal, e1)
    frame = np.stack([e1, e2], axis=2)                              # (P, 3, 2)
    a = np.einsum("pvi,pij->pvj", A - A[:, :1], frame)             # A counter-clockwise
    b = np.einsum("pvi,pij->pvj", B - A[:, :1], frame)
    b_ccw = np.where(_area2(b)[:, None, None] < 0, b[:, ::-1], b)
    hit = np.zeros(len(A), bool)
    for i in range(3):
        p, q = a[:, i], a[:, (i + 1) % 3]
        for k in range(3):
            r, s = b[:, k], b[:, (k + 1) % 3]
            d1, d2 = _side(p, q, r), _side(p, q, s)
            d3, d4 = _side(r, s, p), _side(r, s, q)
            hit |= (_strict(d1, -d2, eps) & _strict(d3, -d4, eps))
    for inner, outer in ((b, a), (a, b_ccw)):
        points = np.concatenate([inner, inner.mean(axis=1, keepdims=True)], axis=1)
        for v in range(4):
            x = points[:, v]
            hit |= ((_side(outer[:, 0], outer[:, 1], x) > eps)
                    & (_side(outer[:, 1], outer[:, 2], x) > eps)
                    & (_side(outer[:, 2], outer[:, 0], x) > eps))
    return hit


def _area2(t: np.ndarray) -> np.ndarray:
    u, w = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    return u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]


def _side(p: np.ndarray, q: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Signed distance of 2D points x from the line p -> q (positive on its left)."""
    e = q - p
    return (e[:, 0] * (x[:, 1] - p[:, 1]) - e[:, 1] * (x[:, 0] - p[:, 0])) / np.linalg.norm(e, axis=1)


def _strict(d1: np.ndarray, d2: np.ndarray, eps: float) -> np.ndarray:
    """Both beyond eps on the same side: d1 and d2 > eps, or both < -eps."""
    return ((d1 > eps) & (d2 > eps)) | ((d1 < -eps) & (d2 < -eps))


def _folded(points: np.ndarray, fa: np.ndarray, fb: np.ndarray, common: np.ndarray,
            eps: float) -> np.ndarray:
    """(P,) whether faces sharing an edge are coplanar and folded onto each other (their
    third vertices within ``eps`` of the other's plane, on the same side of the edge)."""
    rows = np.arange(len(fa))[:, None]
    # the shared vertices first, then the face's own one
    ia = np.argsort(~common.any(axis=2), axis=1, kind="stable")
    ib = np.argsort(~common.any(axis=1), axis=1, kind="stable")
    u, w, x = (points[fa[rows, ia]][:, k] for k in range(3))
    c = points[fb[rows, ib]][:, 2]
    edge = (w - u) / np.linalg.norm(w - u, axis=1, keepdims=True)
    px = (x - u) - np.einsum("pi,pi->p", x - u, edge)[:, None] * edge   # across the edge
    pc = (c - u) - np.einsum("pi,pi->p", c - u, edge)[:, None] * edge
    nx = np.cross(edge, px)
    nc = np.cross(edge, pc)
    off_a = np.abs(np.einsum("pi,pi->p", c - u, nx)) / np.linalg.norm(nx, axis=1)
    off_b = np.abs(np.einsum("pi,pi->p", x - u, nc)) / np.linalg.norm(nc, axis=1)
    return (off_a <= eps) & (off_b <= eps) & (np.einsum("pi,pi->p", px, pc) > 0.0)


# --- closed components --------------------------------------------------------------------

def _component_problems(survey: CageSurvey, inward: bool) -> list[CageProblem]:
    """Closed components nested in a part of their own orientation, or inward outside every
    other part (skipped when the whole cage is ``inward``, which says it already).

    Near a component, on its outer side, the winding number is that of the other components
    w; on its inner side it is w + 1 for an outward component and w - 1 for an inward one.
    Both must be 0 or 1: an outward component needs w = 0 and an inward one (a cavity)
    w = 1. w is measured at the centroid of the component's largest face.
    """
    count, label = survey.components
    if count < 2:
        return []
    faces, points = survey.faces, survey.points
    n_faces = len(faces)
    first = np.full(count, n_faces)
    np.minimum.at(first, label, np.arange(n_faces))
    sizes = np.bincount(label, minlength=count)
    p0, p1, p2 = (points[faces[:, j]] for j in range(3))
    volume = np.bincount(label, np.einsum("ij,ij->i", p0, np.cross(p1, p2)), minlength=count)
    largest = np.lexsort((survey.double_areas, label))[np.cumsum(sizes) - 1]
    samples = points[faces[largest]].mean(axis=1)                 # (C, 3), one per component
    winding = np.empty((count, count))                             # at sample k, of part m
    step = max(1, (1 << 20) // n_faces)
    for start in range(0, count, step):
        angles = _solid_angles(p0, p1, p2, samples[start:start + step])
        for k in range(angles.shape[0]):
            winding[start + k] = np.bincount(label, angles[k], minlength=count) / (4 * np.pi)
    others = np.rint(winding.sum(axis=1) - np.diag(winding))
    problems = []
    for kind, bad, what in (
            ("nestedComponent", (volume > 0) & (others >= 1),
             ("lies inside another part of the cage of the same orientation: the winding "
              "number is 2 or more in it")),
            ("inwardComponent", (volume < 0) & (others <= 0) & (not inward),
             ("is oriented inward outside every other part: the winding number is -1 in "
              "it; reverse the winding of its faces"))):
        bad = np.flatnonzero(bad)
        if bad.size:
            k = bad[np.argmin(first[bad])]
            problems.append(_problem(kind, (
                f"cage component of face {int(first[k])} ({plural(int(sizes[k]), 'face')}) "
                f"{what} ({plural(bad.size, 'such component')})")))
    return problems


def _solid_angles(p0, p1, p2, x: np.ndarray) -> np.ndarray:
    """(n, F) signed solid angles of the triangles (p0, p1, p2), each (F, 3), seen from the
    points x (n, 3), positive from behind an outward face (Van Oosterom and Strackee)."""
    a, b, c = (p[None] - x[:, None] for p in (p0, p1, p2))
    la, lb, lc = (np.linalg.norm(v, axis=2) for v in (a, b, c))
    det = np.einsum("nfi,nfi->nf", a, np.cross(b, c))
    den = (la * lb * lc + np.einsum("nfi,nfi->nf", a, b) * lc
           + np.einsum("nfi,nfi->nf", a, c) * lb + np.einsum("nfi,nfi->nf", b, c) * la)
    return 2.0 * np.arctan2(det, den)
