"""Compressed leaves computed from a sample of their entries (Somigliana and Green kinds).

A leaf's rows are sums of each cage face's own terms (its three corners' vertex terms and
its face terms; :func:`usd_somigliana.kernels.lanes3d.somigliana_face_terms`). The terms of a
face far from the leaf, compared with the leaf's size, are smooth over the leaf, and the
far terms of all faces span nearly the same few functions of the point there: a few far
faces' terms span them all, and their values at a few well-chosen points determine them
everywhere. This module builds a leaf so (docs/theory.md section 9):

1. faces nearer the leaf's box than :data:`NEAR` leaf radii are *near*: their terms are
   computed for every point and added into their binding columns, exact;
2. per kd cell of :data:`PROXY_CELL_FACES` face centroids, the :data:`PROXIES` far faces
   nearest the leaf are *proxies*: their terms are computed for every point too (in the
   same kernel call), and their truncated SVD, down to :data:`BASIS_SHARE` x the block
   threshold, is the leaf's far basis Q (m, r);
3. the points where Q is best determined (a row-pivoted QR of Q, r of them) and
   :data:`FIT_EXTRA` x r more at random are the *fit points*: their exact rows are
   computed, and the far part of every binding column is the least-squares fit of Q to
   its values there (exact rows less the near part): far ~ Q C;
4. each block of the layout (a vertex group or a face group) is the sum of its near part
   and Q C restricted to its columns; that sum, held as factors, is recompressed to its
   truncated SVD (or stored dense, as a full leaf would);
5. the result is checked like a full leaf, against the probe motions, on the fit points
   and on a second, disjoint sample (one point of every other :data:`STRATUM`-point kd
   cell and the leaf's outermost points along 13 directions), whose exact rows are
   computed first (they also set the threshold's scale).

A leaf that fails the check (or is too small to gain) is computed whole instead.
"""

from __future__ import annotations

import numpy as np

from .leaves import MIN_POINTS, face_spheres, from_samples, kd_leaves, near_faces
from .low_rank import DENSE, checked_blocks, doubling, low_rank, range_basis, remember, truncation

#: Points per stratum of the check sample: one point of every other kd cell of at most
#: this many.
STRATUM = 16

#: Faces per kd cell of the face centroids, each of which gives the leaf PROXIES far faces.
PROXY_CELL_FACES = 64

#: Far faces per cell whose terms span the leaf's far basis (the nearest to the leaf).
#: Measured on 5 leaves of 1,024 points in a 1,000-face cage, at the BASIS_SHARE below:
#: the basis of 1 per cell held every far term within 0.002 x the block threshold, and the
#: fit from it within 0.0042 x; 2 per cell within 0.0035 x, at a fifth more time per leaf.
PROXIES = 1

#: Proxies at least, in all: cages of fewer than MIN_PROXIES x PROXY_CELL_FACES faces take
#: more than PROXIES per cell (measured in a 252-face cage: 4 proxies and 16 gave the same
#: errors).
MIN_PROXIES = 8

#: The far basis keeps singular values down to this share of the block threshold.
BASIS_SHARE = 1e-4

#: Fit points beyond the basis' rank, as a share of it (picked at random).
FIT_EXTRA = 0.5

#: Rows of the Gaussian samples of the range finders beyond the rank expected (the last
#: leaf's).
SKETCH_EXTRA = 10

#: 13 directions (axes, face and body diagonals): a leaf's points furthest along each, both
#: ways, join the check sample (a fit is worst at the leaf's rim).
_DIRECTIONS = np.array([d for d in np.ndindex(3, 3, 3) if d > (1, 1, 1)], dtype=float) - 1.0


