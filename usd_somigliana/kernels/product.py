"""The compiled product of dense binding rows with a batch of frames' coefficients.

A frame reads the whole binding once: (N, B) rows times (B, k) coefficients, k = 3 (global
variant) or 12 (local) per frame. BLAS's gemm is built for wide products; with a narrow k it
reads the rows at a fraction of the rate the memory streams them. :func:`rows_times` reads
each block of eight rows once, while it is in cache, against three coefficient columns at a
time (24 sums held in registers, vectorised along the row), or as two blocks of four rows
against six columns at a time where the columns come in sixes (the local variant's 12 per
frame). A column range whose coefficients are all zero is not read at all (the local
variant's face rows meet 3 of the 12 columns), and :func:`rows_times_two` takes two ranges
of the same rows in one pass. Wide batches (k of a few hundred) are faster in BLAS:
:data:`usd_somigliana.kernels.STREAM_COLUMNS` chooses.

Sums are in the rows' precision, as BLAS sums them, in another order: the results agree
with BLAS's within the rounding of a B-term dot product (``B u sum |a_j c_j|``, u the unit
round-off; tests/test_product.py).
"""

from __future__ import annotations

import numba as nb
import numpy as np

#: Reassociation (so that the sums vectorise) and fused multiply-adds; not the flags that
#: assume finite values, so NaN and infinity propagate as in BLAS.
_FAST = {"reassoc", "contract"}


#: Rows per block: eight rows against three columns keep 24 sums in registers (AVX-512 has
#: 32; measured 15-18% faster than four rows for 12 columns, see benchmarks/bench_deform.py).
ROWS = 8


#: Columns at a time where they come in sixes: four rows against six columns keep 24 sums
#: too, and read each row half as often as three at a time (measured 1.2-1.5x faster for 12
#: columns, float32 and float64).
SIX = 6


def rows_times(rows, first, coefficients_t, columns, out, zero) -> None:
    """``out[:, columns] += rows[:, first:first + w] @ coefficients_t.T``.

    rows (N, W) and out (N, K) C-contiguous; coefficients_t (k, w) C-contiguous, of the
    rows' dtype; columns (k,) int64, distinct, in [0, K); ``zero`` a zero of the dtype (the
    sums' type). Parallel over blocks of :data:`ROWS` rows: four rows against six
    coefficient columns at a time when k is a multiple of six, eight against three otherwise.
    """
    empty = np.empty((0, 0), dtype=rows.dtype)
    _rows_two(rows, first, coefficients_t, columns, rows, 0, empty, _NO_COLUMNS, out, zero)


def rows_times_two(rows_a, first_a, coefficients_a, columns_a, rows_b, first_b,
                   coefficients_b, columns_b, out, zero) -> None:
    """:func:`rows_times` for two column ranges (of one array or of two with the same rows)
    in one pass.

    Each block of rows meets both ranges while it is in cache. Where one range needs far
    more arithmetic per byte than the other (the local variant's vertex fields meet 12
    columns, its face fields 3), the threads then alternate between compute and memory
    instead of all computing, then all streaming: measured 7-16% faster than two calls on
    the paper's scene (``benchmarks/bench_deform.py``, the local frame's product).
    """
    _rows_two(rows_a, first_a, coefficients_a, columns_a, rows_b, first_b, coefficients_b,
              columns_b, out, zero)


_NO_COLUMNS = np.empty(0, dtype=np.int64)


