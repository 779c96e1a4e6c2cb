"""Compiled closed-form kernels for 3D cages: Somigliana and Green coordinates, winding numbers.

For every query point the kernels compute, exactly, the per-triangle integrals of
docs/theory.md section 4 with the 2D divergence theorem: each face integral becomes a sum of
1D integrals over its three edges plus a solid-angle term. Quantities that do not depend on
the face are shared: the distance from the point to every cage vertex is computed once, and
every 1D edge integral (f2, E3, E3s, E3ss, ER) once per undirected edge, for the two faces
that use it.

The Somigliana rows here go one point at a time: binds use the same per-face closed forms
(``face_terms`` and what it calls) in SIMD lanes, from :mod:`.lanes3d`, and these rows are what
that kernel is tested against. The winding numbers run in lanes here (``_classify_block``),
with the polynomial arctangent ``atan2_poly``.

Nothing here is compiled at import: the numba functions compile on first call (or load from
their on-disk cache).
"""

from __future__ import annotations

import math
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

#: Points per block of the kernels that run in SIMD lanes (the rows in lanes3d, the winding
#: numbers here): the stride of the lane axis of their scratch. Blocks of 32 let the
#: compiler run 8-wide vectors several times per loop; blocks of 8 and 16 measured 1.3x and
#: 1.1x slower per (point, face) pair on the paper's scene, and a block's scratch (about
#: (10 V + 7 F) * 256 bytes) still sits in a core's cache. A block's lanes past the last point
#: are not computed.
LANES = 32

#: (atan(sqrt z) / sqrt z - 1) / z = -1/3 + z/5 - ... on 0 <= z <= tan(pi/8)^2: the least
#: squares fit of degree 11 on 400 Chebyshev nodes (computed with 40 digits), largest error
#: 1.9e-17 there. ``atan2_poly`` is within 3 units in the last place of the C library's.
ATAN_POLY = (-0.3333333333333333, 0.1999999999999981, -0.14285714285661172,
             0.11111111105277102, -0.09090908759150944, 0.07692296528186224,
             -0.06666427474809959, 0.05878957114602006, -0.05230650466327199,
             0.04552443484766285, -0.0345913892781874, 0.01630779074543549)
_A0, _A1, _A2, _A3, _A4, _A5, _A6, _A7, _A8, _A9, _A10, _A11 = ATAN_POLY
TAN_PI_8 = math.sqrt(2.0) - 1.0


@njit(cache=True, inline="always", fastmath=FM, error_model="numpy")
def atan2_poly(y, x):
    """atan2(y, x) without a branch: reduced to atan(r), |r| <= tan(pi/8), by the octant
    symmetries, then a polynomial."""
    ax = abs(x)
    ay = abs(y)
    swap = ay > ax
    hi = ay if swap else ax
    lo = ax if swap else ay
    t = lo / hi if hi > 0.0 else 0.0
    big = t > TAN_PI_8
    r = (t - 1.0) / (t + 1.0) if big else t          # atan t = pi/4 + atan r
    z = r * r
    p = _A11
    p = p * z + _A10
    p = p * z + _A9
    p = p * z + _A8
    p = p * z + _A7
    p = p * z + _A6
    p = p * z + _A5
    p = p * z + _A4
    p = p * z + _A3
    p = p * z + _A2
    p = p * z + _A1
    p = p * z + _A0
    a = r + r * z * p
    a = a + 0.25 * np.pi if big else a
    a = 0.5 * np.pi - a if swap else a
    a = np.pi - a if math.copysign(1.0, x) < 0.0 else a      # x = -0 included, as in C
    return math.copysign(a, y)


@njit(cache=True, fastmath=FM, error_model="numpy")
def atan2_array(y, x, out):
    """``out = atan2_poly(y, x)`` over 1-D arrays (for the tests)."""
    for i in range(y.shape[0]):
        out[i] = atan2_poly(y[i], x[i])


