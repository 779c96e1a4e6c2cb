"""The probe motions of a compression's a-posteriori check and their coefficients."""

from __future__ import annotations

import hashlib

import numpy as np

from ..deformation.cage_motion import frame_quantities, green_face_terms
from ..deformation.evaluation import coefficient_matrix


def probe_motions(cage) -> np.ndarray:
    """(5, V, 3) cage motions: 90-degree bend, 90-degree twist, 2x stretch, all three at
    once, and a similarity (rotation, 1.5x scale, translation)."""
    v = cage.points
    c = v.mean(axis=0)
    axis = int(np.argmax(np.ptp(v, axis=0)))
    a, b = [i for i in range(3) if i != axis]
    z = (v[:, axis] - v[:, axis].min()) / max(np.ptp(v[:, axis]), 1e-300)

    def move(bend, twist, stretch):
        w = v - c
        t = twist * z
        ct, st = np.cos(t), np.sin(t)
        w[:, a], w[:, b] = ct * w[:, a] - st * w[:, b], st * w[:, a] + ct * w[:, b]
        w[:, axis] *= 1.0 + (stretch - 1.0) * z
        t = bend * z
        cb, sb = np.cos(t), np.sin(t)
        w[:, b], w[:, axis] = cb * w[:, b] - sb * w[:, axis], sb * w[:, b] + cb * w[:, axis]
        return w + c

    q = np.pi / 2
    rot = np.array([[0.36, -0.48, 0.8], [0.8, 0.6, 0.0], [-0.48, 0.64, 0.6]])
    similar = 1.5 * (v - c) @ rot.T + c + 0.3 * np.ptp(v, axis=0)
    return np.stack([move(q, 0, 1), move(0, q, 1), move(0, 0, 2), move(q, q, 2), similar])


def probe_variants(kind: str, cage):
    """Yield (B, k) float64 coefficients of the probe motions: per variant and motion
    (Somigliana; one motion at a time holds a fifth of what all five do: the local
    variants peaked at 0.57 GB in a 20,480-face cage) or all at once (the others). Each
    column is scaled to the displacement a unit error in it makes (points-space columns
    x 1; for the local Somigliana variant the 3x3 system's columns x the cage's extent,
    and all x 2, a bound of ||M^-1||)."""
    frames = probe_motions(cage)
    extent = float(np.ptp(cage.points, axis=0).max())
    if kind == "somigliana":
        for nu in (0.0, 0.45):
            for blend in (0.0, 1.0):
                for bulge in (0.0, 2.0):
                    for frame in frames:         # one at a time: a fifth of the memory
                        one = frame[None]
                        fq = frame_quantities(cage, one, poisson_ratio=nu, bulge=bulge,
                                              blend=blend)
                        C = coefficient_matrix(cage, one, fq, nu)
                        if C.shape[1] == 12:
                            C[:, :9] *= extent
                            C *= 2.0
                        yield C
        return
    center = frames.mean(axis=1)
    vertex = frames - center[:, None, :]                              # (f, V, 3)
    parts = [vertex]
    if kind == "green":
        normals, stretch = green_face_terms(cage, frames)
        parts.append(stretch[..., None] * normals)                    # (f, F, 3)
    stacked = np.concatenate(parts, axis=1)                           # (f, V [+ F], 3)
    yield stacked.transpose(1, 0, 2).reshape(stacked.shape[1], -1)


#: Storage of the probe coefficients. The check multiplies both the exact rows and the
#: stored factors by them in float64, so their rounding only moves the probe motions by
#: 6e-8 of themselves; float32 halves the one array of the check that grows with the cage
#: alone (B x Q: 195 MB for Somigliana in a 20,480-face cage, Q = 198).
PROBE_DTYPE = np.float32


def probe_coefficients(kind: str, cage, groups: list) -> list[np.ndarray]:
    """Per column group, the (n_g, Q) :data:`PROBE_DTYPE` coefficients of the probe motions
    at its columns (:func:`probe_variants`). Columns that repeat (variants that share them:
    102 of 300 for Somigliana) are kept once, in the order they first come: the check takes
    the largest error over them. Repeats are found by a 128-bit hash of each float64 column
    (-0.0 taken as 0.0), not by sorting the (B, 300) matrix, whose sort and copies grow
    with the cage (``numpy.unique(axis=1)`` was most of the probes' time and memory in a
    20,480-face cage)."""
    seen, kept = set(), []
    for C in probe_variants(kind, cage):
        for j in range(C.shape[1]):
            column = C[:, j] + 0.0
            key = hashlib.blake2b(column.tobytes(), digest_size=16).digest()
            if key not in seen:
                seen.add(key)
                kept.append(column.astype(PROBE_DTYPE))
        del C
    out = [np.empty((len(cols), len(kept)), dtype=PROBE_DTYPE) for cols in groups]
    for q, column in enumerate(kept):
        for cols, block in zip(groups, out):
            block[:, q] = column[cols]
        kept[q] = None                   # each column freed once copied out
    return out
