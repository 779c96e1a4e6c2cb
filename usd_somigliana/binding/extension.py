"""Points outside, on, or in an overlap of the cage: anchored inside and carried by their face.

The boundary integrals reproduce w(x) f(x) for a linear field, with w the winding number of
the cage around x (docs/theory.md section 10): 1 inside, 0 outside, 2 in an overlap of a
self-intersecting cage, a fraction on the cage. So the coordinates only describe points
strictly inside. Every other point x is extended (``outside="extend"``):

- its anchor a is the closest point q of the cage surface moved by a tiny step
  (:data:`ANCHOR_STEP` of the cage size) along the normal of the face that holds q, inward
  for points outside or on the cage, outward through the nearest sheet for points in an
  overlap, so that a has winding number 1; the binding stores the coordinates of a;
- at every frame, x~ = f(a) + G_k (x - a), with f the deformation of the inside and G_k the
  deformation gradient of the anchor face k, extended to its normal with the face's uniform
  stretch: G_k = [e1 e2 lambda n][E1 E2 n0]^-1 (deformed and rest edges from the face's first
  vertex, unit normals, lambda = sqrt(deformed area / rest area)).

At rest G_k = I and f(a) = a, so x comes back; a similarity sR of the cage gives G_k = sR and
f(a) = sR a + t, so x moves by the same similarity; f is continuous up to the surface and
G_k follows the local motion of the face, so points just inside and just outside move
together up to O(step); far points stay finite and follow the nearest face.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.mesh import triangle_normals

__all__ = ["ANCHOR_STEP", "OUTSIDE_MODES", "Extension", "anchor_points", "closest_points",
           "face_gradients", "overlapping_faces"]

#: The choices of ``outside=``.
OUTSIDE_MODES = ("error", "extend")

#: The anchor's step from the surface, relative to the cage size: the closed form is exact to
#: round-off there (1e-14 relative down to 1e-6 of the size), and the step bounds how far the
#: extension's seam across the surface can open.
ANCHOR_STEP = 1e-6

#: Category codes of extended points.
OUTSIDE, ON_CAGE, OVERLAP = 0, 1, 2


@dataclass
class Extension:
    """The points of a binding that are not strictly inside its cage.

    Attributes
    ----------
    index : (M,) int64 array
        Which points.
    face : (M,) int64 array
        The anchor face of each (the face of its closest cage point).
    offset : (M, 3) float64 array
        x - a, the point relative to its anchor, in rest world space.
    category : (M,) int8 array
        0 outside, 1 on the cage, 2 in an overlap (winding number 2 or more).
    distance : (M,) float64 array
        Distance to the cage surface.
    """

    index: np.ndarray
    face: np.ndarray
    offset: np.ndarray
    category: np.ndarray
    distance: np.ndarray

    @staticmethod
    def join(extensions: list, sizes: list) -> Extension | None:
        """The extension of bindings stacked in order (``sizes`` points each), or None."""
        parts = [(e, start) for e, start in zip(extensions, np.cumsum([0] + list(sizes[:-1])))
                 if e is not None]
        if not parts:
            return None
        return Extension(index=np.concatenate([e.index + start for e, start in parts]),
                         face=np.concatenate([e.face for e, _ in parts]),
                         offset=np.concatenate([e.offset for e, _ in parts]),
                         category=np.concatenate([e.category for e, _ in parts]),
                         distance=np.concatenate([e.distance for e, _ in parts]))

    def summary(self, size: float) -> dict:
        """Counts per category and the farthest distance relative to ``size``."""
        return {"outside": int(np.count_nonzero(self.category == OUTSIDE)),
                "onCage": int(np.count_nonzero(self.category == ON_CAGE)),
                "overlap": int(np.count_nonzero(self.category == OVERLAP)),
                "farthest": float(self.distance.max() / size) if self.distance.size else 0.0}


def closest_points(points: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest points of triangles to points, and which triangle (every pair is considered;
    :func:`usd_somigliana.kernels.closest.closest_on_triangles`).

    Parameters
    ----------
    points : (M, 3) float array
    triangles : (F, 3, 3) float array

    Returns
    -------
    closest : (M, 3) float64 array
    face : (M,) int64 array
        The first triangle at the least distance.
    """
    from ..kernels.closest import closest_on_triangles

    pts = np.ascontiguousarray(points, dtype=np.float64)
    tri = np.ascontiguousarray(triangles, dtype=np.float64)
    best = np.empty((len(pts), 3))
    face = np.empty(len(pts), np.int64)
    if len(pts) and len(tri):
        closest_on_triangles(pts, tri, tri.min(axis=1), tri.max(axis=1), best, face)
    return best, face


