"""The Somigliana rows of many points at once: the closed forms of docs/theory.md section 4
evaluated for a block of points in SIMD lanes.

:mod:`.rows3d` evaluates one point at a time; this kernel evaluates ``rows3d.LANES`` points at
once. Every per-point quantity is stored with the points as its last, contiguous axis
(``d[v, :, lane]``, ``eq[e, k, lane]``), and each step is a loop over the lanes with no branch
and no call, which the compiler turns into vector instructions: the branches of the scalar
kernel become selects, and the solid angle's arctangent a polynomial (``rows3d.atan2_poly``).
The logarithms of the edge integrals stay calls to the C library, in a loop of their own.

The scalar kernel splits a face at the foot of the point on an edge when the point is close
to that edge's interior (``SPLIT_RATIO2`` in :mod:`.rows3d`). Such (point, face) pairs are rare;
the lanes leave them out and the scalar path (:func:`.rows3d.face_terms`) fills them in, so a
row is the scalar kernel's up to round-off (docs/theory.md section 4, "Evaluation").

Nothing here is compiled at import: the numba functions compile on first call (or load from
their on-disk cache).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..geometry.cage import Cage
from .rows3d import (
    FM,
    LANES,
    SPLIT_RATIO2,
    FaceGeometry,
    add_face,
    edge_integrals,
    edge_terms,
    face_constants,
    face_terms,
    face_write,
    solid_angle_lanes,
    sub_mesh,
)


@njit(cache=True, inline="always", fastmath=FM, error_model="numpy")
def _distances(pts, x_all, q0, n, d, R):
    for v in range(pts.shape[0]):
        p0 = pts[v, 0]
        p1 = pts[v, 1]
        p2 = pts[v, 2]
        for lane in range(n):
            dx = p0 - x_all[q0 + lane, 0]
            dy = p1 - x_all[q0 + lane, 1]
            dz = p2 - x_all[q0 + lane, 2]
            d[v, 0, lane] = dx
            d[v, 1, lane] = dy
            d[v, 2, lane] = dz
            R[v, lane] = np.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True, inline="always", fastmath=FM, error_model="numpy")
def _edges_lanes(d, R, edges, edge_dir, edge_len, n, eq, logs):
    """rows3d.edge_integrals for every lane, unsplit: eq[e] = (f2, E3, E3s, E3ss, rho2, dR,
    split flag). Returns the number of split (edge, lane) pairs."""
    E = edges.shape[0]
    for e in range(E):
        a = edges[e, 0]
        b = edges[e, 1]
        tx = edge_dir[e, 0]
        ty = edge_dir[e, 1]
        tz = edge_dir[e, 2]
        L = edge_len[e]
        for lane in range(n):
            ax = d[a, 0, lane]
            ay = d[a, 1, lane]
            az = d[a, 2, lane]
            sm = ax * tx + ay * ty + az * tz
            sp = sm + L
            cx = ay * tz - az * ty
            cy = az * tx - ax * tz
            cz = ax * ty - ay * tx
            rho2 = cx * cx + cy * cy + cz * cz
            Rm = R[a, lane]
            Rp = R[b, lane]
            mn = min(Rm, Rp)
            split = (sm < 0.0) & (sp > 0.0) & (rho2 < SPLIT_RATIO2 * mn * mn)
            eq[e, 6, lane] = 1.0 if split else 0.0
            ahead = sm >= 0.0
            behind = sp <= 0.0
            num = (Rp + sp) if ahead else ((Rm - sm) if behind else (Rp + sp) * (Rm - sm))
            den = (Rm + sm) if ahead else ((Rp - sp) if behind else rho2)
            logs[e, lane] = num / den
            outer = (sm > 0.0) | (sp < 0.0)
            E3 = (L * (sp + sm) / ((sp * Rm + sm * Rp) * Rp * Rm) if outer
                  else (sp / Rp - sm / Rm) / rho2)
            dR = L * (sp + sm) / (Rp + Rm)
            eq[e, 1, lane] = E3
            eq[e, 2, lane] = dR / (Rp * Rm)
            eq[e, 4, lane] = rho2
            eq[e, 5, lane] = dR
    nsplit = 0.0
    for e in range(E):
        for lane in range(n):
            logs[e, lane] = np.log(logs[e, lane])
        for lane in range(n):
            eq[e, 0, lane] = logs[e, lane]
            eq[e, 3, lane] = logs[e, lane] - eq[e, 4, lane] * eq[e, 1, lane]
            nsplit += eq[e, 6, lane]
    return nsplit


@njit(cache=True, inline="always", fastmath=FM, error_model="numpy")
def _face_lanes(f, faces, face_edges, face_sign, frame, loc, grad, etau, em, d, R, eq, n, fo,
                keep):
    """Face f's 37 numbers for every lane into ``fo[:, lane]``; ``keep[lane]`` is False where
    one of its edges is split (those lanes are the scalar path's)."""
    i0 = faces[f, 0]
    i1 = faces[f, 1]
    i2 = faces[f, 2]
    e0 = face_edges[f, 0]
    e1 = face_edges[f, 1]
    e2 = face_edges[f, 2]
    g0 = float(face_sign[f, 0])
    g1 = float(face_sign[f, 1])
    g2 = float(face_sign[f, 2])
    u, g, lc, tm = face_constants(f, frame, grad, loc, etau, em)
    for lane in range(n):
        keep[lane] = (eq[e0, 6, lane] + eq[e1, 6, lane] + eq[e2, 6, lane]) == 0.0
    for lane in range(n):
        omega = solid_angle_lanes(d[i0, 0, lane], d[i0, 1, lane], d[i0, 2, lane], R[i0, lane],
                                   d[i1, 0, lane], d[i1, 1, lane], d[i1, 2, lane], R[i1, lane],
                                   d[i2, 0, lane], d[i2, 1, lane], d[i2, 2, lane], R[i2, lane])
        px = -(d[i0, 0, lane] * u[0] + d[i0, 1, lane] * u[1] + d[i0, 2, lane] * u[2])
        py = -(d[i0, 0, lane] * u[3] + d[i0, 1, lane] * u[4] + d[i0, 2, lane] * u[5])
        h = -(d[i0, 0, lane] * u[6] + d[i0, 1, lane] * u[7] + d[i0, 2, lane] * u[8])
        t0 = (lc[0] - px) * tm[2] + (lc[1] - py) * tm[3]
        t1 = (lc[2] - px) * tm[6] + (lc[3] - py) * tm[7]
        t2 = (lc[4] - px) * tm[10] + (lc[5] - py) * tm[11]
        s0 = edge_terms(h, t0, eq[e0, 0, lane], eq[e0, 1, lane], g0 * eq[e0, 2, lane],
                         eq[e0, 3, lane], g0 * eq[e0, 5, lane], tm[0], tm[1], tm[2], tm[3])
        s1 = edge_terms(h, t1, eq[e1, 0, lane], eq[e1, 1, lane], g1 * eq[e1, 2, lane],
                         eq[e1, 3, lane], g1 * eq[e1, 5, lane], tm[4], tm[5], tm[6], tm[7])
        s2 = edge_terms(h, t2, eq[e2, 0, lane], eq[e2, 1, lane], g2 * eq[e2, 2, lane],
                         eq[e2, 3, lane], g2 * eq[e2, 5, lane], tm[8], tm[9], tm[10], tm[11])
        face_write(fo, lane, u, g, h, omega, px, py, s0, s1, s2)


@njit(cache=True, inline="always", fastmath=FM, error_model="numpy")
def _add_lanes(buf, fo, keep, base, vb0, vb1, vb2, n):
    """add_face for every lane: a face's numbers into ``buf[:, lane]``, zero where not kept."""
    for k in range(7):
        for lane in range(n):
            buf[base + k, lane] = fo[k, lane] if keep[lane] else 0.0
    for k in range(10):
        for lane in range(n):
            buf[vb0 + k, lane] += fo[7 + k, lane] if keep[lane] else 0.0
        for lane in range(n):
            buf[vb1 + k, lane] += fo[17 + k, lane] if keep[lane] else 0.0
        for lane in range(n):
            buf[vb2 + k, lane] += fo[27 + k, lane] if keep[lane] else 0.0


@njit(cache=True, fastmath=FM, error_model="numpy")
def _split_faces(pts, faces, slots, edges, face_edges, face_sign, frame, loc, grad, etau, em,
                 edge_dir, edge_len, d, R, eq, n, off, buf):
    """The scalar path for the lanes with a split edge: their faces next to one, into buf."""
    V = pts.shape[0]
    E = edges.shape[0]
    d1 = np.empty((V, 3))
    R1 = np.empty(V)
    eq1 = np.empty((E, 12))
    fo = np.empty((37, 1))
    for lane in range(n):
        split = False
        for e in range(E):
            split = split or eq[e, 6, lane] != 0.0
        if not split:
            continue
        for v in range(V):
            d1[v, 0] = d[v, 0, lane]
            d1[v, 1] = d[v, 1, lane]
            d1[v, 2] = d[v, 2, lane]
            R1[v] = R[v, lane]
        edge_integrals(d1, R1, edges, edge_dir, edge_len, True, eq1)
        row = buf[:, lane]
        for f in range(faces.shape[0]):
            if eq1[face_edges[f, 0], 6] + eq1[face_edges[f, 1], 6] + eq1[face_edges[f, 2], 6] == 0:
                continue
            face_terms(f, faces, face_edges, face_sign, frame, loc, grad, etau, em, edge_len,
                       d1, R1, eq1, fo, 0)
            add_face(row, fo, 0, off + 7 * f, slots, f)


@njit(cache=True, nogil=True, fastmath=FM, error_model="numpy")
def row_block(q0, pts, x_all, faces, slots, edges, face_edges, face_sign, frame, loc, grad, etau,
           em, edge_dir, edge_len, B):
    """(B, LANES) float64: the rows of points q0 .. q0 + LANES (or the last point), one per
    column. Its arguments do not depend on the stored dtype, so this, the costly part to
    compile (about 20 s), compiles once for float32 and float64 bindings alike."""
    V = pts.shape[0]
    E = edges.shape[0]
    off = B - 7 * faces.shape[0]
    n = min(LANES, x_all.shape[0] - q0)
    d = np.empty((V, 3, LANES))
    R = np.empty((V, LANES))
    eq = np.empty((E, 7, LANES))
    logs = np.empty((E, LANES))
    _distances(pts, x_all, q0, n, d, R)
    nsplit = _edges_lanes(d, R, edges, edge_dir, edge_len, n, eq, logs)
    buf = np.empty((B, LANES))
    for k in range(off):
        for lane in range(n):
            buf[k, lane] = 0.0
    fo = np.empty((37, LANES))
    keep = np.empty(LANES, dtype=np.bool_)
    for f in range(faces.shape[0]):
        _face_lanes(f, faces, face_edges, face_sign, frame, loc, grad, etau, em, d, R, eq, n,
                    fo, keep)
        _add_lanes(buf, fo, keep, off + 7 * f, 10 * slots[f, 0], 10 * slots[f, 1],
                   10 * slots[f, 2], n)
    if nsplit > 0.0:
        _split_faces(pts, faces, slots, edges, face_edges, face_sign, frame, loc, grad, etau, em,
                     edge_dir, edge_len, d, R, eq, n, off, buf)
    return buf


@njit(cache=True, parallel=True, nogil=True)
def _somigliana_lanes(pts, x_all, faces, slots, edges, face_edges, face_sign, frame, loc, grad,
                      etau, em, edge_dir, edge_len, out):
    B = out.shape[1]
    for b in prange((x_all.shape[0] + LANES - 1) // LANES):
        q0 = b * LANES
        buf = row_block(q0, pts, x_all, faces, slots, edges, face_edges, face_sign, frame, loc,
                     grad, etau, em, edge_dir, edge_len, B)
        for lane in range(min(LANES, x_all.shape[0] - q0)):
            row = out[q0 + lane]
            for k in range(B):
                row[k] = buf[k, lane]      # rounded here once when ``out`` is float32


def somigliana_chunk(cage: Cage, geo: FaceGeometry, points: np.ndarray, out: np.ndarray) -> None:
    """Fill ``out`` (n, 10 V + 7 F), float64 or float32, with the stored Somigliana integrals
    of ``points`` (computed in float64, rounded once when stored)."""
    if points.shape[0] == 0:
        return
    _somigliana_lanes(cage.points, points, cage.faces, cage.faces, cage.edges, cage.face_edges,
                      cage.face_edge_sign, geo.frame, geo.loc, geo.grad, geo.etau, geo.em,
                      geo.edge_dir, geo.edge_len, out)


def somigliana_face_terms(cage: Cage, geo: FaceGeometry, points: np.ndarray,
                          faces: np.ndarray, out: np.ndarray) -> None:
    """Fill ``out`` (n, 37 len(faces)) with each listed face's own terms of the Somigliana
    integrals of ``points``: first 10 numbers per face corner (face i, corner j at
    ``10 (3 i + j)``), which the full rows sum into the corner's vertex, then the 7 face
    numbers per face. ``faces`` is sorted; the numbers are the full kernel's."""
    if points.shape[0] == 0:
        return
    mesh, edges = sub_mesh(cage, faces)
    _somigliana_lanes(mesh[0], points, *mesh[1:], cage.face_edge_sign[faces], geo.frame[faces],
                      geo.loc[faces], geo.grad[faces], geo.etau[faces], geo.em[faces],
                      geo.edge_dir[edges], geo.edge_len[edges], out)
