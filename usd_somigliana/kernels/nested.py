"""The compiled product of a nested layout's arrays with a frame's coefficients
(:mod:`usd_somigliana.compression.nested` lays the arrays out)."""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def nested_product(order, start, children, skeleton, rows, skeleton_offsets, pivot_offsets,
                   pivots, interpolation_offsets, interpolation, coupled_offsets, coupled,
                   coupling_offsets, couplings, near_column_offsets, near_columns,
                   near_offsets, near, c, passed, out):
    """out (N, q) = the layout's rows times c (B, q); ``passed`` (sum k, q) zeros, where each
    node finds what its parent passes down (see the module docstring). Nodes in breadth-first
    order: a parent before its children."""
    q = c.shape[1]
    for i in range(len(skeleton)):
        k, r = skeleton[i], rows[i]
        u = passed[skeleton_offsets[i]:skeleton_offsets[i] + k]
        # the couplings times the coefficients of the columns they meet
        g0 = coupling_offsets[i]
        cols = coupled[coupled_offsets[i]:coupled_offsets[i + 1]]
        n_c = len(cols)
        for s in range(k):
            base = g0 + s * n_c
            for j in range(n_c):
                g = couplings[base + j]
                cj = c[cols[j]]
                for a in range(q):
                    u[s, a] += g * cj[a]
        # the rows' values: the skeleton's own, the others interpolated
        values = np.zeros((r, q))
        piv = pivots[pivot_offsets[i]:pivot_offsets[i + 1]]
        for s in range(k):
            for a in range(q):
                values[piv[s], a] = u[s, a]
        p0 = interpolation_offsets[i]
        for t in range(r - k):
            row = values[piv[k + t]]
            base = p0 + t * k
            for s in range(k):
                w = interpolation[base + s]
                for a in range(q):
                    row[a] += w * u[s, a]
        if children[i, 0] >= 0:
            first = skeleton[children[i, 0]]
            for side in range(2):
                child = children[i, side]
                into = passed[skeleton_offsets[child]:skeleton_offsets[child] + skeleton[child]]
                lo = 0 if side == 0 else first
                for s in range(skeleton[child]):
                    for a in range(q):
                        into[s, a] += values[lo + s, a]
            continue
        # a leaf: its near part, and its points' rows out
        near_cols = near_columns[near_column_offsets[i]:near_column_offsets[i + 1]]
        n_n = len(near_cols)
        n0 = near_offsets[i]
        for p in range(r):
            row = values[p]
            base = n0 + p * n_n
            for j in range(n_n):
                v = near[base + j]
                cj = c[near_cols[j]]
                for a in range(q):
                    row[a] += v * cj[a]
            point = order[start[i] + p]
            for a in range(q):
                out[point, a] = row[a]
