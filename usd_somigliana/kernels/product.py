"""The compiled product of dense binding rows with a batch of frames' coefficients.

A frame reads the whole binding once: (N, B) rows times (B, k) coefficients, k = 3 (global
variant) or 12 (local) per frame. BLAS's gemm is built for wide products; with a narrow k it
reads the rows at a fraction of the rate the memory streams them. :func:`rows_times` reads
each block of eight rows once, while it is in cache, against three coefficient columns at a
time (twelve sums held in registers, vectorised along the row), so the rows come from memory
once, and a column range whose coefficients are all zero is not read at all (the local
variant's face rows meet 3 of the 12 columns). Wide batches (k of a few hundred) are faster
in BLAS: :data:`usd_somigliana.kernels.STREAM_COLUMNS` chooses.

Sums are in the rows' precision, as BLAS sums them, in another order: the results agree
with BLAS's within the rounding of a B-term dot product (``B u sum |a_j c_j|``, u the unit
round-off; tests/test_product.py).
"""

from __future__ import annotations

import numba as nb

#: Reassociation (so that the sums vectorise) and fused multiply-adds; not the flags that
#: assume finite values, so NaN and infinity propagate as in BLAS.
_FAST = {"reassoc", "contract"}


#: Rows per block: eight rows against three columns keep 24 sums in registers (AVX-512 has
#: 32; measured 15-18% faster than four rows for 12 columns, see benchmarks/bench_deform.py).
ROWS = 8


@nb.njit(parallel=True, fastmath=_FAST, cache=True)
def rows_times(rows, first, coefficients_t, columns, out, zero):
    """``out[:, columns] += rows[:, first:first + w] @ coefficients_t.T``.

    rows (N, W) and out (N, K) C-contiguous; coefficients_t (k, w) C-contiguous, of the
    rows' dtype; columns (k,) int64, distinct, in [0, K); ``zero`` a zero of the dtype (the
    sums' type). Parallel over blocks of :data:`ROWS` rows; each block meets three
    coefficient columns at a time.
    """
    n = rows.shape[0]
    k, width = coefficients_t.shape
    for b in nb.prange((n + ROWS - 1) // ROWS):
        i0 = ROWS * b
        if i0 + ROWS > n:                        # the last, partial block: row by row
            for i in range(i0, n):
                r = rows[i, first:first + width]
                for c in range(k):
                    w = coefficients_t[c]
                    s = zero
                    for j in range(width):
                        s += r[j] * w[j]
                    out[i, columns[c]] += s
            continue
        r0 = rows[i0, first:first + width]        # contiguous row views: the sums vectorise
        r1 = rows[i0 + 1, first:first + width]
        r2 = rows[i0 + 2, first:first + width]
        r3 = rows[i0 + 3, first:first + width]
        r4 = rows[i0 + 4, first:first + width]
        r5 = rows[i0 + 5, first:first + width]
        r6 = rows[i0 + 6, first:first + width]
        r7 = rows[i0 + 7, first:first + width]
        c0 = 0
        while c0 + 3 <= k:
            w0 = coefficients_t[c0]
            w1 = coefficients_t[c0 + 1]
            w2 = coefficients_t[c0 + 2]
            s00 = s01 = s02 = s10 = s11 = s12 = s20 = s21 = s22 = s30 = s31 = s32 = zero
            s40 = s41 = s42 = s50 = s51 = s52 = s60 = s61 = s62 = s70 = s71 = s72 = zero
            for j in range(width):
                x0 = w0[j]
                x1 = w1[j]
                x2 = w2[j]
                a = r0[j]
                s00 += a * x0
                s01 += a * x1
                s02 += a * x2
                a = r1[j]
                s10 += a * x0
                s11 += a * x1
                s12 += a * x2
                a = r2[j]
                s20 += a * x0
                s21 += a * x1
                s22 += a * x2
                a = r3[j]
                s30 += a * x0
                s31 += a * x1
                s32 += a * x2
                a = r4[j]
                s40 += a * x0
                s41 += a * x1
                s42 += a * x2
                a = r5[j]
                s50 += a * x0
                s51 += a * x1
                s52 += a * x2
                a = r6[j]
                s60 += a * x0
                s61 += a * x1
                s62 += a * x2
                a = r7[j]
                s70 += a * x0
                s71 += a * x1
                s72 += a * x2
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
            out[i0 + 4, q0] += s40
            out[i0 + 4, q1] += s41
            out[i0 + 4, q2] += s42
            out[i0 + 5, q0] += s50
            out[i0 + 5, q1] += s51
            out[i0 + 5, q2] += s52
            out[i0 + 6, q0] += s60
            out[i0 + 6, q1] += s61
            out[i0 + 6, q2] += s62
            out[i0 + 7, q0] += s70
            out[i0 + 7, q1] += s71
            out[i0 + 7, q2] += s72
            c0 += 3
        for c in range(c0, k):                   # the last one or two columns
            w = coefficients_t[c]
            for i in range(i0, i0 + ROWS):
                r = rows[i, first:first + width]
                s = zero
                for j in range(width):
                    s += r[j] * w[j]
                out[i, columns[c]] += s