@njit(cache=True, inline="always", error_model="numpy")
def solid_angle_lanes(d0x, d0y, d0z, r0, d1x, d1y, d1z, r1, d2x, d2y, d2z, r2):
    """Van Oosterom & Strackee as _solid_angle, with the polynomial arctangent and no branch
    (inlined, so that the lanes' loops stay free of calls: it takes the caller's fast-math
    flags)."""
    det = (d0x * (d1y * d2z - d1z * d2y) + d0y * (d1z * d2x - d1x * d2z)
           + d0z * (d1x * d2y - d1y * d2x))
    den = (r0 * r1 * r2 + (d0x * d1x + d0y * d1y + d0z * d1z) * r2
           + (d0x * d2x + d0y * d2y + d0z * d2z) * r1 + (d1x * d2x + d1y * d2y + d1z * d2z) * r0)
    w = 2.0 * atan2_poly(det, den)
    return 0.0 if (det == 0.0) & (den <= 0.0) else w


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
def edge_integrals(d, R, edges, edge_dir, edge_len, full, eq):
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


@njit(cache=True, inline="always", fastmath=FM, error_model="numpy")
def edge_terms(h, t, f2, E3, E3s, E3ss, dR, tx, ty, mx, my):
    """One face edge's share of the 20 in-plane sums of docs/theory.md section 4 (``E3s`` and
    ``dR`` carry the edge's orientation in the face): K0, I1 (2), I2 (4), A1 (2), J2 (4), J0,
    then sum m_a (t^2 m_b m_c hE3 + t (m_b tau_c + tau_b m_c) hE3s + tau_b tau_c hE3ss) for
    (a, bc) = (x, xx), (x, xy), (x, yy), (y, xx), (y, xy), (y, yy)."""
    hE3 = h * E3
    hE3s = h * E3s
    hE3ss = h * E3ss
    vx = t * mx * f2 + tx * dR
    vy = t * my * f2 + ty * dR
    wx = t * mx * hE3 + tx * hE3s
    wy = t * my * hE3 + ty * hE3s
    tt = t * t * hE3
    cxx = tt * mx * mx + 2.0 * t * mx * tx * hE3s + tx * tx * hE3ss
    cxy = tt * mx * my + t * (mx * ty + tx * my) * hE3s + tx * ty * hE3ss
    cyy = tt * my * my + 2.0 * t * my * ty * hE3s + ty * ty * hE3ss
    return (t * f2, -mx * f2, -my * f2, -mx * vx, -mx * vy, -my * vx, -my * vy,
            -mx * hE3, -my * hE3, -mx * wx, -mx * wy, -my * wx, -my * wy, t * hE3,
            -mx * cxx, -mx * cxy, -mx * cyy, -my * cxx, -my * cxy, -my * cyy)


@njit(cache=True, inline="always", fastmath=FM)
def _rotate_sym(u, Lxx, Lyy, Lnn, Lxy, Lxn, Lyn):
    """Q^T L Q for a symmetric L given in the face frame; ``u`` the 9 entries of Q row by row
    (rows u1, u2, n). Returns the global xx, yy, zz, xy, xz, yz entries."""
    w00 = Lxx * u[0] + Lxy * u[3] + Lxn * u[6]
    w01 = Lxx * u[1] + Lxy * u[4] + Lxn * u[7]
    w02 = Lxx * u[2] + Lxy * u[5] + Lxn * u[8]
    w10 = Lxy * u[0] + Lyy * u[3] + Lyn * u[6]
    w11 = Lxy * u[1] + Lyy * u[4] + Lyn * u[7]
    w12 = Lxy * u[2] + Lyy * u[5] + Lyn * u[8]
    w20 = Lxn * u[0] + Lyn * u[3] + Lnn * u[6]
    w21 = Lxn * u[1] + Lyn * u[4] + Lnn * u[7]
    w22 = Lxn * u[2] + Lyn * u[5] + Lnn * u[8]
    return (u[0] * w00 + u[3] * w10 + u[6] * w20, u[1] * w01 + u[4] * w11 + u[7] * w21,
            u[2] * w02 + u[5] * w12 + u[8] * w22, u[0] * w01 + u[3] * w11 + u[6] * w21,
            u[0] * w02 + u[3] * w12 + u[6] * w22, u[1] * w02 + u[4] * w12 + u[7] * w22)


