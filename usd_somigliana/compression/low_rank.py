"""Low-rank blocks: the randomized range finder, truncation, and the checked blocks of a leaf."""

from __future__ import annotations

import numpy as np

#: Tries of a leaf that fails its check (each with a ten times smaller truncation) before it
#: is stored dense.
REFINEMENTS = 2


#: What :func:`truncation` returns for a block whose rank saves nothing over dense.
DENSE = "dense"


#: Each refinement of a leaf that fails its check divides its truncation by this.
REFINE_FACTOR = 10.0


def doubling(start: int, stop: int):
    """The sample sizes of a randomized range finder: ``start``, twice that, and so on,
    capped at and ending with ``stop`` (nothing when ``stop`` is 0)."""
    sample = min(start, stop)
    while sample > 0:
        yield sample
        if sample >= stop:
            return
        sample = min(stop, 2 * sample)


def range_basis(times, n: int, sample: int, rng) -> np.ndarray:
    """An orthonormal basis of the range of a matrix A from ``sample`` random products:
    ``Q`` of the QR of ``times(omega)`` = A @ omega, omega (n, sample) standard normal drawn
    from ``rng``. The one sketch of every low-rank step of the package (each caller keeps
    its own sample sizes and stopping rule)."""
    Q, _ = np.linalg.qr(times(rng.standard_normal((n, sample))))
    return Q


def remember(cache: dict, key, svd: tuple, threshold: float, limit: int) -> None:
    """Keep in ``cache[key]`` what the leaf's next refinement (a :data:`REFINE_FACTOR`
    smaller threshold) can reuse of a range finder's ``svd`` made at ``threshold``: None
    where that rank stores the block dense, else the decomposition, unless the refinement
    would sample again anyway (:func:`truncation` finds too few values) or it holds more
    than ``limit / 2`` singular values (then it is nearly as large as the block, whose
    rows the leaf still has). Small leaves of wide rows (68 points in a 20,480-face cage)
    have blocks of nearly full rank, whose kept decompositions measured 130 MiB beside
    the leaf's 128 MiB of rows."""
    s, whole = svd[2], svd[4]
    k = int(np.sum(s > threshold / REFINE_FACTOR))
    if (whole or k < len(s) - 4) and k >= limit:
        cache[key] = None
    elif (whole or k < len(s) - 4) and 2 * len(s) <= limit:
        cache[key] = svd
    else:
        cache.pop(key, None)


def truncation(svd: tuple, threshold: float, limit: int):
    """From a range finder's ``(Q, Ub, s, Vt, whole)`` (``whole``: its sample spans the
    block): the factors ``(U, Vt)`` keeping the singular values above ``threshold``;
    :data:`DENSE` where that rank reaches ``limit``; or None when the sample does not show
    values below the threshold (a larger sample is needed)."""
    Q, Ub, s, Vt, whole = svd
    k = int(np.sum(s > threshold))
    if not (whole or k < len(s) - 4):
        return None
    if k >= limit:
        return DENSE
    return (Q @ Ub[:, :k]) * s[:k], Vt[:k]


def low_rank(block: np.ndarray, threshold: float, rng, guess: int = 48, cache=None,
              key=None) -> tuple | None:
    """(U, Vt) with block ~ U @ Vt keeping singular values above ``threshold`` (a randomized
    range finder that starts from ``guess`` + 16 samples, the rank of a similar block, and
    doubles its sample until it sees values below), or None when storing it so is not
    smaller than dense. ``cache[key]`` (optional) keeps the decomposition, so that a later
    call for the same block with a smaller threshold reuses it where its sample suffices
    (:func:`remember`)."""
    m, n = block.shape
    limit = (m * n) // (m + n)          # ranks at or above this save nothing
    if cache is not None and key in cache:
        held = cache[key]
        if held is None:                # not smaller than dense: no smaller threshold is
            return None
        out = truncation(held, threshold, limit)
        if out is DENSE:
            cache[key] = None
            return None
        if out is not None:
            remember(cache, key, held, threshold, limit)
            return out
    for sample in doubling(max(16, guess + 16), limit):
        Q = range_basis(block.__matmul__, n, min(n, sample + 8), rng)
        Ub, s, Vt = np.linalg.svd(Q.T @ block, full_matrices=False)
        svd = (Q, Ub, s, Vt, len(s) >= n)
        out = truncation(svd, threshold, limit)
        if out is DENSE:
            break
        if out is not None:
            if cache is not None:
                remember(cache, key, svd, threshold, limit)
            return out
    if cache is not None:
        cache[key] = None
    return None


def checked_blocks(block, n_groups: int, threshold: float, probes: list, rows,
                    target: np.ndarray, allowed: float, dtype, ranks: list,
                    refinements: int = REFINEMENTS) -> list | None:
    """A leaf's stored blocks ``[(group, U or dense block, Vt or None)]`` that pass the
    a-posteriori check, or None when even the last of ``refinements`` ten times smaller
    thresholds fails it. ``block(g, threshold)`` gives group g's ``(U, Vt)`` or ``(dense
    block, None)`` in float64; the check multiplies the stored numbers (in ``dtype``) at the
    checked ``rows`` (indices or a slice) by each group's ``probes[g]`` and takes the
    largest difference from ``target`` (the exact rows' product). ``ranks[g]`` is set to
    each block's rank: the next leaf's first guess."""
    for _ in range(refinements + 1):
        stored, approx = [], np.zeros_like(target)
        for g in range(n_groups):
            U, Vt = block(g, threshold)
            if Vt is None:
                ranks[g] = min(U.shape)
                stored.append((g, U.astype(dtype), None))
                approx += U[rows] @ probes[g]
            else:
                U, Vt = U.astype(dtype), Vt.astype(dtype)
                ranks[g] = U.shape[1]
                stored.append((g, U, Vt))
                approx += U[rows].astype(np.float64) @ (Vt.astype(np.float64) @ probes[g])
        if np.abs(approx - target).max(initial=0.0) <= allowed:
            return stored
        threshold /= REFINE_FACTOR
    return None
