"""The compiled product of compressed bindings (:mod:`usd_somigliana.compression`).

One call multiplies every leaf: no Python loop over leaves or blocks inside the frame loop.
Each product inside is numpy's ``dot`` on contiguous slices, which numba hands to BLAS.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def leaf_products(u_data, u_starts, leaf_widths, leaf_starts, block_table, block_starts,
                  vt_data, C, group_starts, out):
    """out[leaf rows] = U_leaf @ T_leaf for every leaf, where T_leaf stacks, per block of
    the leaf, Vt @ C[group columns] (or C[group columns] for a dense block).

    ``C`` is (B, q) with the columns permuted so that every group is a contiguous range
    ``group_starts[g]:group_starts[g + 1]``; ``out`` is (N, q) in the leaves' row order.
    """
    q = C.shape[1]
    for leaf in range(leaf_widths.shape[0]):
        r0 = leaf_starts[leaf]
        r1 = leaf_starts[leaf + 1]
        width = leaf_widths[leaf]
        T = np.empty((width, q), dtype=C.dtype)
        for b in range(block_starts[leaf], block_starts[leaf + 1]):
            g = block_table[b, 0]
            vt_offset = block_table[b, 1]
            rank = block_table[b, 2]
            t_offset = block_table[b, 3]
            c0 = group_starts[g]
            c1 = group_starts[g + 1]
            if rank == 0:
                continue
            if vt_offset < 0:
                T[t_offset:t_offset + rank] = C[c0:c1]
            else:
                Vt = vt_data[vt_offset:vt_offset + rank * (c1 - c0)].reshape(rank, c1 - c0)
                np.dot(Vt, C[c0:c1], T[t_offset:t_offset + rank])
        if width == 0 or r1 == r0:
            out[r0:r1] = 0.0
            continue
        U = u_data[u_starts[leaf]:u_starts[leaf + 1]].reshape(r1 - r0, width)
        np.dot(U, T, out[r0:r1])