@njit(cache=True, inline="always", fastmath=FM, error_model="numpy")
def _corner_write(dst, col, r, alpha, gx, gy, omega, hI1x, hI1y, I1x, I1y, I2xx, I2s, I2yy, u,
                  a, b, c):
    """The 10 numbers of one face corner (hat function alpha, in-plane gradient g) into
    ``dst[r:r + 10, col]``: its scalar, w = (alpha I1 + I2 g) x n / 4pi, and its Sigma."""
    ax = alpha * I1x + I2xx * gx + I2s * gy
    ay = alpha * I1y + I2s * gx + I2yy * gy
    al = alpha * INV_4PI
    bx = gx * INV_4PI
    by = gy * INV_4PI
    dst[r, col] = (alpha * omega - (gx * hI1x + gy * hI1y)) * INV_4PI
    dst[r + 1, col] = (ay * u[0] - ax * u[3]) * INV_4PI
    dst[r + 2, col] = (ay * u[1] - ax * u[4]) * INV_4PI
    dst[r + 3, col] = (ay * u[2] - ax * u[5]) * INV_4PI
    for k in range(6):
        dst[r + 4 + k, col] = al * a[k] + bx * b[k] + by * c[k]


@njit(cache=True, inline="always", fastmath=FM, error_model="numpy")
def face_write(dst, col, u, g, h, omega, px, py, s0, s1, s2):
    """One face's 37 numbers at one point into ``dst[0:37, col]``: its 7 face numbers, then
    10 per corner. ``u`` the face frame (9), ``g`` the corners' hat gradients (6), (px, py, h)
    the point in the face frame, ``omega`` the face's solid angle, s0..s2 its edges' sums."""
    ah = abs(h)
    aw = abs(omega)
    K0 = -ah * aw + s0[0] + s1[0] + s2[0]
    I1x = s0[1] + s1[1] + s2[1]
    I1y = s0[2] + s1[2] + s2[2]
    # I2 = K0 I - sum m (t m f2 + tau dR)^T
    I2xx = s0[3] + s1[3] + s2[3] + K0
    I2s = 0.5 * (s0[4] + s1[4] + s2[4] + s0[5] + s1[5] + s2[5])
    I2yy = s0[6] + s1[6] + s2[6] + K0
    A1x = s0[7] + s1[7] + s2[7]
    A1y = s0[8] + s1[8] + s2[8]
    J2xx = -omega + s0[9] + s1[9] + s2[9]
    J2s = 0.5 * (s0[10] + s1[10] + s2[10] + s0[11] + s1[11] + s2[11])
    J2yy = -omega + s0[12] + s1[12] + s2[12]
    J0 = -omega + s0[13] + s1[13] + s2[13]
    hI1x = h * I1x
    hI1y = h * I1y
    # J3[a][b][c] + delta_ab h I1_c + delta_ac h I1_b (j3yxx and j3xyy receive no delta term)
    j3xxx = s0[14] + s1[14] + s2[14] + 2.0 * hI1x
    j3xxy = s0[15] + s1[15] + s2[15] + hI1y
    j3xyy = s0[16] + s1[16] + s2[16]
    j3yxx = s0[17] + s1[17] + s2[17]
    j3yxy = s0[18] + s1[18] + s2[18] + hI1x
    j3yyy = s0[19] + s1[19] + s2[19] + 2.0 * hI1y
    # face terms: psi and Hb = (K0 I - M) / 8pi, M = int r r^T / R^3, in the face frame:
    # in-plane I2, in-plane/normal -h I1, normal/normal |h||Omega|
    dst[0, col] = K0 * INV_4PI
    gf = _rotate_sym(u, (K0 - I2xx) * INV_8PI, (K0 - I2yy) * INV_8PI, (K0 - ah * aw) * INV_8PI,
                     -I2s * INV_8PI, hI1x * INV_8PI, hI1y * INV_8PI)
    for k in range(6):
        dst[1 + k, col] = gf[k]
    # Sigma_k (local) = alpha_k M0 + g_kx Mx + g_ky My, each rotated once per face: in-plane
    # alpha J2 + J3 g ; in-plane/normal -h (alpha A1 + J2 g) ; normal/normal alpha J0 + h^2 g.A1
    a = _rotate_sym(u, J2xx, J2yy, J0, J2s, -h * A1x, -h * A1y)
    b = _rotate_sym(u, j3xxx, j3yxy, h * h * A1x, 0.5 * (j3xxy + j3yxx), -h * J2xx, -h * J2s)
    c = _rotate_sym(u, j3xxy, j3yyy, h * h * A1y, 0.5 * (j3xyy + j3yxy), -h * J2s, -h * J2yy)
    _corner_write(dst, col, 7, 1.0 + g[0] * px + g[1] * py, g[0], g[1], omega, hI1x, hI1y,
                  I1x, I1y, I2xx, I2s, I2yy, u, a, b, c)
    _corner_write(dst, col, 17, g[2] * px + g[3] * py, g[2], g[3], omega, hI1x, hI1y,
                  I1x, I1y, I2xx, I2s, I2yy, u, a, b, c)
    _corner_write(dst, col, 27, g[4] * px + g[5] * py, g[4], g[5], omega, hI1x, hI1y,
                  I1x, I1y, I2xx, I2s, I2yy, u, a, b, c)


