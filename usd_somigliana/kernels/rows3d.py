"""Compiled closed-form kernels for 3D cages: Somigliana and Green coordinates, winding numbers.

For every query point the kernels compute, exactly, the per-triangle integrals of
docs/theory.md section 4 with the 2D divergence theorem: each face integral becomes a sum of
1D integrals over its three edges plus a solid-angle term. Quantities that do not depend on
the face are shared: the distance from the point to every cage vertex is computed once, and
every 1D edge integral (f2, E3, E3s, E3ss, ER) once per undirected edge, for the two faces
that use it.

Nothing here is compiled at import: the numba functions compile on first call (or load from
their on-disk cache).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from ..geometry.cage import Cage, as_query_points, validate_cage
from ..geometry.mesh import perpendicular
from ..util import tolerances as tol

FM = {"contract"}
INV_4PI = 1.0 / (4.0 * np.pi)
INV_8PI = 1.0 / (8.0 * np.pi)

#: A face's solid angle is computed by splitting it at the foot of the point on an edge when
#: the point is closer to that edge's interior than 0.1 of its distance to the edge's ends.
#: There the Van Oosterom-Strackee denominator cancels to O(distance) and each face's angle
#: is ill-conditioned (error eps * L / distance); split at the shared foot point, the two
#: faces of the edge make opposite errors that cancel, so sum_f Omega_f = 4 pi to round-off.
SPLIT_RATIO2 = 0.1 ** 2


@dataclass(frozen=True)
class FaceGeometry:
    """Per-face and per-edge constants of a cage, in the layout the kernels read.

    ``frame[f]`` holds the rows u1, u2, n (u1 along the first edge, n the outward normal);
    ``loc[f, j]`` the in-plane coordinates of vertex j (vertex 0 at the origin); ``grad[f, j]``
    the in-plane gradient of the hat function of vertex j; ``etau``/``em`` the in-plane unit
    direction and outward normal of face edge j (from vertex j to j+1); ``edge_dir``/``edge_len``
    the 3D unit direction and length of every undirected edge (from its lower vertex index).
    """

    frame: np.ndarray      # (F, 3, 3)
    loc: np.ndarray        # (F, 3, 2)
    grad: np.ndarray       # (F, 3, 2)
    etau: np.ndarray       # (F, 3, 2)
    em: np.ndarray         # (F, 3, 2)
    edge_dir: np.ndarray   # (E, 3)
    edge_len: np.ndarray   # (E,)


def face_geometry(cage: Cage) -> FaceGeometry:
    """Precompute the per-face frames, local coordinates and hat-function gradients."""
    p, f = cage.points, cage.faces
    p0, p1, p2 = p[f[:, 0]], p[f[:, 1]], p[f[:, 2]]
    n = cage.normals
    u1 = p1 - p0
    u1 /= np.linalg.norm(u1, axis=1)[:, None]
    u2 = np.cross(n, u1)
    frame = np.stack([u1, u2, n], axis=1)
    loc = np.zeros((len(f), 3, 2))
    for j, pj in ((1, p1), (2, p2)):
        d = pj - p0
        loc[:, j, 0] = np.einsum("ij,ij->i", d, u1)
        loc[:, j, 1] = np.einsum("ij,ij->i", d, u2)
    edge = np.roll(loc, -1, axis=1) - loc                      # edge j: vertex j -> j+1
    elen = np.linalg.norm(edge, axis=2)
    etau = edge / elen[..., None]
    em = perpendicular(etau)                                   # right of the edge = outward
    dbl_area = 2.0 * cage.areas
    opp = np.roll(edge, -1, axis=1)                            # edge opposite vertex j
    grad = np.stack([-opp[..., 1], opp[..., 0]], axis=2) / dbl_area[:, None, None]
    ev = p[cage.edges[:, 1]] - p[cage.edges[:, 0]]
    edge_len = np.linalg.norm(ev, axis=1)
    edge_dir = ev / edge_len[:, None]
    return FaceGeometry(frame=np.ascontiguousarray(frame), loc=loc,
                        grad=np.ascontiguousarray(grad), etau=np.ascontiguousarray(etau),
                        em=np.ascontiguousarray(em), edge_dir=edge_dir, edge_len=edge_len)


@njit(cache=True, inline="always")
def _solid_angle(d0x, d0y, d0z, r0, d1x, d1y, d1z, r1, d2x, d2y, d2z, r2):
    # Van Oosterom & Strackee; d_v = t_v - x. Positive on the inner side of an outward face.
    det = (d0x * (d1y * d2z - d1z * d2y) + d0y * (d1z * d2x - d1x * d2z)
           + d0z * (d1x * d2y - d1y * d2x))
    den = (r0 * r1 * r2 + (d0x * d1x + d0y * d1y + d0z * d1z) * r2
           + (d0x * d2x + d0y * d2y + d0z * d2z) * r1 + (d1x * d2x + d1y * d2y + d1z * d2z) * r0)
    if det == 0.0 and den <= 0.0:
        # In the face plane: off the face the solid angle is 0 (on it, the point is refused).
        return 0.0
    return 2.0 * np.arctan2(det, den)


@njit(cache=True)
def _face_solid_angle(f, faces, face_edges, d, R, eq):
    """Solid angle of face f, split at the feet of the point on nearby edges (if any)."""
    nsplit = 0
    for j in range(3):
        if eq[face_edges[f, j], 6] != 0.0:
            nsplit += 1
    if nsplit == 0:
        i0 = faces[f, 0]
        i1 = faces[f, 1]
        i2 = faces[f, 2]
        return _solid_angle(d[i0, 0], d[i0, 1], d[i0, 2], R[i0], d[i1, 0], d[i1, 1], d[i1, 2],
                            R[i1], d[i2, 0], d[i2, 1], d[i2, 2], R[i2])
    # polygon v0 [c0] v1 [c1] v2 [c2], fanned from its first split point; the degenerate
    # triangles (v_j, c_j, v_j+1) left out cancel with the neighbouring face's.
    poly = np.empty((6, 4))
    n = 0
    apex = -1
    for j in range(3):
        i = faces[f, j]
        poly[n, 0] = d[i, 0]
        poly[n, 1] = d[i, 1]
        poly[n, 2] = d[i, 2]
        poly[n, 3] = R[i]
        n += 1
        e = face_edges[f, j]
        if eq[e, 6] != 0.0:
            poly[n, 0] = eq[e, 7]
            poly[n, 1] = eq[e, 8]
            poly[n, 2] = eq[e, 9]
            poly[n, 3] = eq[e, 10]
            if apex < 0:
                apex = n
            n += 1
    total = 0.0
    for k in range(1, n - 1):
        a = (apex + k) % n
        b = (apex + k + 1) % n
        total += _solid_angle(poly[apex, 0], poly[apex, 1], poly[apex, 2], poly[apex, 3],
                              poly[a, 0], poly[a, 1], poly[a, 2], poly[a, 3],
                              poly[b, 0], poly[b, 1], poly[b, 2], poly[b, 3])
    return total


@njit(cache=True)
def _point_distances(x, pts, d, R):
    for v in range(pts.shape[0]):
        dx = pts[v, 0] - x[0]
        dy = pts[v, 1] - x[1]
        dz = pts[v, 2] - x[2]
        d[v, 0] = dx
        d[v, 1] = dy
        d[v, 2] = dz
        R[v] = np.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True, fastmath=FM)
def _edge_integrals(d, R, edges, edge_dir, edge_len, full, eq):
    """1D integrals along every undirected edge, from its first to its second vertex.

    eq[e] = f2, E3, E3s, E3ss, ER, R+ - R-  (s the arclength from the foot of the point),
    then the split flag and (c - x, |c - x|) for the foot c of the point on the edge (see
    _face_solid_angle). All forms are free of cancellation for the sign pattern of (s-, s+).
    """
    for e in range(edges.shape[0]):
        a = edges[e, 0]
        b = edges[e, 1]
        tx = edge_dir[e, 0]
        ty = edge_dir[e, 1]
        tz = edge_dir[e, 2]
        L = edge_len[e]
        ax = d[a, 0]
        ay = d[a, 1]
        az = d[a, 2]
        sm = ax * tx + ay * ty + az * tz
        sp = sm + L
        cx = ay * tz - az * ty
        cy = az * tx - ax * tz
        cz = ax * ty - ay * tx
        rho2 = cx * cx + cy * cy + cz * cz
        Rm = R[a]
        Rp = R[b]
        split = sm < 0.0 and sp > 0.0 and rho2 < SPLIT_RATIO2 * min(Rm, Rp) ** 2
        if split:
            # Near the edge interior every quantity of its two faces is taken from one vector
            # c - x (c the foot of x on the edge), rho2 = |c - x|^2 included, so that both faces
            # see one consistent point and their singular terms cancel.
            cx = ax - sm * tx
            cy = ay - sm * ty
            cz = az - sm * tz
            rho2 = cx * cx + cy * cy + cz * cz
            eq[e, 6] = 1.0
            eq[e, 7] = cx
            eq[e, 8] = cy
            eq[e, 9] = cz
            eq[e, 10] = np.sqrt(rho2)
            eq[e, 11] = -sm
        else:
            eq[e, 6] = 0.0
        if sm >= 0.0:
            f2 = np.log((Rp + sp) / (Rm + sm))
        elif sp <= 0.0:
            f2 = np.log((Rm - sm) / (Rp - sp))
        else:
            f2 = np.log((Rp + sp) * (Rm - sm) / rho2)
        eq[e, 0] = f2
        if not full:
            continue
        if sm > 0.0 or sp < 0.0:
            E3 = L * (sp + sm) / ((sp * Rm + sm * Rp) * Rp * Rm)
        else:
            E3 = (sp / Rp - sm / Rm) / rho2
        dR = L * (sp + sm) / (Rp + Rm)
        eq[e, 1] = E3
        eq[e, 2] = dR / (Rp * Rm)
        eq[e, 3] = f2 - rho2 * E3
        eq[e, 4] = 0.5 * (sp * Rp - sm * Rm + rho2 * f2)
        eq[e, 5] = dR


@njit(cache=True, parallel=True, nogil=True, fastmath=FM)
def _somigliana_kernel(pts, x_all, faces, slots, edges, face_edges, face_sign, frame, loc, grad,
                       etau, em, edge_dir, edge_len, out):
    V = pts.shape[0]
    F = faces.shape[0]
    E = edges.shape[0]
    off = out.shape[1] - 7 * F           # 10 numbers per vertex slot, then 7 per face
    for q in prange(x_all.shape[0]):
        x = x_all[q]
        d = np.empty((V, 3))
        R = np.empty(V)
        eq = np.empty((E, 12))
        _point_distances(x, pts, d, R)
        _edge_integrals(d, R, edges, edge_dir, edge_len, True, eq)
        row = out[q]
        for k in range(off):
            row[k] = 0.0
        for f in range(F):
            i0 = faces[f, 0]
            omega = _face_solid_angle(f, faces, face_edges, d, R, eq)
            # local coordinates of x: p = ((x - t0).u1, (x - t0).u2), h = (x - t0).n
            js = -1
            for j in range(3):
                if eq[face_edges[f, j], 6] != 0.0:
                    js = j
                    break
            if js < 0:
                px = -(d[i0, 0] * frame[f, 0, 0] + d[i0, 1] * frame[f, 0, 1]
                       + d[i0, 2] * frame[f, 0, 2])
                py = -(d[i0, 0] * frame[f, 1, 0] + d[i0, 1] * frame[f, 1, 1]
                       + d[i0, 2] * frame[f, 1, 2])
                h = -(d[i0, 0] * frame[f, 2, 0] + d[i0, 1] * frame[f, 2, 1]
                      + d[i0, 2] * frame[f, 2, 2])
            else:
                # Close to the interior of edge js: take x = c - (c - x) with c the foot on that
                # edge, so h and t of that edge come from the shared vector c - x and the two
                # faces of the edge see one consistent point (their singular terms cancel).
                es = face_edges[f, js]
                sigma = eq[es, 11] if face_sign[f, js] > 0 else edge_len[es] - eq[es, 11]
                dcu = eq[es, 7] * frame[f, 0, 0] + eq[es, 8] * frame[f, 0, 1] + eq[es, 9] * frame[f, 0, 2]
                dcv = eq[es, 7] * frame[f, 1, 0] + eq[es, 8] * frame[f, 1, 1] + eq[es, 9] * frame[f, 1, 2]
                h = -(eq[es, 7] * frame[f, 2, 0] + eq[es, 8] * frame[f, 2, 1]
                      + eq[es, 9] * frame[f, 2, 2])
                px = loc[f, js, 0] + sigma * etau[f, js, 0] - dcu
                py = loc[f, js, 1] + sigma * etau[f, js, 1] - dcv
                t_split = dcu * em[f, js, 0] + dcv * em[f, js, 1]
            hI0 = -omega
            ah = abs(h)
            aw = abs(omega)
            K0 = -ah * aw
            I1x = 0.0
            I1y = 0.0
            I2xx = 0.0
            I2xy = 0.0
            I2yx = 0.0
            I2yy = 0.0
            A1x = 0.0
            A1y = 0.0
            J2xx = hI0
            J2xy = 0.0
            J2yx = 0.0
            J2yy = hI0
            J0 = hI0
            # J3[a][b][c] for a, b, c in {x, y}: 8 entries accumulated explicitly
            j3xxx = 0.0
            j3xxy = 0.0
            j3xyy = 0.0
            j3yxx = 0.0
            j3yxy = 0.0
            j3yyy = 0.0
            for j in range(3):
                e = face_edges[f, j]
                sg = face_sign[f, j]
                f2 = eq[e, 0]
                hE3 = h * eq[e, 1]
                hE3s = h * sg * eq[e, 2]
                hE3ss = h * eq[e, 3]
                dR = sg * eq[e, 5]
                tx = etau[f, j, 0]
                ty = etau[f, j, 1]
                mx = em[f, j, 0]
                my = em[f, j, 1]
                if j == js:
                    t = t_split
                else:
                    t = (loc[f, j, 0] - px) * mx + (loc[f, j, 1] - py) * my
                K0 += t * f2
                I1x -= mx * f2
                I1y -= my * f2
                # I2 = K0 I - sum m (t m f2 + tau dR)^T   (K0 I added after the loop)
                vx = t * mx * f2 + tx * dR
                vy = t * my * f2 + ty * dR
                I2xx -= mx * vx
                I2xy -= mx * vy
                I2yx -= my * vx
                I2yy -= my * vy
                A1x -= mx * hE3
                A1y -= my * hE3
                wx = t * mx * hE3 + tx * hE3s
                wy = t * my * hE3 + ty * hE3s
                J2xx -= mx * wx
                J2xy -= mx * wy
                J2yx -= my * wx
                J2yy -= my * wy
                J0 += t * hE3
                # sum over edges of m_a (t^2 m_b m_c hE3 + t (m_b tau_c + tau_b m_c) hE3s
                #                         + tau_b tau_c hE3ss), needed for bc = xx, xy, yy
                tt = t * t * hE3
                cxx = tt * mx * mx + 2.0 * t * mx * tx * hE3s + tx * tx * hE3ss
                cxy = tt * mx * my + t * (mx * ty + tx * my) * hE3s + tx * ty * hE3ss
                cyy = tt * my * my + 2.0 * t * my * ty * hE3s + ty * ty * hE3ss
                j3xxx -= mx * cxx
                j3xxy -= mx * cxy
                j3xyy -= mx * cyy
                j3yxx -= my * cxx
                j3yxy -= my * cxy
                j3yyy -= my * cyy
            I2xx += K0
            I2yy += K0
            I2s = 0.5 * (I2xy + I2yx)
            J2s = 0.5 * (J2xy + J2yx)
            hI1x = h * I1x
            hI1y = h * I1y
            # + delta_ab h I1_c + delta_ac h I1_b
            j3xxx += 2.0 * hI1x
            j3xxy += hI1y
            j3yxy += hI1x
            j3yyy += 2.0 * hI1y
            # (j3yxx and j3xyy receive no delta term)

            # ---- face terms: psi and Hb = (K0 I - M) / 8pi, M = int r r^T / R^3 ----
            # M local: in-plane I2, in-plane/normal -h I1, normal/normal |h||Omega|
            Lxx = (K0 - I2xx) * INV_8PI
            Lyy = (K0 - I2yy) * INV_8PI
            Lnn = (K0 - ah * aw) * INV_8PI
            Lxy = -I2s * INV_8PI
            Lxn = hI1x * INV_8PI
            Lyn = hI1y * INV_8PI
            u = frame[f]
            base = off + 7 * f
            row[base] = K0 * INV_4PI
            g0, g1, g2, g3, g4, g5 = _rotate_sym(u, Lxx, Lyy, Lnn, Lxy, Lxn, Lyn)
            row[base + 1] = g0
            row[base + 2] = g1
            row[base + 3] = g2
            row[base + 4] = g3
            row[base + 5] = g4
            row[base + 6] = g5
            # Sigma_k (local) = alpha_k M0 + g_kx Mx + g_ky My, each rotated once per face:
            # in-plane alpha J2 + J3 g ; in-plane/normal -h (alpha A1 + J2 g) ;
            # normal/normal alpha J0 + h^2 g.A1
            a0, a1, a2, a3, a4, a5 = _rotate_sym(u, J2xx, J2yy, J0, J2s, -h * A1x, -h * A1y)
            b0, b1, b2, b3, b4, b5 = _rotate_sym(u, j3xxx, j3yxy, h * h * A1x, 0.5 * (j3xxy + j3yxx), -h * J2xx,
                             -h * J2s)
            c0, c1, c2, c3, c4, c5 = _rotate_sym(u, j3xxy, j3yyy, h * h * A1y, 0.5 * (j3xyy + j3yxy), -h * J2s,
                             -h * J2yy)

            # ---- vertex terms ----
            for k in range(3):
                gx = grad[f, k, 0]
                gy = grad[f, k, 1]
                alpha = (1.0 if k == 0 else 0.0) + gx * px + gy * py
                vb = 10 * slots[f, k]
                row[vb] += (alpha * omega - (gx * hI1x + gy * hI1y)) * INV_4PI
                # a (in-plane) = alpha I1 + I2 g ;  w = a x n / 4pi = (a_y u1 - a_x u2) / 4pi
                ax = alpha * I1x + I2xx * gx + I2s * gy
                ay = alpha * I1y + I2s * gx + I2yy * gy
                for c in range(3):
                    row[vb + 1 + c] += (ay * frame[f, 0, c] - ax * frame[f, 1, c]) * INV_4PI
                al = alpha * INV_4PI
                bx = gx * INV_4PI
                by = gy * INV_4PI
                row[vb + 4] += al * a0 + bx * b0 + by * c0
                row[vb + 5] += al * a1 + bx * b1 + by * c1
                row[vb + 6] += al * a2 + bx * b2 + by * c2
                row[vb + 7] += al * a3 + bx * b3 + by * c3
                row[vb + 8] += al * a4 + bx * b4 + by * c4
                row[vb + 9] += al * a5 + bx * b5 + by * c5


@njit(cache=True, inline="always", fastmath=FM)
def _rotate_sym(u, Lxx, Lyy, Lnn, Lxy, Lxn, Lyn):
    """Q^T L Q for a symmetric L given in the face frame (Q rows u1, u2, n = u[0..2]).

    Returns the global xx, yy, zz, xy, xz, yz entries as a tuple (no allocation).
    """
    # W = L Q (rows a = x, y, n of the local frame; columns c = global x, y, z)
    w00 = Lxx * u[0, 0] + Lxy * u[1, 0] + Lxn * u[2, 0]
    w01 = Lxx * u[0, 1] + Lxy * u[1, 1] + Lxn * u[2, 1]
    w02 = Lxx * u[0, 2] + Lxy * u[1, 2] + Lxn * u[2, 2]
    w10 = Lxy * u[0, 0] + Lyy * u[1, 0] + Lyn * u[2, 0]
    w11 = Lxy * u[0, 1] + Lyy * u[1, 1] + Lyn * u[2, 1]
    w12 = Lxy * u[0, 2] + Lyy * u[1, 2] + Lyn * u[2, 2]
    w20 = Lxn * u[0, 0] + Lyn * u[1, 0] + Lnn * u[2, 0]
    w21 = Lxn * u[0, 1] + Lyn * u[1, 1] + Lnn * u[2, 1]
    w22 = Lxn * u[0, 2] + Lyn * u[1, 2] + Lnn * u[2, 2]
    # G = Q^T W
    gxx = u[0, 0] * w00 + u[1, 0] * w10 + u[2, 0] * w20
    gyy = u[0, 1] * w01 + u[1, 1] * w11 + u[2, 1] * w21
    gzz = u[0, 2] * w02 + u[1, 2] * w12 + u[2, 2] * w22
    gxy = u[0, 0] * w01 + u[1, 0] * w11 + u[2, 0] * w21
    gxz = u[0, 0] * w02 + u[1, 0] * w12 + u[2, 0] * w22
    gyz = u[0, 1] * w02 + u[1, 1] * w12 + u[2, 1] * w22
    return gxx, gyy, gzz, gxy, gxz, gyz


@njit(cache=True, parallel=True, nogil=True)
def _green_kernel(pts, x_all, faces, slots, edges, face_edges, frame, loc, grad, em, edge_dir,
                  edge_len, phi, psi):
    V = pts.shape[0]
    F = faces.shape[0]
    E = edges.shape[0]
    for q in prange(x_all.shape[0]):
        x = x_all[q]
        d = np.empty((V, 3))
        R = np.empty(V)
        eq = np.empty((E, 12))
        _point_distances(x, pts, d, R)
        _edge_integrals(d, R, edges, edge_dir, edge_len, False, eq)
        for v in range(phi.shape[1]):
            phi[q, v] = 0.0
        for f in range(F):
            i0 = faces[f, 0]
            omega = _face_solid_angle(f, faces, face_edges, d, R, eq)
            px = -(d[i0, 0] * frame[f, 0, 0] + d[i0, 1] * frame[f, 0, 1] + d[i0, 2] * frame[f, 0, 2])
            py = -(d[i0, 0] * frame[f, 1, 0] + d[i0, 1] * frame[f, 1, 1] + d[i0, 2] * frame[f, 1, 2])
            h = -(d[i0, 0] * frame[f, 2, 0] + d[i0, 1] * frame[f, 2, 1] + d[i0, 2] * frame[f, 2, 2])
            K0 = -abs(h) * abs(omega)
            I1x = 0.0
            I1y = 0.0
            for j in range(3):
                f2 = eq[face_edges[f, j], 0]
                mx = em[f, j, 0]
                my = em[f, j, 1]
                K0 += ((loc[f, j, 0] - px) * mx + (loc[f, j, 1] - py) * my) * f2
                I1x -= mx * f2
                I1y -= my * f2
            psi[q, f] = K0 * INV_4PI
            for k in range(3):
                gx = grad[f, k, 0]
                gy = grad[f, k, 1]
                alpha = (1.0 if k == 0 else 0.0) + gx * px + gy * py
                phi[q, slots[f, k]] += (alpha * omega - h * (gx * I1x + gy * I1y)) * INV_4PI


@njit(cache=True, parallel=True)
def _classify_kernel(pts, x_all, faces, frame, grad, eps, winding, on_cage):
    F = faces.shape[0]
    for q in prange(x_all.shape[0]):
        x = x_all[q]
        w = 0.0
        on = False
        for f in range(F):
            i0 = faces[f, 0]
            i1 = faces[f, 1]
            i2 = faces[f, 2]
            d0x = pts[i0, 0] - x[0]
            d0y = pts[i0, 1] - x[1]
            d0z = pts[i0, 2] - x[2]
            d1x = pts[i1, 0] - x[0]
            d1y = pts[i1, 1] - x[1]
            d1z = pts[i1, 2] - x[2]
            d2x = pts[i2, 0] - x[0]
            d2y = pts[i2, 1] - x[1]
            d2z = pts[i2, 2] - x[2]
            r0 = np.sqrt(d0x * d0x + d0y * d0y + d0z * d0z)
            r1 = np.sqrt(d1x * d1x + d1y * d1y + d1z * d1z)
            r2 = np.sqrt(d2x * d2x + d2y * d2y + d2z * d2z)
            w += _solid_angle(d0x, d0y, d0z, r0, d1x, d1y, d1z, r1, d2x, d2y, d2z, r2)
            h = -(d0x * frame[f, 2, 0] + d0y * frame[f, 2, 1] + d0z * frame[f, 2, 2])
            if abs(h) <= eps and not on:
                px = -(d0x * frame[f, 0, 0] + d0y * frame[f, 0, 1] + d0z * frame[f, 0, 2])
                py = -(d0x * frame[f, 1, 0] + d0y * frame[f, 1, 1] + d0z * frame[f, 1, 2])
                inside = True
                for k in range(3):
                    gx = grad[f, k, 0]
                    gy = grad[f, k, 1]
                    alpha = (1.0 if k == 0 else 0.0) + gx * px + gy * py
                    # alpha / |g| is the signed distance to the edge opposite vertex k
                    if alpha < -eps * np.sqrt(gx * gx + gy * gy):
                        inside = False
                if inside:
                    on = True
        winding[q] = w * INV_4PI
        on_cage[q] = on


def classify(cage: Cage, geo: FaceGeometry, points: np.ndarray):
    """Winding numbers (N,) and on-cage flags (N,) of query points."""
    n = points.shape[0]
    winding = np.empty(n)
    on_cage = np.zeros(n, dtype=np.bool_)
    if n:
        _classify_kernel(cage.points, points, cage.faces, geo.frame, geo.grad,
                         tol.ON_CAGE * cage.size, winding, on_cage)
    return winding, on_cage


def winding_numbers(cage_points, cage_faces, points) -> np.ndarray:
    """Generalized winding numbers (N,) of points with respect to a cage (no validation
    of the points: 1 inside, 0 outside, in between on the cage)."""

    cage = validate_cage(cage_points, cage_faces)
    pts = as_query_points(points, 3)      # (N, 3) finite: the kernel reads 3 columns blindly
    return classify(cage, face_geometry(cage), pts)[0]


def somigliana_chunk(cage: Cage, geo: FaceGeometry, points: np.ndarray, out: np.ndarray) -> None:
    """Fill ``out`` (n, 10 V + 7 F) with the stored Somigliana integrals of ``points``."""
    if points.shape[0] == 0:
        return
    _somigliana_kernel(cage.points, points, cage.faces, cage.faces, cage.edges, cage.face_edges,
                       cage.face_edge_sign, geo.frame, geo.loc, geo.grad, geo.etau, geo.em,
                       geo.edge_dir, geo.edge_len, out)


def green_chunk(cage: Cage, geo: FaceGeometry, points: np.ndarray, phi: np.ndarray,
                psi: np.ndarray) -> None:
    """Fill ``phi`` (n, V) and ``psi`` (n, F) with the Green coordinates of ``points``."""
    if points.shape[0] == 0:
        return
    _green_kernel(cage.points, points, cage.faces, cage.faces, cage.edges, cage.face_edges,
                  geo.frame, geo.loc, geo.grad, geo.em, geo.edge_dir, geo.edge_len, phi, psi)


def _sub_mesh(cage: Cage, faces: np.ndarray):
    """The kernels' mesh arguments for a subset of the faces (sorted indices), the faces keeping
    their vertices, edges and geometry: (points, faces, corner slots, edges, face edges)."""
    verts, local_faces = np.unique(cage.faces[faces], return_inverse=True)
    edges, local_edges = np.unique(cage.face_edges[faces], return_inverse=True)
    slots = np.arange(3 * len(faces), dtype=np.int64).reshape(-1, 3)
    return (np.ascontiguousarray(cage.points[verts]), local_faces.reshape(-1, 3).astype(np.int64),
            slots, np.searchsorted(verts, cage.edges[edges]).astype(np.int64),
            local_edges.reshape(-1, 3).astype(np.int64)), edges


def somigliana_face_terms(cage: Cage, geo: FaceGeometry, points: np.ndarray,
                          faces: np.ndarray, out: np.ndarray) -> None:
    """Fill ``out`` (n, 37 len(faces)) with each listed face's own terms of the Somigliana
    integrals of ``points``: first 10 numbers per face corner (face i, corner j at
    ``10 (3 i + j)``), which the full rows sum into the corner's vertex, then the 7 face
    numbers per face. ``faces`` is sorted; the numbers are the full kernel's."""
    if points.shape[0] == 0:
        return
    mesh, edges = _sub_mesh(cage, faces)
    _somigliana_kernel(mesh[0], points, *mesh[1:], cage.face_edge_sign[faces], geo.frame[faces],
                       geo.loc[faces], geo.grad[faces], geo.etau[faces], geo.em[faces],
                       geo.edge_dir[edges], geo.edge_len[edges], out)


def green_face_terms(cage: Cage, geo: FaceGeometry, points: np.ndarray, faces: np.ndarray,
                     phi: np.ndarray, psi: np.ndarray) -> None:
    """Fill ``phi`` (n, 3 len(faces)) with each listed face's corner terms of the Green
    vertex coordinates (face i, corner j at 3 i + j) and ``psi`` (n, len(faces)) with its
    face coordinate; ``faces`` is sorted."""
    if points.shape[0] == 0:
        return
    mesh, edges = _sub_mesh(cage, faces)
    _green_kernel(mesh[0], points, *mesh[1:], geo.frame[faces], geo.loc[faces], geo.grad[faces],
                  geo.em[faces], geo.edge_dir[edges], geo.edge_len[edges], phi, psi)
