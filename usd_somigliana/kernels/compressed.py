"""The compiled product of compressed bindings (:mod:`usd_somigliana.compression`).

One call multiplies a range of leaves (every leaf, or one thread's share): no Python loop
over leaves or blocks inside the frame loop. Each product inside streams its factor once
against the few coefficient columns of a frame (:func:`.product.rows_times_serial`, the
dense rows' kernel in one thread): BLAS's gemm reads such narrow products at a quarter of
the memory's rate. The leaves' arrays come as numba typed lists
(references, not copies).
"""

from __future__ import annotations

import numpy as np
from numba import from_dtype, njit, types
from numba.typed import List

from .product import rows_times_serial, rows_times_two_serial


def typed_arrays(arrays, dtype) -> List:
    """A numba typed list of 2D C-contiguous arrays of ``dtype`` (empty lists typed too), as
    read-only views (no copy) whatever the arrays: a file's are read-only, a bind's are not,
    and numba compiles :func:`leaf_products` once per list type, so a binding made in the
    process and one read from a file compiled a product each (about 20 s each in a fresh
    install)."""
    out = List.empty_list(types.Array(from_dtype(np.dtype(dtype)), 2, "C", readonly=True))
    for a in arrays:
        view = a.view()
        view.setflags(write=False)
        out.append(view)
    return out


@njit(cache=True, nogil=True)
def leaf_products(leaf_u, leaf_starts, block_table, block_starts, block_vt, C, group_starts,
                  row_order, out, first, stop):
    """out[row_order[leaf rows]] = U_leaf @ T_leaf for the leaves first .. stop - 1, where
    T_leaf stacks, per block of the leaf, Vt @ C[group columns] (or C[group columns] for a
    dense block).

    ``C`` is (B, q) with the columns permuted so that every group is a contiguous range
    ``group_starts[g]:group_starts[g + 1]``; ``out`` is (N, q) in point order. A group's
    coefficient columns that are zero throughout are skipped: its blocks meet only the
    others, and consecutive blocks that skip the same columns meet them in one product with
    their range of U (a local frame's face groups meet 3 of its 12 columns). Releases the
    GIL: threads may fill disjoint leaf ranges at once.
    """
    q = C.shape[1]
    n_groups = group_starts.shape[0] - 1
    # per group: its used columns, and its coefficients in those columns transposed,
    # (used, its columns) C-contiguous, one group after another
    used = np.zeros((n_groups, q), dtype=np.bool_)
    n_used = np.zeros(n_groups, dtype=np.int64)
    used_columns = np.zeros((n_groups, q), dtype=np.int64)
    offsets = np.zeros(n_groups + 1, dtype=np.int64)
    for g in range(n_groups):
        for c in range(q):
            for j in range(group_starts[g], group_starts[g + 1]):
                if C[j, c] != 0:
                    used[g, c] = True
                    break
            if used[g, c]:
                used_columns[g, n_used[g]] = c
                n_used[g] += 1
        offsets[g + 1] = offsets[g] + n_used[g] * (group_starts[g + 1] - group_starts[g])
    Ct = np.empty(offsets[n_groups], dtype=C.dtype)
    for g in range(n_groups):
        c0 = group_starts[g]
        size = group_starts[g + 1] - c0
        for u in range(n_used[g]):
            c = used_columns[g, u]
            for j in range(size):
                Ct[offsets[g] + u * size + j] = C[c0 + j, c]
    zero = np.zeros(1, dtype=C.dtype)[0]
    most = 1
    for leaf in range(first, stop):
        most = max(most, block_starts[leaf + 1] - block_starts[leaf])
    run_start = np.empty(most, dtype=np.int64)
    run_stop = np.empty(most, dtype=np.int64)
    run_group = np.empty(most, dtype=np.int64)
    for leaf in range(first, stop):
        r0 = leaf_starts[leaf]
        r1 = leaf_starts[leaf + 1]
        U = leaf_u[leaf]
        width = U.shape[1]
        if width == 0 or r1 == r0:
            for r in range(r0, r1):
                out[row_order[r]] = 0.0
            continue
        T = np.zeros((width, q), dtype=C.dtype)
        for b in range(block_starts[leaf], block_starts[leaf + 1]):
            g = block_table[b, 0]
            vt_index = block_table[b, 1]
            rank = block_table[b, 2]
            t_offset = block_table[b, 3]
            if rank == 0 or n_used[g] == 0:
                continue
            c0 = group_starts[g]
            c1 = group_starts[g + 1]
            if vt_index < 0:
                T[t_offset:t_offset + rank] = C[c0:c1]
            else:
                group_t = Ct[offsets[g]:offsets[g + 1]].reshape((n_used[g], c1 - c0))
                rows_times_serial(block_vt[vt_index], 0, group_t, used_columns[g, :n_used[g]],
                                  T[t_offset:t_offset + rank], zero)
        rows = np.zeros((r1 - r0, q), dtype=C.dtype)
        # runs of consecutive blocks with the same used columns: one product each, two
        # runs at a time in one pass over U (as a dense local frame's two ranges)
        n_runs = 0
        b = block_starts[leaf]
        while b < block_starts[leaf + 1]:
            g = block_table[b, 0]
            t1 = block_table[b, 3] + block_table[b, 2]
            e = b + 1
            while e < block_starts[leaf + 1] and block_table[e, 3] == t1 and _same_columns(
                    used, g, block_table[e, 0]):
                t1 += block_table[e, 2]
                e += 1
            if n_used[g] and t1 > block_table[b, 3]:
                run_start[n_runs] = block_table[b, 3]
                run_stop[n_runs] = t1
                run_group[n_runs] = g
                n_runs += 1
            b = e
        for i in range(0, n_runs, 2):
            ga = run_group[i]
            Ta = _run_coefficients(T, run_start[i], run_stop[i], used_columns[ga, :n_used[ga]])
            if i + 1 < n_runs:
                gb = run_group[i + 1]
                Tb = _run_coefficients(T, run_start[i + 1], run_stop[i + 1],
                                       used_columns[gb, :n_used[gb]])
                rows_times_two_serial(U, run_start[i], Ta, used_columns[ga, :n_used[ga]], U,
                                      run_start[i + 1], Tb, used_columns[gb, :n_used[gb]],
                                      rows, zero)
            else:
                rows_times_serial(U, run_start[i], Ta, used_columns[ga, :n_used[ga]], rows,
                                  zero)
        for r in range(r0, r1):
            out[row_order[r]] = rows[r - r0]


@njit(cache=True, nogil=True)
def _run_coefficients(T, t0, t1, columns):
    """T[t0:t1, columns].T, C-contiguous: a run's coefficients as the kernel reads them."""
    out = np.empty((columns.shape[0], t1 - t0), dtype=T.dtype)
    for u in range(columns.shape[0]):
        c = columns[u]
        for t in range(t0, t1):
            out[u, t - t0] = T[t, c]
    return out


@njit(cache=True, nogil=True)
def _same_columns(used, g, h) -> bool:
    for c in range(used.shape[1]):
        if used[g, c] != used[h, c]:
            return False
    return True


@njit(cache=True, nogil=True)
def add_columns(values, select, target, out):
    """out[q, target[i]] = the sum of values[q, select[i]] over the i of each target column:
    per-face terms of a compressed bind added into binding columns (out is overwritten)."""
    out[:] = 0.0
    for q in range(values.shape[0]):
        row = out[q]
        source = values[q]
        for i in range(select.shape[0]):
            row[target[i]] += source[select[i]]