@njit(cache=True)
def face_constants(f, frame, grad, loc, etau, em):
    """Face f's constants as tuples: its frame (9), hat gradients (6), corner locations (6),
    and per edge (tau, m) (12)."""
    u = (frame[f, 0, 0], frame[f, 0, 1], frame[f, 0, 2], frame[f, 1, 0], frame[f, 1, 1],
         frame[f, 1, 2], frame[f, 2, 0], frame[f, 2, 1], frame[f, 2, 2])
    g = (grad[f, 0, 0], grad[f, 0, 1], grad[f, 1, 0], grad[f, 1, 1], grad[f, 2, 0], grad[f, 2, 1])
    lc = (loc[f, 0, 0], loc[f, 0, 1], loc[f, 1, 0], loc[f, 1, 1], loc[f, 2, 0], loc[f, 2, 1])
    tm = (etau[f, 0, 0], etau[f, 0, 1], em[f, 0, 0], em[f, 0, 1], etau[f, 1, 0], etau[f, 1, 1],
          em[f, 1, 0], em[f, 1, 1], etau[f, 2, 0], etau[f, 2, 1], em[f, 2, 0], em[f, 2, 1])
    return u, g, lc, tm


@njit(cache=True, fastmath=FM, error_model="numpy")
def face_terms(f, faces, face_edges, face_sign, frame, loc, grad, etau, em, edge_len, d, R, eq,
               dst, col):
    """Face f's 37 numbers at one point (``d``, ``R``, ``eq`` its scratch from
    _point_distances and edge_integrals) into ``dst[0:37, col]``, split at the foot of the
    point on a nearby edge (see edge_integrals)."""
    i0 = faces[f, 0]
    omega = _face_solid_angle(f, faces, face_edges, d, R, eq)
    # local coordinates of x: p = ((x - t0).u1, (x - t0).u2), h = (x - t0).n
    js = -1
    for j in range(3):
        if eq[face_edges[f, j], 6] != 0.0:
            js = j
            break
    t_split = 0.0
    if js < 0:
        px = -(d[i0, 0] * frame[f, 0, 0] + d[i0, 1] * frame[f, 0, 1] + d[i0, 2] * frame[f, 0, 2])
        py = -(d[i0, 0] * frame[f, 1, 0] + d[i0, 1] * frame[f, 1, 1] + d[i0, 2] * frame[f, 1, 2])
        h = -(d[i0, 0] * frame[f, 2, 0] + d[i0, 1] * frame[f, 2, 1] + d[i0, 2] * frame[f, 2, 2])
    else:
        # Close to the interior of edge js: take x = c - (c - x) with c the foot on that edge,
        # so h and t of that edge come from the shared vector c - x and the two faces of the
        # edge see one consistent point (their singular terms cancel).
        es = face_edges[f, js]
        sigma = eq[es, 11] if face_sign[f, js] > 0 else edge_len[es] - eq[es, 11]
        dcu = eq[es, 7] * frame[f, 0, 0] + eq[es, 8] * frame[f, 0, 1] + eq[es, 9] * frame[f, 0, 2]
        dcv = eq[es, 7] * frame[f, 1, 0] + eq[es, 8] * frame[f, 1, 1] + eq[es, 9] * frame[f, 1, 2]
        h = -(eq[es, 7] * frame[f, 2, 0] + eq[es, 8] * frame[f, 2, 1] + eq[es, 9] * frame[f, 2, 2])
        px = loc[f, js, 0] + sigma * etau[f, js, 0] - dcu
        py = loc[f, js, 1] + sigma * etau[f, js, 1] - dcv
        t_split = dcu * em[f, js, 0] + dcv * em[f, js, 1]
    u, g, lc, tm = face_constants(f, frame, grad, loc, etau, em)
    e0 = face_edges[f, 0]
    e1 = face_edges[f, 1]
    e2 = face_edges[f, 2]
    g0 = float(face_sign[f, 0])
    g1 = float(face_sign[f, 1])
    g2 = float(face_sign[f, 2])
    t0 = t_split if js == 0 else (lc[0] - px) * tm[2] + (lc[1] - py) * tm[3]
    t1 = t_split if js == 1 else (lc[2] - px) * tm[6] + (lc[3] - py) * tm[7]
    t2 = t_split if js == 2 else (lc[4] - px) * tm[10] + (lc[5] - py) * tm[11]
    s0 = edge_terms(h, t0, eq[e0, 0], eq[e0, 1], g0 * eq[e0, 2], eq[e0, 3], g0 * eq[e0, 5],
                     tm[0], tm[1], tm[2], tm[3])
    s1 = edge_terms(h, t1, eq[e1, 0], eq[e1, 1], g1 * eq[e1, 2], eq[e1, 3], g1 * eq[e1, 5],
                     tm[4], tm[5], tm[6], tm[7])
    s2 = edge_terms(h, t2, eq[e2, 0], eq[e2, 1], g2 * eq[e2, 2], eq[e2, 3], g2 * eq[e2, 5],
                     tm[8], tm[9], tm[10], tm[11])
    face_write(dst, col, u, g, h, omega, px, py, s0, s1, s2)