def anchor_points(cage, geo, points: np.ndarray, winding: np.ndarray, on_cage: np.ndarray,
                  inside_tolerance: float):
    """Anchors for the points not strictly inside, and their :class:`Extension`.

    Returns
    -------
    evaluated : (N, 3) float64 array
        The points with the extended ones replaced by their anchors (all strictly inside).
    extension : Extension or None
        None when every point is strictly inside.

    Raises
    ------
    ValueError
        If no anchor with winding number 1 is found next to a point's closest face (a cage
        folded on itself at that spot); the message gives the point and the face.
    """
    from ..kernels import rows3d as k3

    bad = on_cage | (np.abs(winding - 1.0) >= inside_tolerance)
    index = np.flatnonzero(bad)
    if not index.size:
        return points, None
    x = points[index]
    category = np.where(on_cage[index], ON_CAGE,
                        np.where(winding[index] > 1.5, OVERLAP, OUTSIDE)).astype(np.int8)
    q, face = closest_points(x, cage.points[cage.faces])
    n = cage.normals[face]
    step = ANCHOR_STEP * cage.size
    # The direction from a point to its closest surface point lies in the surface's normal
    # cone there (at faces, edges and vertices alike): one step further crosses into the
    # region beyond, which is inside for points outside and the once-covered side of the
    # nearest sheet for points in an overlap. Points on the cage step along the face's
    # inward normal; a step that still lands off winding 1 tries the face's normals, then
    # towards the face's centre.
    gap = q - x
    length = np.linalg.norm(gap, axis=1)
    away = np.where((length > 0.01 * step)[:, None], gap / np.maximum(length, 1e-300)[:, None],
                    -n)
    centre = cage.points[cage.faces[face]].mean(axis=1)
    towards = centre - q
    towards /= np.maximum(np.linalg.norm(towards, axis=1), 1e-300)[:, None]
    tries = [away, -n, n, towards - n, towards + n]
    anchors = np.empty_like(q)
    pending = np.arange(len(x))
    for direction in tries:
        anchors[pending] = q[pending] + step * direction[pending]
        w, on = k3.classify(cage, geo, anchors[pending])
        pending = pending[on | (np.abs(w - 1.0) >= inside_tolerance)]
        if not pending.size:
            break
    if pending.size:
        j = int(pending[0])
        raise ValueError(f"point {int(index[j])} cannot be anchored inside the cage: the "
                         f"cage is folded on itself at face {int(face[j])} (no side of it "
                         f"has winding number 1)")
    evaluated = points.copy()
    evaluated[index] = anchors
    return evaluated, Extension(index=index, face=face, offset=x - anchors, category=category,
                                distance=np.linalg.norm(x - q, axis=1))


def face_gradients(cage, frames: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(f, k, 3, 3) deformation gradients [e1 e2 lambda n][E1 E2 n0]^-1 of some faces."""
    f = cage.faces[faces]
    e1 = frames[:, f[:, 1]] - frames[:, f[:, 0]]
    e2 = frames[:, f[:, 2]] - frames[:, f[:, 0]]
    n, dbl = triangle_normals(e1, e2)
    lam = np.sqrt(dbl / (2.0 * cage.areas[faces]))
    G = np.stack([e1, e2, lam[..., None] * n], axis=-1)
    return G @ cage.rest_frame_inverse[faces]


def overlapping_faces(cage) -> np.ndarray:
    """Faces of a self-intersecting cage that lie (at least partly) inside another part of it.

    On a cage that does not intersect itself, every point of a face has winding number 1 just
    inside it and 0 just outside (a step of :data:`ANCHOR_STEP` of the cage size along the
    normal). Seven points of each face are probed (its centroid, and points near its corners
    and its edges' midpoints); a face with more inside or anything outside at any of them
    lies inside another part of the cage: the parts overlap there.

    Returns
    -------
    (k,) int64 array
        The faces, in index order.
    """
    from ..kernels import rows3d as k3

    bary = np.array([[1, 1, 1], [8, 1, 1], [1, 8, 1], [1, 1, 8], [4.5, 4.5, 1],
                     [1, 4.5, 4.5], [4.5, 1, 4.5]], float)
    bary /= bary.sum(axis=1, keepdims=True)
    samples = np.einsum("sj,fja->fsa", bary, cage.points[cage.faces])        # (F, 7, 3)
    step = (ANCHOR_STEP * cage.size * cage.normals)[:, None, :]
    geo = k3.face_geometry(cage)
    inner, _ = k3.classify(cage, geo, (samples - step).reshape(-1, 3))
    outer, _ = k3.classify(cage, geo, (samples + step).reshape(-1, 3))
    bad = (inner.reshape(-1, 7) > 1.5) | (outer.reshape(-1, 7) > 0.5)
    return np.flatnonzero(bad.any(axis=1)).astype(np.int64)