class SampledLeaves:
    """What building leaves from samples needs for one cage (made once per cage)."""

    def __init__(self, entry, cage, geometry, groups, nv: int, nf: int, lock):
        self.entry, self.cage, self.geometry, self.lock = entry, cage, geometry, lock
        self.groups, self.nv, self.nf = groups, nv, nf
        F, V = cage.n_faces, cage.n_vertices
        self.per_face = 3 * nv + nf
        self.centroids, self.radii = face_spheres(cage)
        # term t of all faces' terms (corner (f, j, c) at nv (3 f + j) + c, then face (f, c)
        # at 3 nv F + nf f + c) adds to binding column assemble[t]
        corner_cols = (nv * cage.faces[..., None] + np.arange(nv)).reshape(-1)
        face_cols = (nv * V + nf * np.arange(F)[:, None] + np.arange(nf)).reshape(-1)
        self.assemble = np.concatenate([corner_cols, face_cols]).astype(np.int64)
        # the cells that each give the leaf its proxies: kd cells of the face centroids
        self.face_cells = [np.sort(c) for c in kd_leaves(self.centroids, PROXY_CELL_FACES)]
        self.n_terms = self.per_face * F
        self.width = nv * V + nf * F

    def terms_of(self, faces: np.ndarray) -> np.ndarray:
        """Global term indices of the kernel's term columns for sorted ``faces``."""
        nv, nf, F = self.nv, self.nf, self.cage.n_faces
        corner = (nv * (3 * faces[:, None] + np.arange(3)))[..., None] + np.arange(nv)
        face = 3 * nv * F + nf * faces[:, None] + np.arange(nf)
        return np.concatenate([corner.reshape(-1), face.reshape(-1)])

    def compute_terms(self, x: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """(m, per_face len(faces)) terms of sorted ``faces`` at ``x`` (terms_of order)."""
        with self.lock:
            return self.entry.face_terms(self.cage, self.geometry, x, faces)

    def check_sample(self, x: np.ndarray, rng) -> np.ndarray:
        """Sorted indices of the check sample: one point of every other kd cell of at most
        STRATUM points, and the leaf's outermost points along ``_DIRECTIONS``."""
        picks = [rng.choice(cell) for c, cell in enumerate(kd_leaves(x, STRATUM))
                 if c % 2 == 0]
        reach = (x - x.mean(axis=0)) @ _DIRECTIONS.T
        outer = np.concatenate([reach.argmax(axis=0), reach.argmin(axis=0)])
        return np.union1d(np.asarray(picks, dtype=np.int64), outer)

    def rows(self, x: np.ndarray) -> np.ndarray:
        """(len(x), B) exact binding rows at ``x``."""
        out = np.empty((len(x), self.width))
        with self.lock:
            self.entry.rows(self.cage, self.geometry, x, out)
        return out

    def near(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:func:`near_faces` of the leaf at ``x``."""
        return near_faces(self.centroids, self.radii, x)

    def proxies(self, near: np.ndarray, gap: np.ndarray) -> np.ndarray:
        """Sorted proxy faces: per face cell, its PROXIES far faces of smallest gap (more
        per cell where the cells are fewer than MIN_PROXIES)."""
        per_cell = max(PROXIES, -(-MIN_PROXIES // len(self.face_cells)))
        return np.unique(np.concatenate(
            [cell[~near[cell]][np.argsort(gap[cell][~near[cell]], kind="stable")[:per_cell]]
             for cell in self.face_cells]))

    @staticmethod
    def fit_points(Q: np.ndarray, check: np.ndarray, rng) -> np.ndarray:
        """Sorted fit points of the far basis Q (m, r): the r rows a row-pivoted QR of Q
        picks (where Q is best determined) and FIT_EXTRA x r more at random, not from
        ``check`` (a pivot may be a check point)."""
        m, r = Q.shape
        import scipy.linalg as sl  # loaded on first use, as the kernels are

        pivots = sl.qr(Q.T, mode="r", pivoting=True, check_finite=False)[1][:r]
        chosen = np.zeros(m, dtype=bool)
        chosen[pivots] = True
        chosen[check] = True
        rest = np.flatnonzero(~chosen)
        extra = rng.choice(rest, size=min(len(rest), int(np.ceil(FIT_EXTRA * r))),
                           replace=False)
        return np.union1d(pivots, extra)

    def leaf(self, x, rng, threshold_scale: float, probes, allowed: float, dtype,
             guesses: dict, refinements: int):
        """The blocks ``[(group, U or dense block, Vt or None)]`` of the leaf at ``x``, or
        None when they fail the check even at the last of ``refinements`` ten times smaller
        truncations (the caller then computes the leaf whole). ``probes[g]`` are the probe
        coefficients of group g's columns and ``allowed`` the check's bound on their
        product errors; the block threshold is ``threshold_scale`` x the largest entry seen
        (the check sample's rows and the near part). ``guesses`` carries ranks from leaf to
        leaf of a batch."""
        m, groups = len(x), self.groups
        if m < MIN_POINTS:
            return None
        near, gap = self.near(x)
        if not from_samples(m, float(near.mean())):
            return None
        check = self.check_sample(x, rng)
        exact_check = self.rows(x[check])
        near_faces = np.flatnonzero(near)
        proxies = self.proxies(near, gap)
        needed = np.union1d(near_faces, proxies)
        values = self.compute_terms(x, needed)
        column = np.full(self.n_terms, -1, dtype=np.int64)
        column[self.terms_of(needed)] = np.arange(values.shape[1])
        # the near faces' terms added into their binding columns: exact
        near_terms = self.terms_of(near_faces)
        near_cols, inverse = np.unique(self.assemble[near_terms], return_inverse=True)
        near_sum = np.empty((m, len(near_cols)))
        from ..kernels.compressed import add_columns

        add_columns(values, column[near_terms], inverse.astype(np.int64), near_sum)
        scale = max(float(np.abs(exact_check).max(initial=0.0)),
                    float(np.abs(near_sum).max(initial=0.0))) or 1.0
        threshold = threshold_scale * scale
        # the far basis: the proxies' terms, truncated
        Q = _basis(values[:, column[self.terms_of(proxies)]], BASIS_SHARE * threshold, rng,
                   guesses)
        del values
        # the fit points: where Q is best determined, and more at random; a check point
        # among them joins the fit (its row is computed already), the rest stay apart
        fit = self.fit_points(Q, check, rng)
        known = np.isin(check, fit)
        new = fit[~np.isin(fit, check)]
        exact = np.vstack([self.rows(x[new]), exact_check[known], exact_check[~known]])
        fit = np.concatenate([new, check[known]])
        sampled = np.concatenate([fit, check[~known]])
        del exact_check
        C = None
        if Q.shape[1]:
            far_fit = exact[:len(fit)].copy()
            far_fit[:, near_cols] -= near_sum[fit]
            C = _fit(Q[fit], far_fit)
            del far_fit
        target = sum(exact[:, cols] @ p for cols, p in zip(groups, probes, strict=True))
        where = np.full(self.width, -1, dtype=np.int64)
        parts = []
        for cols in groups:
            where[cols] = np.arange(len(cols))
            pos = where[near_cols]
            inside = pos >= 0
            where[cols] = -1
            near_g = (near_sum[:, inside], pos[inside]) if inside.any() else None
            parts.append((near_g, None if C is None else (Q, C[:, cols])))
        del near_sum
        cache: dict = {}
        ranks = guesses.setdefault("groups", [16] * len(groups))

        def block(g, threshold):
            return _recompress(*parts[g], m, len(groups[g]), threshold, rng, ranks[g], cache, g)

        return checked_blocks(block, len(groups), threshold, probes, sampled, target,
                               allowed, dtype, ranks, refinements)


def _fit(Q_fit: np.ndarray, values: np.ndarray) -> np.ndarray:
    """C (r, n): the least-squares fit Q_fit @ C ~ values of the far basis' rows at the fit
    points (a QR: the pivoted rows make it well posed)."""
    import scipy.linalg as sl

    Qf, Rf = np.linalg.qr(Q_fit)
    return sl.solve_triangular(Rf, Qf.T @ values, check_finite=False)


def _basis(P: np.ndarray, threshold: float, rng, guesses: dict) -> np.ndarray:
    """(m, r) orthonormal: the left singular vectors of P (m, n) above ``threshold``, by a
    randomized range finder of the last leaf's rank + SKETCH_EXTRA samples (doubled until
    the values fall below it; the whole P where that is as wide)."""
    n = P.shape[1]
    if n == 0:                                       # no proxy: an empty basis
        guesses["far"] = 0
        return np.zeros((P.shape[0], 0))
    for sample in doubling(max(16, guesses.get("far", 64) + SKETCH_EXTRA), n):
        if sample >= n:
            Q, R = np.linalg.qr(P)
            Ub, s, _ = np.linalg.svd(R, full_matrices=False)
        else:
            Q = range_basis(P.__matmul__, n, sample, rng)
            Ub, s, _ = np.linalg.svd(Q.T @ P, full_matrices=False)
        k = int(np.sum(s > threshold))
        if k < len(s) - 4:
            break
    guesses["far"] = k
    return Q @ Ub[:, :k]


def _recompress(near, far, m: int, width: int, threshold: float, rng, guess: int,
                cache: dict, key) -> tuple:
    """(U, Vt) of the truncated SVD of a block, or (dense block, None) where that is not
    smaller. The block is the sum of ``near`` = (N (m, a), positions (a,)), N's columns at
    those positions of the block's, and ``far`` = (Q (m, r) orthonormal, C (r, width)),
    either None. Both go through a randomized range finder of guess + SKETCH_EXTRA
    samples (doubled until the singular values fall below the threshold): on C for a far
    part alone, on the factors for a sum, or on the block built dense where the factors
    are as wide as it. ``cache[key]`` keeps the decomposition for a later call with a smaller
    threshold where it can serve it (None for a block stored dense, as
    :func:`usd_somigliana.compression.low_rank.low_rank` keeps it;
    :func:`usd_somigliana.compression.low_rank.remember`)."""
    limit = (m * width) // (m + width)

    def build():
        dense = np.zeros((m, width)) if far is None else far[0] @ far[1]
        if near is not None:
            dense[:, near[1]] += near[0]
        return dense

    def finish(out, svd):
        if out is DENSE:
            cache[key] = None                        # dense (as low_rank keeps it)
            return build(), None
        remember(cache, key, svd, threshold, limit)
        return out

    if key in cache:
        held = cache[key]
        if held is None:                             # a dense block stays dense
            return build(), None
        out = truncation(held, threshold, limit)
        if out is not None:
            return finish(out, held)
    if near is None and far is None:
        return np.zeros((m, 0)), np.zeros((0, width))
    if near is None:                                 # Q C: the range of C on Q
        Q, C = far
        r = C.shape[0]
        for sample in doubling(max(16, guess + SKETCH_EXTRA), r):
            if sample >= r:
                Ub, s, Vt = np.linalg.svd(C, full_matrices=False)
            else:
                Qc = range_basis(C.__matmul__, width, sample, rng)
                Ub, s, Vt = np.linalg.svd(Qc.T @ C, full_matrices=False)
                Ub = Qc @ Ub
            svd = (Q, Ub, s, Vt, sample >= r)
            out = truncation(svd, threshold, limit)
            if out is not None:
                return finish(out, svd)
    N, pos = near
    a = N.shape[1]
    r = 0 if far is None else far[0].shape[1]
    if a + r >= width:                               # as wide as the block: build it
        dense = build()
        low = low_rank(dense, threshold, rng, min(limit, guess), cache, key)
        return (dense, None) if low is None else low
    U = N if far is None else np.hstack([N, far[0]])

    def times_w(M):                                  # M (p, a + r) @ the block's W
        out = np.zeros((M.shape[0], width))
        out[:, pos] = M[:, :a]
        if r:
            out += M[:, a:] @ far[1]
        return out

    def block_times(omega):                          # the block @ omega, from its factors
        Y = N @ omega[pos]
        if r:
            Y += far[0] @ (far[1] @ omega)
        return Y

    for sample in doubling(max(16, guess + SKETCH_EXTRA), a + r):
        if sample >= a + r:
            Q, R = np.linalg.qr(U)
            Ub, s, Vt = np.linalg.svd(times_w(R), full_matrices=False)
        else:
            Q = range_basis(block_times, width, sample, rng)
            Ub, s, Vt = np.linalg.svd(times_w(Q.T @ U), full_matrices=False)
        svd = (Q, Ub, s, Vt, sample >= a + r)
        out = truncation(svd, threshold, limit)
        if out is not None:
            return finish(out, svd)
    raise AssertionError("the range finder ends with the whole block, which truncation takes")