@njit(cache=True)
def add_face(row, fo, fcol, base, slots, f):
    """Set face f's 7 numbers and add its corners' 10 numbers each (``fo[:, fcol]``) into a
    row (``base`` where its face numbers start)."""
    for k in range(7):
        row[base + k] = fo[k, fcol]
    for c in range(3):
        vb = 10 * slots[f, c]
        for k in range(10):
            row[vb + k] += fo[7 + 10 * c + k, fcol]


@njit(cache=True, parallel=True, nogil=True, fastmath=FM, error_model="numpy")
def _somigliana_kernel(pts, x_all, faces, slots, edges, face_edges, face_sign, frame, loc, grad,
                       etau, em, edge_dir, edge_len, out):
    V = pts.shape[0]
    F = faces.shape[0]
    E = edges.shape[0]
    off = out.shape[1] - 7 * F           # 10 numbers per vertex slot, then 7 per face
    for q in prange(x_all.shape[0]):
        d = np.empty((V, 3))
        R = np.empty(V)
        eq = np.empty((E, 12))
        fo = np.empty((37, 1))
        _point_distances(x_all[q], pts, d, R)
        edge_integrals(d, R, edges, edge_dir, edge_len, True, eq)
        row = out[q]
        for k in range(off):
            row[k] = 0.0
        for f in range(F):
            face_terms(f, faces, face_edges, face_sign, frame, loc, grad, etau, em, edge_len,
                       d, R, eq, fo, 0)
            add_face(row, fo, 0, off + 7 * f, slots, f)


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
        edge_integrals(d, R, edges, edge_dir, edge_len, False, eq)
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


