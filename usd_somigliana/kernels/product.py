"""The compiled product of dense binding rows with a batch of frames' coefficients.

A frame reads the whole binding once: (N, B) rows times (B, k) coefficients, k = 3 (global
variant) or 12 (local) per frame. BLAS's gemm is built for wide products; with a narrow k it
reads the rows at a fraction of the rate the memory streams them. :func:`rows_times` reads
each block of four rows once, while it is in cache, against three coefficient columns at a
time (twelve sums held in registers, vectorised along the row), so the rows come from memory
once, and a column range whose coefficients are all zero is not read at all (the local
variant's face rows meet 3 of the 12 columns). Wide batches (k of a few hundred) are faster
in BLAS: :data:`usd_somigliana.binding.objects.STREAM_COLUMNS` chooses.

Sums are in the rows' precision, as BLAS sums them, in another order: the results agree
with BLAS's within the rounding of a B-term dot product (``B u sum |a_j c_j|``, u the unit
round-off; tests/test_product.py).
"""

from __future__ import annotations

import numba as nb

#: Reassociation (so that the sums vectorise) and fused multiply-adds; not the flags that
#: assume finite values, so NaN and infinity propagate as in BLAS.
_FAST = {"reassoc", "contract"}


@nb.njit(parallel=True, fastmath=_FAST, cache=True)
def rows_times(rows, first, coefficients_t, columns, out, zero):
    """``out[:, columns] += rows[:, first:first + w] @ coefficients_t.T``.

    rows (N, W) and out (N, K) C-contiguous; coefficients_t (k, w) C-contiguous, of the
    rows' dtype; columns (k,) int64, distinct, in [0, K); ``zero`` a zero of the dtype (the
    sums' type). Parallel over blocks of four rows; each block meets three coefficient
    columns at a time.
    """
    n = rows.shape[0]
    k, width = coefficients_t.shape
    blocks = (n + 3) // 4
    for b in nb.prange(blocks):
        i0 = 4 * b
        if i0 + 4 > n:
            for i in range(i0, n):
                for c in range(k):
                    s = zero
                    for j in range(width):
                        s += rows[i, first + j] * coefficients_t[c, j]
                    out[i, columns[c]] += s
            continue
        r0 = rows[i0, first:first + width]        # contiguous row views: the sums vectorise
        r1 = rows[i0 + 1, first:first + width]
        r2 = rows[i0 + 2, first:first + width]
        r3 = rows[i0 + 3, first:first + width]
        c0 = 0
        while c0 + 3 <= k:
            s00 = zero
            s01 = zero
            s02 = zero
            s10 = zero
            s11 = zero
            s12 = zero
            s20 = zero
            s21 = zero
            s22 = zero
            s30 = zero
            s31 = zero
            s32 = zero
            for j in range(width):
                w0 = coefficients_t[c0, j]
                w1 = coefficients_t[c0 + 1, j]
                w2 = coefficients_t[c0 + 2, j]
                a0 = r0[j]
                a1 = r1[j]
                a2 = r2[j]
                a3 = r3[j]
                s00 += a0 * w0
                s01 += a0 * w1
                s02 += a0 * w2
                s10 += a1 * w0
                s11 += a1 * w1
                s12 += a1 * w2
                s20 += a2 * w0
                s21 += a2 * w1
                s22 += a2 * w2
                s30 += a3 * w0
                s31 += a3 * w1
                s32 += a3 * w2
            q0, q1, q2 = columns[c0], columns[c0 + 1], columns[c0 + 2]
            out[i0, q0] += s00
            out[i0, q1] += s01
            out[i0, q2] += s02
            out[i0 + 1, q0] += s10
            out[i0 + 1, q1] += s11
            out[i0 + 1, q2] += s12
            out[i0 + 2, q0] += s20
            out[i0 + 2, q1] += s21
            out[i0 + 2, q2] += s22
            out[i0 + 3, q0] += s30
            out[i0 + 3, q1] += s31
            out[i0 + 3, q2] += s32
            c0 += 3
        for c in range(c0, k):                   # the last one or two columns
            for i in range(i0, i0 + 4):
                s = zero
                for j in range(width):
                    s += rows[i, first + j] * coefficients_t[c, j]
                out[i, columns[c]] += s
