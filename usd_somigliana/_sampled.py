"""Compressed leaves computed from a sample of their entries (Somigliana and Green kinds).

A leaf's rows are sums of each cage face's own terms (its three corners' vertex terms and
its face terms; :func:`usd_somigliana._kernels3d.somigliana_face_terms`). The terms of a face
far from the leaf, compared with the leaf's size, are smooth over the leaf, so the terms of
the far faces of one column group have low numerical rank, and a few of their columns (a
skeleton) give the others. This module builds a leaf so (docs/theory.md section 9):

1. faces nearer the leaf's box than :data:`NEAR` leaf radii are *near*: their terms are
   computed for every point;
2. the terms of all faces are computed for a sample of the leaf's points (one per
   :data:`STRATUM`-point kd cell, and the leaf's outermost points along 13 directions); per
   kd cell of :data:`SKELETON_FACES` faces, a column-pivoted QR of a sketch of the sampled
   far terms gives the skeleton columns and the interpolation of the others from them, down
   to :data:`SKELETON_SHARE` x the block threshold; a cell whose sampled rank comes within
   :data:`SAMPLE_MARGIN` of the sample's size is made near;
3. the faces that hold a skeleton column (few: a column is one face's) are computed for
   every point, with the near ones, in one kernel call on that sub-mesh;
4. each block of the layout (a vertex group or a face group) is the sum of its exact near
   part and the interpolated far parts; that sum, held as factors, is recompressed to its
   truncated SVD (or stored dense, as a full leaf would);
5. the result is checked like a full leaf, against the probe motions, on the sampled points
   (their exact rows summed from their terms) and a second, disjoint sample of one point of
   every other cell (its rows computed by the kernel).

A leaf that fails the check (or is too small to gain) is computed whole instead.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sl
import scipy.sparse as sp

from ._compressed_kernels import sum_terms

#: Kinds whose rows are sums of per-face terms the kernels give for any subset of the faces.
KINDS = ("somigliana", "green")

#: A face is near a leaf when its centroid is closer than (its radius + NEAR leaf radii) to
#: the leaf's box centre.
NEAR = 3.0

#: Points per stratum: the sample takes one point of every kd cell of at most this many.
STRATUM = 16

#: Faces whose far terms share one skeleton at most (a kd cell of the face centroids).
SKELETON_FACES = 64

#: Skeleton columns are kept down to this share of the block threshold (measured: at 0.1 the
#: points outside the sample had errors 4-5 times the threshold; at 0.001 the errors are
#: the truncation's).
SKELETON_SHARE = 0.001

#: Rows of the Gaussian sketches beyond the rank expected (the last leaf's); a sketch whose
#: rank comes within half of this of its size is redone larger.
SKETCH_EXTRA = 10

#: A group whose sampled rank reaches the sample's size less this is computed whole.
SAMPLE_MARGIN = 8

#: Leaves with more than this share of the faces near are computed whole (measured per
#: leaf of 1,024 points in a 1,000-face cage: near shares of 0.06-0.09 built 1.1-1.8x faster
#: from samples, 0.12-0.18 about as fast, 0.36-0.66 1.0-3x slower).
NEAR_SHARE = 0.15

#: Leaves with fewer points are computed whole (the samples would be most of them).
MIN_POINTS = 256


#: 13 directions (axes, face and body diagonals): a leaf's points furthest along each, both
#: ways, join the sample (the interpolation is worst at the leaf's rim).
_DIRECTIONS = np.array([d for d in np.ndindex(3, 3, 3) if d > (1, 1, 1)], dtype=float) - 1.0


class SampledLeaves:
    """What building leaves from samples needs for one cage (made once per cage)."""

    def __init__(self, entry, cage, geometry, groups, nv: int, nf: int, lock):
        self.entry, self.cage, self.geometry, self.lock = entry, cage, geometry, lock
        self.groups, self.nv, self.nf = groups, nv, nf
        F, V = cage.n_faces, cage.n_vertices
        self.per_face = 3 * nv + nf
        corners = cage.points[cage.faces]                                  # (F, 3, 3)
        self.centroids = corners.mean(axis=1)
        self.radii = np.linalg.norm(corners - self.centroids[:, None], axis=2).max(axis=1)
        # term t of all faces' terms (corner (f, j, c) at nv (3 f + j) + c, then face (f, c)
        # at 3 nv F + nf f + c) adds to binding column assemble[t]
        corner_cols = (nv * cage.faces[..., None] + np.arange(nv)).reshape(-1)
        face_cols = (nv * V + nf * np.arange(F)[:, None] + np.arange(nf)).reshape(-1)
        self.assemble = np.concatenate([corner_cols, face_cols]).astype(np.int64)
        # the faces whose far terms share one skeleton: kd cells of the face centroids
        from .compression import _kd_leaves

        self.face_groups = list(enumerate(np.sort(c) for c in
                                          _kd_leaves(self.centroids, SKELETON_FACES)))
        self.n_terms = self.per_face * F
        self.width = nv * V + nf * F

    def terms_of(self, faces: np.ndarray) -> np.ndarray:
        """Global term indices of the kernel's term columns for sorted ``faces``."""
        nv, nf, F = self.nv, self.nf, self.cage.n_faces
        corner = (nv * (3 * faces[:, None] + np.arange(3)))[..., None] + np.arange(nv)
        face = 3 * nv * F + nf * faces[:, None] + np.arange(nf)
        return np.concatenate([corner.reshape(-1), face.reshape(-1)])

    def face_of(self, terms: np.ndarray) -> np.ndarray:
        """The face each global term index belongs to."""
        corner_end = 3 * self.nv * self.cage.n_faces
        return np.where(terms < corner_end, terms // (3 * self.nv),
                        (terms - corner_end) // max(self.nf, 1))

    def compute_terms(self, x: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """(m, per_face len(faces)) terms of sorted ``faces`` at ``x`` (terms_of order)."""
        from . import _kernels3d as k3

        n = len(faces)
        if self.entry.name == "somigliana":
            out = np.empty((len(x), 37 * n))
            with self.lock:
                k3.somigliana_face_terms(self.cage, self.geometry, x, faces, out)
            return out
        phi, psi = np.empty((len(x), 3 * n)), np.empty((len(x), n))
        with self.lock:
            k3.green_face_terms(self.cage, self.geometry, x, faces, phi, psi)
        return np.hstack([phi, psi])

    def samples(self, x: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
        """Two disjoint samples of the leaf's points (sorted indices): one point of every kd
        cell of at most STRATUM points with the leaf's outermost points along
        ``_DIRECTIONS``, and a second point of every other cell."""
        from .compression import _kd_leaves

        first, second = [], []
        for c, cell in enumerate(_kd_leaves(x, STRATUM)):
            pick = rng.permutation(cell)
            first.append(pick[0])
            if c % 2 == 0 and len(pick) > 1:
                second.append(pick[1])
        reach = (x - x.mean(axis=0)) @ _DIRECTIONS.T          # the leaf's outermost points
        outer = np.unique(np.concatenate([reach.argmax(axis=0), reach.argmin(axis=0)]))
        first = np.union1d(first, outer)
        return first, np.setdiff1d(second, first)

    def leaf(self, x, rng, threshold_scale: float, probes, allowed: float, dtype, low_rank,
             guesses: dict, refinements: int):
        """The blocks ``[(group, U or dense block, Vt or None)]`` of the leaf at ``x``, or
        None when they fail the check even at the last of ``refinements`` ten times smaller
        truncations (the caller then computes the leaf whole). ``probes[g]`` are the probe
        coefficients of group g's columns and ``allowed`` the check's bound on their
        product errors; the block threshold is ``threshold_scale`` x the samples' largest
        entry. ``guesses`` carries ranks from leaf to leaf of a batch."""
        m, groups = len(x), self.groups
        if m < MIN_POINTS:
            return None
        lo, hi = x.min(axis=0), x.max(axis=0)
        centre, radius = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
        near = (np.linalg.norm(self.centroids - centre, axis=1) - self.radii
                < NEAR * radius)
        if near.mean() > NEAR_SHARE:
            return None
        first, second = self.samples(x, rng)
        sampled = np.concatenate([first, second])
        terms = self.compute_terms(x[first], np.arange(self.cage.n_faces))
        exact = np.empty((len(sampled), self.width))         # the sampled points' rows
        sum_terms(terms, self.assemble, exact[:len(first)])
        with self.lock:
            self.entry.rows(self.cage, self.geometry, x[second], exact[len(first):])
        threshold = threshold_scale * (float(np.abs(exact).max(initial=0.0)) or 1.0)
        skeletons = []                                       # (terms J, terms idx, P)
        for g, faces in self.face_groups:
            far = faces[~near[faces]]
            if len(far) == 0:
                continue
            idx = self.terms_of(far)
            J, P = _skeleton(terms[:, idx], SKELETON_SHARE * threshold, rng,
                             guesses.get(g, 16))
            if J is None:
                near[far] = True
                continue
            guesses[g] = len(J)
            skeletons.append((idx[J], idx, P))
        del terms
        near_faces = np.flatnonzero(near)
        needed = np.unique(np.concatenate([near_faces] + [self.face_of(J)
                                                           for J, _, _ in skeletons]))
        values = self.compute_terms(x, needed)
        column = np.full(self.n_terms, -1, dtype=np.int64)
        held = self.terms_of(needed)
        column[held] = np.arange(len(held))
        # pieces of the rows, (U (m, k), binding columns (w,), W (k, w) or None for the
        # identity): the rows are about the sum of U W
        pieces = []
        near_terms = self.terms_of(near_faces)
        if len(near_terms):
            uniq, inverse = np.unique(self.assemble[near_terms], return_inverse=True)
            pieces.append((np.asarray(values[:, column[near_terms]]
                                      @ _summing(inverse, len(uniq))), uniq, None))
        for J, idx, P in skeletons:
            uniq, inverse = np.unique(self.assemble[idx], return_inverse=True)
            pieces.append((values[:, column[J]], uniq,
                           np.asarray(P @ _summing(inverse, len(uniq)))))
        del values
        parts = _group_parts(pieces, groups, self.width)
        del pieces
        target = sum(exact[:, cols] @ p for cols, p in zip(groups, probes, strict=True))
        cache: dict = {}
        for _ in range(refinements + 1):
            stored, approx = [], np.zeros_like(target)
            for g, (us, ws) in enumerate(parts):
                cols = groups[g]
                block = _recompress(us, ws, m, len(cols), threshold, rng, low_rank,
                                    guesses.get(-1 - g, 16), cache, g)
                if block[1] is None:
                    guesses[-1 - g] = min(block[0].shape)
                    stored.append((g, block[0].astype(dtype), None))
                    approx += block[0][sampled] @ probes[g]
                else:
                    guesses[-1 - g] = block[0].shape[1]
                    U, Vt = (y.astype(dtype) for y in block)
                    stored.append((g, U, Vt))
                    approx += U[sampled].astype(np.float64) @ (Vt.astype(np.float64)
                                                               @ probes[g])
            if np.abs(approx - target).max(initial=0.0) <= allowed:
                return stored
            threshold /= 10.0
        return None


def _summing(inverse: np.ndarray, n: int):
    """The (len(inverse), n) 0/1 matrix that adds column i into column inverse[i]."""
    return sp.csr_matrix((np.ones(len(inverse)), (np.arange(len(inverse)), inverse)),
                         shape=(len(inverse), n))


def _group_parts(pieces: list, groups: list, width: int) -> list:
    """Per column group, the factors (lists of U (m, k) and W (k, group width)) whose
    products sum to the group's block."""
    where = np.full(width, -1, dtype=np.int64)
    parts = []
    for cols in groups:
        where[cols] = np.arange(len(cols))
        us, ws = [], []
        for U, pcols, W in pieces:
            pos = where[pcols]
            inside = pos >= 0
            if not inside.any():
                continue
            if W is None:
                Wg = np.zeros((int(inside.sum()), len(cols)))
                Wg[np.arange(len(Wg)), pos[inside]] = 1.0
                us.append(U[:, inside])
            else:
                Wg = np.zeros((W.shape[0], len(cols)))
                Wg[:, pos[inside]] = W[:, inside]
                us.append(U)
            ws.append(Wg)
        where[cols] = -1
        parts.append((us, ws))
    return parts


def _skeleton(sample: np.ndarray, threshold: float, rng, guess: int):
    """(columns J, P (k, n)) with sample ~ sample[:, J] @ P, keeping pivots above
    ``threshold``: a column-pivoted QR of a Gaussian sketch of the sample's rows (guess +
    SKETCH_EXTRA of them, all where that does not reveal the rank), or (None, None) when
    even the whole sample's rank comes within SAMPLE_MARGIN of its size."""
    s, n = sample.shape
    rows = min(s, guess + SKETCH_EXTRA)
    while True:
        if rows < s:
            sketch = (rng.standard_normal((rows, s)) / np.sqrt(rows)) @ sample
        else:
            sketch = sample
        R, piv = sl.qr(sketch, mode="r", pivoting=True, check_finite=False)
        k = int(np.sum(np.abs(np.diag(R)) > threshold))
        if rows == s:
            if k > s - SAMPLE_MARGIN:
                return None, None
            break
        if k <= rows - SKETCH_EXTRA // 2:
            break
        rows = s
    P = np.zeros((k, n))
    P[:, piv[:k]] = np.eye(k)
    if 0 < k < n:
        P[:, piv[k:]] = sl.solve_triangular(R[:k, :k], R[:k, k:n], check_finite=False)
    return piv[:k], P


def _recompress(us: list, ws: list, m: int, width: int, threshold: float, rng, low_rank,
                guess: int, cache: dict, key) -> tuple:
    """(U, Vt) of the truncated SVD of sum U_i W_i, or (dense block, None) where that is not
    smaller. Wide sums go through a randomized range finder of guess + SKETCH_EXTRA samples
    (doubled until the singular values fall below the threshold), on the factors.
    ``cache[key]`` keeps the decomposition for a later call with a smaller threshold."""
    from .compression import _truncation

    if not us:
        return np.zeros((m, 0)), np.zeros((0, width))
    limit = (m * width) // (m + width)
    held = cache.get(key)
    if held is not None:
        if held[0] is None:                          # a dense block stays dense
            return held[1], None
        out = _truncation(held, threshold, limit)
        if out is not None:
            return _dense_where(out, us, ws, cache, key)
    U, W = np.hstack(us), np.vstack(ws)
    K = U.shape[1]
    if K >= width:                                   # as wide as the block: build it
        dense = U @ W
        low = low_rank(dense, threshold, rng, min(limit, guess))
        if low is None:
            cache[key] = (None, dense, None, None, True)
            return dense, None
        return low
    sample = min(K, max(16, guess + SKETCH_EXTRA))
    while True:
        if sample >= K:
            Q, R = np.linalg.qr(U)
            Ub, s, Vt = np.linalg.svd(R @ W, full_matrices=False)
        else:
            Q, _ = np.linalg.qr(U @ (W @ rng.standard_normal((width, sample))))
            Ub, s, Vt = np.linalg.svd((Q.T @ U) @ W, full_matrices=False)
        svd = (Q, Ub, s, Vt, sample >= K)
        out = _truncation(svd, threshold, limit)
        if out is not None:
            break
        sample = min(K, 2 * sample)
    cache[key] = svd
    return _dense_where(out, us, ws, cache, key)


def _dense_where(out, us: list, ws: list, cache: dict, key) -> tuple:
    """The truncation ``out``, or the dense block (kept in the cache) where it is _DENSE."""
    from .compression import _DENSE

    if out is not _DENSE:
        return out
    dense = np.hstack(us) @ np.vstack(ws)
    cache[key] = (None, dense, None, None, True)
    return dense, None
