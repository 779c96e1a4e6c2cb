"""The compiled parts of a nested layout (:mod:`usd_somigliana.compression.nested` lays its
arrays out): its product with a frame's coefficients, and the build's rows of many point
blocks on sub-cages (a few faces each) in one parallel call."""

from __future__ import annotations

import numba as nb
import numpy as np
from numba import prange

from .lanes3d import row_block
from .rows3d import LANES


@nb.njit(cache=True, parallel=True, nogil=True)
def nested_product(level_offsets, order, start, children, skeleton, rows, skeleton_offsets,
                   pivot_offsets, pivots, interpolation_offsets, interpolation,
                   coupled_offsets, coupled, coupling_offsets, couplings, near_column_offsets,
                   near_columns, near_offsets, near, ct, split, vertex_used, face_used, top,
                   passed, out32, out64, threads):
    """out (N, q) = the layout's rows times c (B, q), given as ``ct`` = c.T (q, B) C-contiguous
    in the stored numbers' dtype. The binding columns from ``split`` on (the face fields)
    meet only c's columns ``face_used``, those before it ``vertex_used`` (the others are
    zero there: a local frame's face fields meet 3 of its 12). Nodes in breadth-first order,
    a depth's nodes ``level_offsets[d]:level_offsets[d + 1]``.

    The depths before ``top`` go a level at a time from the root, its nodes cut in one run
    per thread, each node passing its children their share in ``passed`` (at least the
    skeleton rows of the nodes before depth top + 1, float64, the root's zeros). The nodes
    at depth ``top`` are the roots of subtrees, cut in one run per thread, each gone through
    depth first: what a node passes down waits on a stack of one slot per depth, so the
    numbers passed stay in the core's caches instead of a (sum k, q) array written and read
    back (at eight local frames, 233 MB of new memory per call against a 260 MB binding).
    The stored numbers may be float32 or float64: dot products in their precision, the rest
    float64."""
    q = ct.shape[0]
    n_levels = len(level_offsets) - 1
    width = max(np.diff(coupled_offsets).max(), np.diff(near_column_offsets).max(), 1)
    most = max(rows.max(), 1)
    for d in range(min(top, n_levels)):
        lo, n = level_offsets[d], level_offsets[d + 1] - level_offsets[d]
        runs = min(threads, n)
        for t in prange(runs):
            scratch = _scratch(q, width, most, couplings.dtype, interpolation.dtype)
            for i in range(lo + n * t // runs, lo + n * (t + 1) // runs):
                u = passed[skeleton_offsets[i]:skeleton_offsets[i] + skeleton[i]]
                if _product_node(i, u, order, start, children, skeleton, rows, pivot_offsets,
                                 pivots, interpolation_offsets, interpolation,
                                 coupled_offsets, coupled, coupling_offsets, couplings,
                                 near_column_offsets, near_columns, near_offsets, near, ct,
                                 split, vertex_used, face_used, scratch):
                    values = scratch[2]
                    for side in range(2):
                        c = children[i, side]
                        lo_c = 0 if side == 0 else skeleton[children[i, 0]]
                        passed[skeleton_offsets[c]:skeleton_offsets[c] + skeleton[c]] = \
                            values[lo_c:lo_c + skeleton[c]]
                else:
                    _write_leaf(out32, out64, order, start[i], rows[i], scratch[2])
    if top >= n_levels:
        return
    lo, n = level_offsets[top], level_offsets[top + 1] - level_offsets[top]
    runs = min(threads, n)
    widest = max(skeleton[lo:].max(), 1)
    for t in prange(runs):
        scratch = _scratch(q, width, most, couplings.dtype, interpolation.dtype)
        stack = np.empty(n_levels - top + 1, dtype=np.int64)
        slots = np.empty((n_levels - top + 1, widest, q))
        for root in range(lo + n * t // runs, lo + n * (t + 1) // runs):
            slots[0, :skeleton[root]] = passed[skeleton_offsets[root]:
                                               skeleton_offsets[root] + skeleton[root]]
            stack[0] = root
            depth = 1
            while depth > 0:
                depth -= 1
                i = stack[depth]
                if _product_node(i, slots[depth, :skeleton[i]], order, start, children,
                                 skeleton, rows, pivot_offsets, pivots, interpolation_offsets,
                                 interpolation, coupled_offsets, coupled, coupling_offsets,
                                 couplings, near_column_offsets, near_columns, near_offsets,
                                 near, ct, split, vertex_used, face_used, scratch):
                    # the second child waits in this node's slot, the first goes next
                    values = scratch[2]
                    c0, c1 = children[i, 0], children[i, 1]
                    k0 = skeleton[c0]
                    slots[depth, :skeleton[c1]] = values[k0:k0 + skeleton[c1]]
                    stack[depth] = c1
                    slots[depth + 1, :k0] = values[:k0]
                    stack[depth + 1] = c0
                    depth += 2
                else:
                    _write_leaf(out32, out64, order, start[i], rows[i], scratch[2])


@nb.njit(cache=True, nogil=True)
def _scratch(q, width, most, stored, interpolated):
    """One run's buffers (``width`` the widest node's columns, ``most`` its most rows):
    gathered coefficients, a node's skeleton values transposed, its rows' values, and the
    indices 0, 1, ..."""
    return (np.empty(q * width, dtype=stored), np.empty(q * most, dtype=interpolated),
            np.empty((most, q)), np.arange(max(most, q)))


@nb.njit(cache=True, nogil=True)
def _gather(ct, used, cols, buffer):
    """ct[used][:, cols], (len(used), len(cols)) C-contiguous in ``buffer`` (1D, ct's dtype):
    each of ct's rows (a coefficient column over the binding's columns) gathered once,
    written in order (gathering c's rows instead, transposed, cost 60% of the dot products
    after it)."""
    return gathered(ct, used, cols, buffer[:len(used) * len(cols)].reshape((len(used),
                                                                             len(cols))))


@nb.njit(cache=True, nogil=True)
def _segments(values, v0, n_rows, stride, cols, ct, split, vertex_used, face_used, scratch,
              into):
    """into (n_rows, q) += the rows ``values[v0 + s stride:][:len(cols)]`` on the sorted
    binding columns ``cols`` times c: the vertex columns' segment against ``vertex_used``,
    the face columns' against ``face_used``, each added into its columns of ``into``."""
    gathered, _, _, identity = scratch
    m = np.searchsorted(cols, split)
    for used, a, b in ((vertex_used, 0, m), (face_used, m, len(cols))):
        if b == a or len(used) == 0:
            continue
        _rows_dot(values, v0 + a, n_rows, stride, b - a,
                  _gather(ct, used, cols[a:b], gathered), into, identity, used)


@nb.njit(cache=True, nogil=True, fastmath=True)
def _rows_dot(values, v0, n_rows, stride, width, ct, into, rows_at, columns_at):
    """into[rows_at[s], columns_at[a]] += sum_j values[v0 + s stride + j] ct[a, j] for
    s < n_rows, j < width (each sum added where it goes: no block to clear and scatter):
    contiguous dot products, six columns of ct at a time against every row, then three,
    then one (a few columns stay in the core's first cache however wide ct is: three were
    20-38% faster on 1,000-column rows than all of ct against one row at a time, and six
    10-20% faster than three on 12 columns, the rows' reductions halved), vectorised along
    the row; the sums in the stored precision, in any order."""
    q = ct.shape[0]
    zero = values.dtype.type(0)
    a = 0
    while a + 6 <= q:
        r0 = ct[a]
        r1 = ct[a + 1]
        r2 = ct[a + 2]
        r3 = ct[a + 3]
        r4 = ct[a + 4]
        r5 = ct[a + 5]
        for s in range(n_rows):
            seg = values[v0 + s * stride:v0 + s * stride + width]   # a slice: it vectorises
            acc0 = zero
            acc1 = zero
            acc2 = zero
            acc3 = zero
            acc4 = zero
            acc5 = zero
            for j in range(width):
                x = seg[j]
                acc0 += x * r0[j]
                acc1 += x * r1[j]
                acc2 += x * r2[j]
                acc3 += x * r3[j]
                acc4 += x * r4[j]
                acc5 += x * r5[j]
            into[rows_at[s], columns_at[a]] += acc0
            into[rows_at[s], columns_at[a + 1]] += acc1
            into[rows_at[s], columns_at[a + 2]] += acc2
            into[rows_at[s], columns_at[a + 3]] += acc3
            into[rows_at[s], columns_at[a + 4]] += acc4
            into[rows_at[s], columns_at[a + 5]] += acc5
        a += 6
    while a + 3 <= q:
        r0 = ct[a]
        r1 = ct[a + 1]
        r2 = ct[a + 2]
        for s in range(n_rows):
            seg = values[v0 + s * stride:v0 + s * stride + width]   # a slice: it vectorises
            acc0 = zero
            acc1 = zero
            acc2 = zero
            for j in range(width):
                x = seg[j]
                acc0 += x * r0[j]
                acc1 += x * r1[j]
                acc2 += x * r2[j]
            into[rows_at[s], columns_at[a]] += acc0
            into[rows_at[s], columns_at[a + 1]] += acc1
            into[rows_at[s], columns_at[a + 2]] += acc2
        a += 3
    while a < q:
        row = ct[a]
        for s in range(n_rows):
            seg = values[v0 + s * stride:v0 + s * stride + width]
            acc = zero
            for j in range(width):
                acc += seg[j] * row[j]
            into[rows_at[s], columns_at[a]] += acc
        a += 1


@nb.njit(cache=True, nogil=True)
def _product_node(i, u, order, start, children, skeleton, rows, pivot_offsets, pivots,
                  interpolation_offsets, interpolation, coupled_offsets, coupled,
                  coupling_offsets, couplings, near_column_offsets, near_columns, near_offsets,
                  near, ct, split, vertex_used, face_used, scratch):
    """Node i, ``u`` (k, q) what its parent passed down: its couplings' share added into u,
    then its rows' values (r, q) in ``scratch[2]``. An inner node returns True (its caller
    passes the values on); a leaf adds its near part and returns False (its caller writes
    its points' rows, :func:`_write_leaf`)."""
    q = ct.shape[0]
    _, skeleton_t, values_buf, identity = scratch
    k, r = skeleton[i], rows[i]
    # the couplings times the coefficients of the columns they meet
    cols = coupled[coupled_offsets[i]:coupled_offsets[i + 1]]
    _segments(couplings, coupling_offsets[i], k, len(cols), cols, ct, split, vertex_used,
              face_used, scratch, u)
    # the rows' values: the skeleton's own, the others interpolated
    piv = pivots[pivot_offsets[i]:pivot_offsets[i + 1]]
    values = values_buf[:r]
    for s in range(k):
        for a in range(q):
            values[piv[s], a] = u[s, a]
    if r > k:
        ut = skeleton_t[:q * k].reshape((q, k))
        for s in range(k):
            for a in range(q):
                ut[a, s] = u[s, a]
        for t in range(k, r):
            for a in range(q):
                values[piv[t], a] = 0.0
        _rows_dot(interpolation, interpolation_offsets[i], r - k, k, k, ut, values, piv[k:],
                  identity)
    if children[i, 0] >= 0:
        return True
    # a leaf: its near part, and its points' rows out
    near_cols = near_columns[near_column_offsets[i]:near_column_offsets[i + 1]]
    _segments(near, near_offsets[i], r, len(near_cols), near_cols, ct, split, vertex_used,
              face_used, scratch, values)
    return False


@nb.njit(cache=True, nogil=True)
def _write_leaf(out32, out64, order, first, r, values):
    """A leaf's r points' values (``values`` (r, q) float64) into their rows of the result,
    ``out32`` where it has rows (each value rounded once), else ``out64``. The result comes
    as one array of each dtype, the other empty, so that one compiled product serves both:
    a dtype of its own compiled the whole product again, 15-17 s on a first deform after
    the bind's check had compiled the other."""
    if out32.shape[0] > 0:
        _write_rows(out32, order, first, r, values)
    else:
        _write_rows(out64, order, first, r, values)


@nb.njit(cache=True, nogil=True)
def _write_rows(out, order, first, r, values):
    """``out[order[first + p]] = values[p]`` for p < r, in out's dtype."""
    for p in range(r):
        point = order[first + p]
        for a in range(out.shape[1]):
            out[point, a] = values[p, a]


@nb.njit(cache=True, nogil=True)
def scaled_columns(values, columns, scale, out):
    """out (r, m) float64: ``out[i, j] = values[i, columns[j]] scale[j]`` for j < len(columns),
    zeros after (a transform's padding): a build node's weighted far columns in one pass
    over its rows, with no copy between (the mask, the weights and the padding were three
    passes of numpy, each an array as large as the rows)."""
    n = len(columns)
    for i in range(values.shape[0]):
        row = values[i]
        dst = out[i]
        for j in range(n):
            dst[j] = row[columns[j]] * scale[j]
        for j in range(n, out.shape[1]):
            dst[j] = 0.0
    return out


@nb.njit(cache=True, nogil=True)
def gathered(values, rows, columns, out):
    """out (len(rows), len(columns)) = values[rows][:, columns], rounded to out's dtype as
    it is written (one pass: a build node's near block and couplings)."""
    for a in range(len(rows)):
        row = values[rows[a]]
        dst = out[a]
        for b in range(len(columns)):
            dst[b] = row[columns[b]]
    return out


@nb.njit(cache=True)
def sub_meshes(cage_faces, face_edges, n_vertices, n_edges, face_offsets, faces):
    """Per task (the sorted faces ``faces[face_offsets[t]:face_offsets[t + 1]]``) the sorted
    vertices and edges its faces use: (vertex_offsets, vertices, edge_offsets, edges)."""
    n = len(face_offsets) - 1
    vertex_offsets = np.zeros(n + 1, dtype=np.int64)
    edge_offsets = np.zeros(n + 1, dtype=np.int64)
    vertices = np.empty(3 * len(faces), dtype=np.int64)
    edges = np.empty(3 * len(faces), dtype=np.int64)
    seen_v = np.full(n_vertices, -1, dtype=np.int64)
    seen_e = np.full(n_edges, -1, dtype=np.int64)
    nv = 0
    ne = 0
    for t in range(n):
        v0 = nv
        e0 = ne
        for j in range(face_offsets[t], face_offsets[t + 1]):
            f = faces[j]
            for c in range(3):
                v = cage_faces[f, c]
                if seen_v[v] != t:
                    seen_v[v] = t
                    vertices[nv] = v
                    nv += 1
                e = face_edges[f, c]
                if seen_e[e] != t:
                    seen_e[e] = t
                    edges[ne] = e
                    ne += 1
        vertices[v0:nv] = np.sort(vertices[v0:nv])
        edges[e0:ne] = np.sort(edges[e0:ne])
        vertex_offsets[t + 1] = nv
        edge_offsets[t + 1] = ne
    return vertex_offsets, vertices[:nv].copy(), edge_offsets, edges[:ne].copy()


@nb.njit(cache=True, parallel=True, nogil=True)
def somigliana_sub_rows(cage_points, cage_faces, cage_edges, face_edges, face_sign, frame, loc,
                        grad, etau, em, edge_dir, edge_len, points, row_offsets, rows,
                        face_offsets, faces, vertex_offsets, vertices, edge_offsets, edges,
                        out_offsets, out):
    """Many blocks of Somigliana rows on sub-cages, in one parallel call. Task t holds the
    points ``rows[row_offsets[t]:row_offsets[t + 1]]`` and the sorted cage faces
    ``faces[face_offsets[t]:...]`` (with the vertices and edges of :func:`sub_meshes`); it
    writes the rows of those points on the sub-cage of those faces, (r, 10 n_v + 7 n_f)
    row-major at ``out[out_offsets[t]:]``: its vertices' 10 numbers each (summed over its
    faces only), then its faces' 7, as the full kernel (``lanes3d``) computes them."""
    n_tasks = len(row_offsets) - 1
    blocks = np.zeros(n_tasks + 1, dtype=np.int64)
    for t in range(n_tasks):
        blocks[t + 1] = blocks[t] + (row_offsets[t + 1] - row_offsets[t] + LANES - 1) // LANES
    for item in prange(blocks[n_tasks]):
        t = np.searchsorted(blocks, item, side="right") - 1
        q0 = (item - blocks[t]) * LANES
        _sub_block(t, q0, cage_points, cage_faces, cage_edges, face_edges, face_sign, frame,
                   loc, grad, etau, em, edge_dir, edge_len, points, row_offsets, rows,
                   face_offsets, faces, vertex_offsets, vertices, edge_offsets, edges,
                   out_offsets, out)


@nb.njit(cache=True, nogil=True)
def _sub_block(t, q0, cage_points, cage_faces, cage_edges, face_edges, face_sign, frame, loc,
               grad, etau, em, edge_dir, edge_len, points, row_offsets, rows, face_offsets,
               faces, vertex_offsets, vertices, edge_offsets, edges, out_offsets, out):
    """One block of at most LANES rows of task t (see :func:`somigliana_sub_rows`)."""
    vs = vertices[vertex_offsets[t]:vertex_offsets[t + 1]]
    fs = faces[face_offsets[t]:face_offsets[t + 1]]
    es = edges[edge_offsets[t]:edge_offsets[t + 1]]
    n_f = len(fs)
    local_faces = np.empty((n_f, 3), dtype=np.int64)
    local_face_edges = np.empty((n_f, 3), dtype=np.int64)
    for j in range(n_f):
        for c in range(3):
            local_faces[j, c] = np.searchsorted(vs, cage_faces[fs[j], c])
            local_face_edges[j, c] = np.searchsorted(es, face_edges[fs[j], c])
    local_edges = np.empty((len(es), 2), dtype=np.int64)
    for j in range(len(es)):
        for c in range(2):
            local_edges[j, c] = np.searchsorted(vs, cage_edges[es[j], c])
    r0 = row_offsets[t]
    n = min(LANES, row_offsets[t + 1] - r0 - q0)
    x = np.empty((n, 3))
    for lane in range(n):
        for a in range(3):
            x[lane, a] = points[rows[r0 + q0 + lane], a]
    width = 10 * len(vs) + 7 * n_f
    buf = row_block(0, cage_points[vs], x, local_faces, local_faces, local_edges,
                 local_face_edges, face_sign[fs], frame[fs], loc[fs], grad[fs], etau[fs],
                 em[fs], edge_dir[es], edge_len[es], width)
    base = out_offsets[t] + q0 * width
    for lane in range(n):
        for k in range(width):
            out[base + lane * width + k] = buf[k, lane]
