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

from .product import rows_times_serial


def typed_arrays(arrays, dtype) -> List:
    """A numba typed list of 2D C-contiguous arrays of ``dtype`` (empty lists typed too),
    typed read-only when any of them is (arrays viewing a file's data)."""
    readonly = any(not a.flags.writeable for a in arrays)
    out = List.empty_list(types.Array(from_dtype(np.dtype(dtype)), 2, "C",
                                      readonly=readonly))
    for a in arrays:
        out.append(a)
    return out


@njit(cache=True, nogil=True)
def leaf_products(leaf_u, leaf_starts, block_table, block_starts, block_vt, C, group_starts,
                  row_order, out, first, stop):
    """out[row_order[leaf rows]] = U_leaf @ T_leaf for the leaves first .. stop - 1, where
    T_leaf stacks, per block of the leaf, Vt @ C[group columns] (or C[group columns] for a
    dense block).

    ``C`` is (B, q) with the columns permuted so that every group is a contiguous range
    ``group_starts[g]:group_starts[g + 1]``; ``out`` is (N, q) in point order. Releases the
    GIL: threads may fill disjoint leaf ranges at once.
    """
    q = C.shape[1]
    # each group's coefficients transposed, (q, its columns) C-contiguous, one after another
    Ct = np.empty(C.size, dtype=C.dtype)
    for g in range(group_starts.shape[0] - 1):
        c0 = group_starts[g]
        size = group_starts[g + 1] - c0
        for c in range(q):
            for j in range(size):
                Ct[q * c0 + c * size + j] = C[c0 + j, c]
    columns = np.arange(q)
    zero = np.zeros(1, dtype=C.dtype)[0]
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
            if rank == 0:
                continue
            c0 = group_starts[g]
            c1 = group_starts[g + 1]
            if vt_index < 0:
                T[t_offset:t_offset + rank] = C[c0:c1]
            else:
                group_t = Ct[q * c0:q * c1].reshape((q, c1 - c0))
                rows_times_serial(block_vt[vt_index], 0, group_t, columns,
                                  T[t_offset:t_offset + rank], zero)
        rows = np.zeros((r1 - r0, q), dtype=C.dtype)
        rows_times_serial(U, 0, np.ascontiguousarray(T.T), columns, rows, zero)
        for r in range(r0, r1):
            out[row_order[r]] = rows[r - r0]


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