@njit(cache=True, error_model="numpy")
def _classify_block(q0, pts, x_all, faces, frame, grad, eps, winding, on_cage):
    """Winding numbers and on-cage flags of points q0 .. q0 + LANES, in lanes (see lanes3d)."""
    n = min(LANES, x_all.shape[0] - q0)
    xs = np.empty((3, LANES))
    w = np.zeros(LANES)
    on = np.zeros(LANES)
    for lane in range(n):
        for c in range(3):
            xs[c, lane] = x_all[q0 + lane, c]
    for f in range(faces.shape[0]):
        a = pts[faces[f, 0]]
        b = pts[faces[f, 1]]
        c = pts[faces[f, 2]]
        ax, ay, az, bx, by, bz, cx, cy, cz = a[0], a[1], a[2], b[0], b[1], b[2], c[0], c[1], c[2]
        u = frame[f]
        g = grad[f]
        u0x, u0y, u0z, u1x, u1y, u1z = u[0, 0], u[0, 1], u[0, 2], u[1, 0], u[1, 1], u[1, 2]
        nx, ny, nz = u[2, 0], u[2, 1], u[2, 2]
        g0x, g0y, g1x, g1y, g2x, g2y = g[0, 0], g[0, 1], g[1, 0], g[1, 1], g[2, 0], g[2, 1]
        # alpha_k / |g_k| is the signed distance to the edge opposite corner k
        m0 = -eps * math.sqrt(g0x * g0x + g0y * g0y)
        m1 = -eps * math.sqrt(g1x * g1x + g1y * g1y)
        m2 = -eps * math.sqrt(g2x * g2x + g2y * g2y)
        for lane in range(n):
            d0x = ax - xs[0, lane]
            d0y = ay - xs[1, lane]
            d0z = az - xs[2, lane]
            d1x = bx - xs[0, lane]
            d1y = by - xs[1, lane]
            d1z = bz - xs[2, lane]
            d2x = cx - xs[0, lane]
            d2y = cy - xs[1, lane]
            d2z = cz - xs[2, lane]
            w[lane] += solid_angle_lanes(
                d0x, d0y, d0z, np.sqrt(d0x * d0x + d0y * d0y + d0z * d0z),
                d1x, d1y, d1z, np.sqrt(d1x * d1x + d1y * d1y + d1z * d1z),
                d2x, d2y, d2z, np.sqrt(d2x * d2x + d2y * d2y + d2z * d2z))
            h = -(d0x * nx + d0y * ny + d0z * nz)
            px = -(d0x * u0x + d0y * u0y + d0z * u0z)
            py = -(d0x * u1x + d0y * u1y + d0z * u1z)
            hit = ((abs(h) <= eps) & (1.0 + g0x * px + g0y * py >= m0)
                   & (g1x * px + g1y * py >= m1) & (g2x * px + g2y * py >= m2))
            on[lane] = 1.0 if hit else on[lane]
    for lane in range(n):
        winding[q0 + lane] = w[lane] * INV_4PI
        on_cage[q0 + lane] = on[lane] != 0.0


@njit(cache=True, parallel=True)
def _classify_kernel(pts, x_all, faces, frame, grad, eps, winding, on_cage):
    for b in prange((x_all.shape[0] + LANES - 1) // LANES):
        _classify_block(b * LANES, pts, x_all, faces, frame, grad, eps, winding, on_cage)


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


def somigliana_rows_scalar(cage: Cage, geo: FaceGeometry, points: np.ndarray,
                           out: np.ndarray) -> None:
    """Fill ``out`` (n, 10 V + 7 F) with the stored Somigliana integrals of ``points``, one point
    at a time: the per-point form that :func:`.lanes3d.somigliana_chunk` (what binds use) is
    tested against."""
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


def sub_mesh(cage: Cage, faces: np.ndarray):
    """The kernels' mesh arguments for a subset of the faces (sorted indices), the faces keeping
    their vertices, edges and geometry: (points, faces, corner slots, edges, face edges)."""
    verts, local_faces = np.unique(cage.faces[faces], return_inverse=True)
    edges, local_edges = np.unique(cage.face_edges[faces], return_inverse=True)
    slots = np.arange(3 * len(faces), dtype=np.int64).reshape(-1, 3)
    return (np.ascontiguousarray(cage.points[verts]), local_faces.reshape(-1, 3).astype(np.int64),
            slots, np.searchsorted(verts, cage.edges[edges]).astype(np.int64),
            local_edges.reshape(-1, 3).astype(np.int64)), edges


def green_face_terms(cage: Cage, geo: FaceGeometry, points: np.ndarray, faces: np.ndarray,
                     phi: np.ndarray, psi: np.ndarray) -> None:
    """Fill ``phi`` (n, 3 len(faces)) with each listed face's corner terms of the Green
    vertex coordinates (face i, corner j at 3 i + j) and ``psi`` (n, len(faces)) with its
    face coordinate; ``faces`` is sorted."""
    if points.shape[0] == 0:
        return
    mesh, edges = sub_mesh(cage, faces)
    _green_kernel(mesh[0], points, *mesh[1:], geo.frame[faces], geo.loc[faces], geo.grad[faces],
                  geo.em[faces], geo.edge_dir[edges], geo.edge_len[edges], phi, psi)