@nb.njit(parallel=True, fastmath=_FAST, cache=True)
def _rows_two(rows_a, first_a, coefficients_a, columns_a, rows_b, first_b, coefficients_b,
              columns_b, out, zero):
    for b in nb.prange((rows_a.shape[0] + ROWS - 1) // ROWS):
        _block(rows_a, ROWS * b, first_a, coefficients_a, columns_a, out, zero)
        _block(rows_b, ROWS * b, first_b, coefficients_b, columns_b, out, zero)


@nb.njit(fastmath=_FAST, cache=True)
def _block(rows, i0, first, coefficients_t, columns, out, zero):
    """Rows i0 .. i0 + ROWS - 1 (fewer at the end) against one range's columns."""
    k, width = coefficients_t.shape
    if k == 0 or width == 0:
        return
    if k % SIX == 0:
        _six_block(rows, i0, first, coefficients_t, columns, out, zero)
        _six_block(rows, i0 + 4, first, coefficients_t, columns, out, zero)
    else:
        _three_block(rows, i0, first, coefficients_t, columns, out, zero)


@nb.njit(fastmath=_FAST, cache=True)
def _six_block(rows, i0, first, coefficients_t, columns, out, zero):
    """Rows i0 .. i0 + 3 (fewer at the end: row by row) against the columns, six at a time."""
    n = rows.shape[0]
    k, width = coefficients_t.shape
    if i0 + 4 > n:
        for i in range(i0, n):
            _row_times(rows, i, first, width, coefficients_t, 0, k, columns, out, zero)
        return
    r0 = rows[i0, first:first + width]
    r1 = rows[i0 + 1, first:first + width]
    r2 = rows[i0 + 2, first:first + width]
    r3 = rows[i0 + 3, first:first + width]
    for c0 in range(0, k, SIX):
        w0 = coefficients_t[c0]
        w1 = coefficients_t[c0 + 1]
        w2 = coefficients_t[c0 + 2]
        w3 = coefficients_t[c0 + 3]
        w4 = coefficients_t[c0 + 4]
        w5 = coefficients_t[c0 + 5]
        s00 = s01 = s02 = s03 = s04 = s05 = s10 = s11 = s12 = s13 = s14 = s15 = zero
        s20 = s21 = s22 = s23 = s24 = s25 = s30 = s31 = s32 = s33 = s34 = s35 = zero
        for j in range(width):
            x0 = w0[j]
            x1 = w1[j]
            x2 = w2[j]
            x3 = w3[j]
            x4 = w4[j]
            x5 = w5[j]
            a = r0[j]
            s00 += a * x0
            s01 += a * x1
            s02 += a * x2
            s03 += a * x3
            s04 += a * x4
            s05 += a * x5
            a = r1[j]
            s10 += a * x0
            s11 += a * x1
            s12 += a * x2
            s13 += a * x3
            s14 += a * x4
            s15 += a * x5
            a = r2[j]
            s20 += a * x0
            s21 += a * x1
            s22 += a * x2
            s23 += a * x3
            s24 += a * x4
            s25 += a * x5
            a = r3[j]
            s30 += a * x0
            s31 += a * x1
            s32 += a * x2
            s33 += a * x3
            s34 += a * x4
            s35 += a * x5
        q0, q1, q2 = columns[c0], columns[c0 + 1], columns[c0 + 2]
        q3, q4, q5 = columns[c0 + 3], columns[c0 + 4], columns[c0 + 5]
        out[i0 + 0, q0] += s00
        out[i0 + 0, q1] += s01
        out[i0 + 0, q2] += s02
        out[i0 + 0, q3] += s03
        out[i0 + 0, q4] += s04
        out[i0 + 0, q5] += s05
        out[i0 + 1, q0] += s10
        out[i0 + 1, q1] += s11
        out[i0 + 1, q2] += s12
        out[i0 + 1, q3] += s13
        out[i0 + 1, q4] += s14
        out[i0 + 1, q5] += s15
        out[i0 + 2, q0] += s20
        out[i0 + 2, q1] += s21
        out[i0 + 2, q2] += s22
        out[i0 + 2, q3] += s23
        out[i0 + 2, q4] += s24
        out[i0 + 2, q5] += s25
        out[i0 + 3, q0] += s30
        out[i0 + 3, q1] += s31
        out[i0 + 3, q2] += s32
        out[i0 + 3, q3] += s33
        out[i0 + 3, q4] += s34
        out[i0 + 3, q5] += s35


@nb.njit(fastmath=_FAST, cache=True)
def _row_times(rows, i, first, width, coefficients_t, c0, c1, columns, out, zero):
    """One row against the coefficient columns c0 .. c1 - 1."""
    r = rows[i, first:first + width]
    for c in range(c0, c1):
        w = coefficients_t[c]
        s = zero
        for j in range(width):
            s += r[j] * w[j]
        out[i, columns[c]] += s


@nb.njit(fastmath=_FAST, cache=True)
def _three_block(rows, i0, first, coefficients_t, columns, out, zero):
    """Rows i0 .. i0 + ROWS - 1 (fewer at the end: row by row) against the columns, three
    at a time."""
    n = rows.shape[0]
    k, width = coefficients_t.shape
    if i0 + ROWS > n:                        # the last, partial block: row by row
        for i in range(i0, n):
            _row_times(rows, i, first, width, coefficients_t, 0, k, columns, out, zero)
        return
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
    for i in range(i0, i0 + ROWS):           # the last one or two columns
        _row_times(rows, i, first, width, coefficients_t, c0, k, columns, out, zero)


@nb.njit(fastmath=_FAST, cache=True)
def rows_times_serial(rows, first, coefficients_t, columns, out, zero):
    """:func:`rows_times` in the calling thread (for kernels that run one per thread)."""
    rows_times_two_serial(rows, first, coefficients_t, columns, rows, 0,
                          np.empty((0, 0), dtype=rows.dtype), np.empty(0, dtype=np.int64),
                          out, zero)


@nb.njit(fastmath=_FAST, cache=True)
def rows_times_two_serial(rows_a, first_a, coefficients_a, columns_a, rows_b, first_b,
                          coefficients_b, columns_b, out, zero):
    """:func:`rows_times_two` in the calling thread."""
    for i0 in range(0, rows_a.shape[0], ROWS):
        _block(rows_a, i0, first_a, coefficients_a, columns_a, out, zero)
        _block(rows_b, i0, first_b, coefficients_b, columns_b, out, zero)
