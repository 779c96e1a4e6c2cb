"""The row kernels of each kind: a binding's float64 rows in the stored layout, and the
per-face terms the sampled compression sums (the compiled kernels load on first use).

Each is an entry of the kinds table (:mod:`usd_somigliana.kinds`): ``rows(cage, geometry,
points, out)`` writes the (m, B) rows of ``points`` into ``out``; ``face_terms(cage,
geometry, points, faces)`` returns the (m, T len(faces)) terms of sorted ``faces`` (their
three corners' vertex terms, then their face terms, T per face), whose sums over the faces
of each column are the rows.
"""

from __future__ import annotations

import numpy as np


def somigliana_rows(cage, geo, points: np.ndarray, out: np.ndarray) -> None:
    """Write the (m, 10 V + 7 F) Somigliana rows of ``points`` into ``out`` (float64, or
    float32: computed in float64, rounded as stored)."""
    from ..kernels import lanes3d

    lanes3d.somigliana_chunk(cage, geo, points, out)


def green_rows(cage, geo, points: np.ndarray, out: np.ndarray) -> None:
    """Write the (m, V + F) float64 Green rows (phi then psi) of ``points`` into ``out``."""
    from ..kernels import rows3d as k3

    V = cage.n_vertices
    phi, psi = np.empty((len(points), V)), np.empty((len(points), cage.n_faces))
    k3.green_chunk(cage, geo, points, phi, psi)
    out[:, :V], out[:, V:] = phi, psi


def mean_value_rows(cage, geo, points: np.ndarray, out: np.ndarray) -> None:
    """Write the (m, V) float64 mean value rows of ``points`` into ``out``."""
    from ..kernels import mean_value

    mean_value.mean_value_chunk_3d(cage.points, cage.faces, points, out)



def somigliana_face_terms(cage, geo, points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m, 37 len(faces)) Somigliana terms of sorted ``faces`` at ``points`` (3 corners x
    10 vertex fields, then 7 face fields, per face)."""
    from ..kernels import lanes3d

    out = np.empty((len(points), 37 * len(faces)))
    lanes3d.somigliana_face_terms(cage, geo, points, faces, out)
    return out


def green_face_terms(cage, geo, points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m, 4 len(faces)) Green terms of sorted ``faces`` at ``points`` (3 corners' phi
    terms of all faces, then each face's psi)."""
    from ..kernels import rows3d as k3

    n = len(faces)
    phi, psi = np.empty((len(points), 3 * n)), np.empty((len(points), n))
    k3.green_face_terms(cage, geo, points, faces, phi, psi)
    return np.hstack([phi, psi])
